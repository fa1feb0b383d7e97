"""The real-time tests' second run after a pause of the machine (conftest.py, host_pauses.py):
only a failure during a pause is run again, only once, and the summary says so."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

HERE = Path(__file__).resolve().parent

# Real-time by its mark; ``pause()`` stops the sleeper 80 ms, as a paused machine would.
TESTS = """
import os, signal, time
from pathlib import Path
import pytest
import conftest

RUNS = Path(os.environ["RUNS_FILE"])


def pause():
    pid = conftest._PAUSES.pid
    os.kill(pid, signal.SIGSTOP)
    time.sleep(0.08)
    os.kill(pid, signal.SIGCONT)
    time.sleep(0.05)


def runs(name):
    with RUNS.open("a") as f:
        f.write(name + "\\n")
    return RUNS.read_text().split().count(name)


@pytest.mark.twin
def test_fails_once_in_a_pause(tmp_path):
    assert not any(tmp_path.iterdir())  # the second run starts on a clean folder
    (tmp_path / "out").write_text("x")
    if runs("once") == 1:
        pause()
        assert False, "late"


@pytest.mark.twin
def test_fails_with_no_pause():
    runs("nopause")
    assert False, "broken"


@pytest.mark.twin
def test_fails_twice_in_pauses():
    runs("twice")
    pause()
    assert False, "broken twice"


def test_not_real_time_in_a_pause():
    runs("plain")
    pause()
    assert False, "plain"
"""


def test_only_a_failure_in_a_pause_is_run_again_and_only_once(
    pytester: pytest.Pytester, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    for name in ("conftest.py", "host_pauses.py"):
        shutil.copy(HERE / name, pytester.path / name)
    pytester.makeini("[pytest]\nmarkers =\n    twin: x\n    realtime: x\n    slow: x\n")
    pytester.makepyfile(test_fake=TESTS)
    runs = tmp_path / "runs.txt"
    monkeypatch.setenv("RUNS_FILE", str(runs))
    result = pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, failed=3)
    assert sorted(runs.read_text().split()) == sorted(
        ["once", "once", "nopause", "twice", "twice", "plain"]
    )
    out = result.stdout.str()
    assert "real-time tests run again after a pause of the machine" in out
    assert "test_fails_once_in_a_pause" in out and "first failure: AssertionError: late" in out
    assert "broken twice" in out  # the second failure is the result
