"""Repeated bridge runs against the twin, as an operator starts them (``inspect-env bridge``,
its loop in a watched child process), for the figures in docs/real-arm.md.

    MUJOCO_GL=egl .venv/bin/python scripts/dev/bridge_runs.py kill --runs 50
    MUJOCO_GL=egl .venv/bin/python scripts/dev/bridge_runs.py load --runs 20 --duration 12 --busy

``kill``: each run kills the twin (connections reset) once the log holds 20 cycles; counts exit
codes, lost log lines (cycle numbers not 0..n-1, end record not last or not counting them) and
unexplained exits (anything but 3 link lost or 4 client crash), and the time from the first
cycle that saw the dead link to the bridge's exit. ``load``: 12-s runs of the admittance policy
on human-30 seed 1 (the issue's reproduction); ``--busy`` keeps a CPU-bound process running
beside them; counts stops (exit != 0), late policy answers held, and the policy's time.
Writes every log and a ``summary.json`` under ``--out``.
"""

from __future__ import annotations

import argparse
import functools
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from inspect_env.twin import ControllerConfig, TwinProcess
from inspect_env.twin.mujoco_backend import MujocoTwinBackend, TwinSceneConfig, twin_serial

BRIDGE = [sys.executable, "-m", "inspect_env.cli.real", "bridge"]


def _records(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def _complete(records: list[dict]) -> bool:
    numbers = [r["cycle"] for r in records if "cycle" in r]
    return (
        bool(records)
        and records[0].get("event") == "start"
        and records[-1].get("event") == "end"
        and numbers == list(range(len(numbers)))
        and records[-1].get("cycles") == len(numbers)
    )


def _twin(host: str, scene: TwinSceneConfig) -> TwinProcess:
    factory = functools.partial(MujocoTwinBackend, scene)
    controller = ControllerConfig(serial_number=twin_serial(scene))
    return TwinProcess(host=host, backend_factory=factory, controller_config=controller)


def _bridge(host: str, scene: TwinSceneConfig, log: Path, duration_s: float) -> subprocess.Popen:
    args = ["--robot", host, "--camera", "twin", "--scenario", scene.scenario]
    args += ["--seed", str(scene.seed), "--duration", str(duration_s), "--log", str(log)]
    return subprocess.Popen([*BRIDGE, *args], stderr=subprocess.PIPE, text=True)


def kill_run(i: int, out: Path) -> dict:
    scene, log = TwinSceneConfig("human-30", 3), out / f"{i}.jsonl"
    host = f"127.0.0.{120 + i % 100}"  # a fresh address: no wait for the last run's ports
    with _twin(host, scene) as twin:
        proc = _bridge(host, scene, log, 10.0)
        give_up = time.monotonic() + 60
        while time.monotonic() < give_up and proc.poll() is None:
            if log.exists() and log.read_bytes().count(b'"cycle"') >= 20:
                break
            time.sleep(0.005)
        t_kill = time.monotonic()
        twin.kill("reset")
        _, err = proc.communicate(timeout=60)
        t_exit = time.monotonic()
    records = _records(log)
    dead = [r for r in records if "cycle" in r and not r["safety"]["link_ok"]]
    t_seen = dead[0]["mono_s"] if dead else float("nan")
    return {
        "run": i,
        "exit": proc.returncode,
        "reason": records[-1].get("reason"),
        "complete": _complete(records),
        "explained": proc.returncode in (3, 4),
        "noticed_ms": round((t_seen - t_kill) * 1e3, 1),
        "exit_after_noticed_ms": round((t_exit - t_seen) * 1e3, 1),
        "exit_after_kill_ms": round((t_exit - t_kill) * 1e3, 1),
        "message": err.strip().splitlines()[-1] if err.strip() else "",
    }


def load_run(i: int, out: Path, duration_s: float) -> dict:
    scene, host, log = TwinSceneConfig("human-30", 1), "127.0.0.77", out / f"{i}.jsonl"
    with _twin(host, scene):
        proc = _bridge(host, scene, log, duration_s)
        _, err = proc.communicate(timeout=duration_s + 120)
    records = _records(log)
    cycles = [r for r in records if "cycle" in r]
    policy_s = np.array([r["safety"]["policy_s"] for r in cycles], dtype=float)
    late = sum("policy_late" in r["safety"]["reasons"] for r in cycles)
    finite = policy_s[np.isfinite(policy_s)]
    return {
        "run": i,
        "exit": proc.returncode,
        "reason": records[-1].get("reason"),
        "cycles": len(cycles),
        "late_held": int(late),
        "policy_ms_p50": round(float(np.median(finite)) * 1e3, 2),
        "policy_ms_max": round(float(finite.max()) * 1e3, 1),
        "message": err.strip().splitlines()[-1] if err.strip() else "",
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("mode", choices=["kill", "load"])
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--duration", type=float, default=12.0, help="load: run length [s]")
    p.add_argument("--busy", action="store_true", help="load: a CPU-bound process beside")
    p.add_argument("--out", type=Path, default=Path("runs/bridge_runs"))
    args = p.parse_args()
    out = args.out / args.mode
    out.mkdir(parents=True, exist_ok=True)
    busy = None
    if args.busy:
        busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    rows = []
    try:
        for i in range(args.runs):
            row = kill_run(i, out) if args.mode == "kill" else load_run(i, out, args.duration)
            rows.append(row)
            print(json.dumps(row), flush=True)
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()
    summary = {"mode": args.mode, "runs": len(rows), "busy": args.busy, "rows": rows}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    codes = {c: sum(r["exit"] == c for r in rows) for c in sorted({r["exit"] for r in rows})}
    print(f"exit codes {codes}", flush=True)
    if args.mode == "kill":
        seen = [r["exit_after_noticed_ms"] for r in rows if np.isfinite(r["exit_after_noticed_ms"])]
        print(
            f"complete logs {sum(r['complete'] for r in rows)}/{len(rows)}, unexplained exits "
            f"{sum(not r['explained'] for r in rows)}, exit after detection median "
            f"{np.median(seen):.0f} ms, max {np.max(seen):.0f} ms"
        )
    else:
        print(
            f"stops {sum(r['exit'] != 0 for r in rows)}/{len(rows)}, runs with a held late "
            f"answer {sum(r['late_held'] > 0 for r in rows)}, late answers "
            f"{sum(r['late_held'] for r in rows)} in {sum(r['cycles'] for r in rows)} cycles"
        )


if __name__ == "__main__":
    main()
