"""The real-time list in tests/conftest.py names modules that exist (a renamed module would
otherwise drop silently into the parallel phase of scripts/test.sh)."""

from __future__ import annotations

from pathlib import Path

from conftest import REALTIME_MODULES

TESTS = Path(__file__).resolve().parent


def test_every_realtime_module_exists() -> None:
    missing = sorted(m for m in REALTIME_MODULES if not (TESTS / f"{m}.py").is_file())
    assert not missing, f"tests/conftest.py names modules that do not exist: {missing}"


def test_every_module_that_starts_the_twin_or_a_bridge_is_realtime() -> None:
    starters = ("TwinProcess(", "Bridge(", "ray.init(")
    found = {
        p.stem
        for p in TESTS.glob("test_*.py")
        if any(s in p.read_text() for s in starters) and p.stem != Path(__file__).stem
    }
    assert found <= REALTIME_MODULES, sorted(found - REALTIME_MODULES)
