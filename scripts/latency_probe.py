"""How late does this PC wake a sleeping thread? Check before trusting a 0.1 s RTDE watchdog.

The bridge must send a command at least every watchdog period (0.1 s at 10 Hz) or the
controller stops the program (docs/deploy.md, Stalls). A process that sleeps and is woken late
is the usual cause; this script measures how late, the way ``cyclictest`` does, with one process
pinned to each CPU: each sleeps ``--period-ms`` in a loop and records how much later than asked it
woke. At ``--priority`` > 0 the processes run real-time (``SCHED_FIFO``, needs root or
``CAP_SYS_NICE``; without it they run at normal priority and say so), as ``chrt -f 10
inspect-env bridge`` runs the bridge. Wake-ups later than ``--report-ms`` are printed as they
happen, with the CPU's steal time meanwhile (time the hypervisor ran something else on this
virtual CPU: a VM's pauses, which no priority inside the guest can prevent). The last line is a
JSON summary per CPU: wake-ups, worst [ms], counts over 5/20/50/90 ms, steal [ms].

    python scripts/latency_probe.py --seconds 600            # 10 minutes, every CPU
    sudo python scripts/latency_probe.py --seconds 1800 --priority 20 --cpus 2 3

A worst wake-up near the watchdog period means runs of that length will end on a stall now and
then, whatever the bridge does; isolate cores, quiet the machine, or use a bare-metal PC.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time

BINS_MS = (5.0, 20.0, 50.0, 90.0)


def _steal_ms(cpu: int) -> float | None:
    """This CPU's steal time since boot [ms] (/proc/stat, Linux), or None where unknown."""
    try:
        with open("/proc/stat") as f:
            for line in f:
                if line.startswith(f"cpu{cpu} "):
                    fields = line.split()
                    if len(fields) > 8:
                        return int(fields[8]) * 1000.0 / os.sysconf("SC_CLK_TCK")
    except OSError:
        pass
    return None


def probe(cpu: int, seconds: float, period_ms: float, priority: int, report_ms: float) -> dict:
    """Sleep ``period_ms`` in a loop on ``cpu`` for ``seconds``; the lateness figures."""
    os.sched_setaffinity(0, {cpu})
    policy = "normal"
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            policy = f"SCHED_FIFO {priority}"
        except PermissionError:
            print(f"cpu{cpu}: no permission for SCHED_FIFO: normal priority", file=sys.stderr)
    period = period_ms / 1e3
    counts = [0] * len(BINS_MS)
    n, worst = 0, 0.0
    steal0 = steal_last = _steal_ms(cpu)
    t_end = time.monotonic() + seconds
    while (t := time.monotonic()) < t_end:
        time.sleep(period)
        late_ms = (time.monotonic() - t - period) * 1e3
        n += 1
        worst = max(worst, late_ms)
        for i, b in enumerate(BINS_MS):
            counts[i] += late_ms > b
        if late_ms > report_ms:
            steal = _steal_ms(cpu)
            since = (
                ""
                if steal is None
                else f", steal since the last report {steal - steal_last:.0f} ms"
            )
            print(
                f"{time.strftime('%H:%M:%S')} cpu{cpu}: woke {late_ms:.1f} ms late{since}",
                flush=True,
            )
            steal_last = steal
    steal_end = _steal_ms(cpu)
    return {
        "cpu": cpu,
        "policy": policy,
        "wakeups": n,
        "worst_ms": round(worst, 2),
        "over_ms": dict(zip([str(b) for b in BINS_MS], counts, strict=True)),
        "steal_ms": None if steal0 is None or steal_end is None else round(steal_end - steal0),
    }


def _run(args: tuple) -> dict:
    return probe(*args)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--seconds", type=float, default=60.0, help="how long [s] (default 60)")
    p.add_argument(
        "--cpus",
        type=int,
        nargs="+",
        help="CPUs to probe (default: every CPU this process may use)",
    )
    p.add_argument("--period-ms", type=float, default=1.0, help="sleep per loop [ms] (default 1)")
    p.add_argument(
        "--priority", type=int, default=0, help="SCHED_FIFO priority, 0 = normal (default 0)"
    )
    p.add_argument(
        "--report-ms",
        type=float,
        default=20.0,
        help="print wake-ups later than this [ms] (default 20)",
    )
    a = p.parse_args(argv)
    if not hasattr(os, "sched_setaffinity"):
        p.error("this probe needs Linux (os.sched_setaffinity)")
    allowed = sorted(os.sched_getaffinity(0))
    cpus = a.cpus if a.cpus is not None else allowed
    if bad := [c for c in cpus if c not in allowed]:
        p.error(f"--cpus {bad}: not among the CPUs this process may use, {allowed}")
    if not (a.seconds > 0 and a.period_ms > 0 and a.report_ms > 0 and 0 <= a.priority <= 99):
        p.error("--seconds, --period-ms and --report-ms must be > 0, --priority in 0..99")
    jobs = [(c, a.seconds, a.period_ms, a.priority, a.report_ms) for c in cpus]
    with mp.get_context("spawn").Pool(len(jobs)) as pool:
        results = pool.map(_run, jobs)
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
