"""A watch on the machine's own pauses, for the real-time tests (``conftest.py``).

A bare process sleeps 10 ms in a loop and writes down every wake-up at least ``LATE_S`` later
than asked (``CLOCK_MONOTONIC``, the same clock in every process). On a shared VM such
wake-ups come from the host pausing the virtual CPUs or from the machine being too busy to run
a sleeper; scripts/latency_probe.py measured 21-46 ms on this project's CI machine a few
times an hour, and runs of the bridge saw 80-170 ms. A real-time test that fails while such a
pause happened was judged on a machine that could not keep its time; it is run once more
(never twice), and the pause and the first failure are printed in the summary.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

LATE_S = 0.030  # three of the sleeper's periods; well under the 0.1 s RTDE watchdog

_SLEEPER = """
import sys, time
late_s, out = float(sys.argv[2]), open(sys.argv[1], "a", buffering=1)
nxt = time.monotonic()
print("ready", flush=True)
while True:
    nxt += 0.01
    time.sleep(max(0.0, nxt - time.monotonic()))
    now = time.monotonic()
    if now - nxt >= late_s:
        out.write(f"{now:.4f} {now - nxt:.4f}\\n")
        nxt = now
"""


@dataclass(frozen=True)
class Pause:
    """A wake-up of the sleeper that ended at ``end_s`` (monotonic) ``late_s`` late [s]."""

    end_s: float
    late_s: float


class HostPauses:
    """The sleeper process, started on first use; :meth:`between` reads what it saw."""

    def __init__(self) -> None:
        self._proc: subprocess.Popen[bytes] | None = None
        self.path: Path | None = None

    def start(self) -> None:
        if self._proc is None:
            fd, name = tempfile.mkstemp(prefix="inspect-env-host-pauses-", suffix=".txt")
            os.close(fd)
            self.path = Path(name)
            self._proc = subprocess.Popen(
                [sys.executable, "-c", _SLEEPER, str(self.path), str(LATE_S)],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
            )
            assert self._proc.stdout is not None
            self._proc.stdout.readline()  # "ready": its loop runs (a loaded PC starts it slowly)

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def between(self, t0_s: float, t1_s: float) -> list[Pause]:
        """Pauses whose late wake-up overlapped ``[t0_s, t1_s]`` (monotonic [s])."""
        pauses: list[Pause] = []
        if self.path is None:
            return pauses
        for line in self.path.read_text().splitlines():
            end, late = (float(x) for x in line.split())
            if end >= t0_s and end - late <= t1_s:
                pauses.append(Pause(end, late))
        return pauses

    def stop(self) -> None:
        if self._proc is not None:
            self._proc.kill()
            self._proc.wait()
            self._proc = None
        if self.path is not None:
            self.path.unlink(missing_ok=True)
