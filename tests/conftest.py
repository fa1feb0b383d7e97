"""Suite-wide marks.

``realtime``: a test whose outcome depends on wall-clock timing (the bridge's 30 Hz loop and
the controller's 0.1 s watchdog, the twin's 2 ms clock, Ray's local cluster, an X server):
``scripts/test.sh`` runs these serially, after the rest has run on every core, so that no
other test competes with them for the CPU. Every test of the modules below is one, and every
test marked ``twin``.
"""

from __future__ import annotations

import pytest

REALTIME_MODULES = frozenset(
    {
        "test_bridge",
        "test_calibrate_servo",
        "test_ray_auth",
        "test_ray_cluster",
        "test_recording",
        "test_replay",
        "test_soak",
        "test_train_ray",
        "test_teleop_window",
        "test_twin_protocol",
        "test_twin_rtde",
    }
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        module = getattr(item, "module", None)
        name = module.__name__.rpartition(".")[2] if module is not None else ""
        if name in REALTIME_MODULES or item.get_closest_marker("twin"):
            item.add_marker(pytest.mark.realtime)
