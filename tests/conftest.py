"""Suite-wide marks.

``realtime``: a test whose outcome depends on wall-clock timing (the bridge's 30 Hz loop and
the controller's 0.1 s watchdog, the twin's 2 ms clock, Ray's local cluster, an X server):
``scripts/test.sh`` runs these serially, after the rest has run on every core, so that no
other test competes with them for the CPU. Every test of the modules below is one, and every
test marked ``twin``.

A real-time test that fails while the machine itself paused (``host_pauses``: a bare sleeper
woke 30 ms or more late during the test) is run once more, and the summary names it, the pause
and its first failure. A test that fails with no such pause, or fails twice, fails.
"""

from __future__ import annotations

import shutil
import time
import traceback
from pathlib import Path
from typing import Any

import pytest
from host_pauses import LATE_S, HostPauses

REALTIME_MODULES = frozenset(
    {
        "test_bridge",
        "test_calibrate_servo",
        "test_ray_auth",
        "test_ray_cluster",
        "test_recording",
        "test_replay",
        "test_soak",
        "test_train_optimize_ray",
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


_PAUSES = HostPauses()
_RERUNS: list[str] = []


def _empty(path: Path) -> None:
    for child in path.iterdir():
        if child.is_dir() and not child.is_symlink():
            shutil.rmtree(child)
        else:
            child.unlink()


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem: pytest.Function) -> bool | None:
    """A real-time test once more after a failure during a pause of the machine (above)."""
    if pyfuncitem.get_closest_marker("realtime") is None:
        return None
    _PAUSES.start()
    args: dict[str, Any] = {
        name: pyfuncitem.funcargs[name] for name in pyfuncitem._fixtureinfo.argnames
    }
    t0 = time.monotonic()
    try:
        pyfuncitem.obj(**args)
        return True
    except Exception as exc:
        t1 = time.monotonic()
        pauses = _PAUSES.between(t0, t1)
        give_up = t1 + 1.0  # a pause still going on is written when the sleeper wakes
        while not pauses and time.monotonic() < give_up:
            time.sleep(0.05)
            pauses = _PAUSES.between(t0, t1)
        if not pauses:
            raise
        took = t1 - t0
        timeout = pyfuncitem.get_closest_marker("timeout")
        if timeout is not None and timeout.args and 2.2 * took > float(timeout.args[0]):
            raise  # a second run would not fit under the test's own timeout
        worst = max(pauses, key=lambda p: p.late_s)
        first = traceback.format_exception_only(type(exc), exc)[-1].strip()
        _RERUNS.append(
            f"{pyfuncitem.nodeid}: {len(pauses)} wake-up(s) >= {LATE_S * 1e3:.0f} ms late during "
            f"it (worst {worst.late_s * 1e3:.0f} ms, {worst.end_s - t0:.1f} s in); first "
            f"failure: {first[:300]}"
        )
    tmp = args.get("tmp_path")
    if isinstance(tmp, Path):
        _empty(tmp)  # the second run starts on a clean folder, as the first did
    pyfuncitem.obj(**args)  # a second failure is the test's result
    return True


def pytest_terminal_summary(terminalreporter: Any) -> None:
    if _RERUNS:
        terminalreporter.section("real-time tests run again after a pause of the machine")
        for line in _RERUNS:
            terminalreporter.write_line(line)


def pytest_unconfigure(config: pytest.Config) -> None:
    _PAUSES.stop()
