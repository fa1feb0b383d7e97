"""scripts/latency_probe.py: the PC wake-up latency check docs/deploy.md asks for before a run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "latency_probe.py"


def _probe(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=60
    )


def test_the_probe_reports_every_cpu_it_was_given_in_one_json_line() -> None:
    run = _probe("--seconds", "0.3", "--cpus", "0", "--period-ms", "2")
    assert run.returncode == 0, run.stderr
    (result,) = json.loads(run.stdout.strip().splitlines()[-1])
    assert result["cpu"] == 0 and result["policy"] == "normal"
    assert 20 <= result["wakeups"] <= 150  # 0.3 s of 2 ms sleeps, however late
    assert result["worst_ms"] >= 0 and set(result["over_ms"]) == {"5.0", "20.0", "50.0", "90.0"}
    assert sum(result["over_ms"].values()) <= 4 * result["wakeups"]


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (("--cpus", "4096"), "not among the CPUs"),
        (("--seconds", "0"), "must be > 0"),
        (("--priority", "120"), "--priority in 0..99"),
    ],
)
def test_bad_arguments_are_refused_in_one_line(args: tuple[str, ...], says: str) -> None:
    run = _probe(*args)
    assert run.returncode == 2 and says in run.stderr.strip().splitlines()[-1], run.stderr
