"""The deploy loop end to end on the twin (docs/deploy.md): record, calibrate, re-evaluate.

The twin plays an "unknown" arm (``--servo-latency-s``, ``--servo-gain``,
``--servo-time-constant-s``); the bridge records an excitation run on it; ``inspect-env
calibrate servo`` fits the recording; the paper's controller then runs on the twin (the "real"
run) and in the sim, nominal and calibrated, on the same scene: ``inspect-env eval`` and
``inspect-env eval --calibration calib.yml``, the convergence time of each. Every step is the
command a user runs (printed as it runs).

    MUJOCO_GL=egl .venv/bin/python scripts/dev/deploy_loop.py --out /tmp/loop
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

SCENE = ("human-30", 3)


def _cli(*args: str) -> list[str]:
    """``inspect-env ARGS`` (the installed command beside this Python), printed."""
    print("$ inspect-env " + " ".join(args), flush=True)
    return [str(Path(sys.executable).with_name("inspect-env")), *args]


def _inspect_env(*args: str) -> None:
    subprocess.run(_cli(*args), check=True)


def _bridge(host: str, out: Path, name: str, *extra: str) -> None:
    scenario, seed = SCENE
    _inspect_env("bridge", "--robot", host, "--camera", "twin", "--scenario", scenario,
                 "--seed", str(seed), "--log", str(out / f"{name}.jsonl"), *extra)  # fmt: skip


def _twin_convergence_s(log: Path) -> float:
    from inspect_env.envs.metrics import convergence_time_s

    cycles = [r for r in map(json.loads, log.read_text().splitlines()) if "cycle" in r]
    t = [r["t_s"] - cycles[0]["t_s"] for r in cycles]
    return convergence_time_s(t, [r["truth"]["error_deg"] for r in cycles])


def _eval_convergence_s(out: Path, duration_s: float, *extra: str) -> tuple[float, dict]:
    """``inspect-env eval`` of the paper's controller on the scene, one episode: its
    convergence time [s] and the results.json's ``calibration`` record."""
    scenario, seed = SCENE
    _inspect_env("eval", "--scenario", scenario, "--seed", str(seed), "--episodes", "1",
                 "--duration", str(duration_s), "--workers", "1", "--no-plots",
                 "--out", str(out), *extra)  # fmt: skip
    results = json.loads((out / scenario / "results.json").read_text())
    return float(results["episodes"][0]["convergence_time_s"] or np.inf), results["calibration"]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--host", default="127.0.0.67")
    p.add_argument("--latency-s", type=float, default=0.06)
    p.add_argument("--gain", type=float, default=0.85)
    p.add_argument("--time-constant-s", type=float, default=0.04)
    p.add_argument("--duration", type=float, default=9.0, help="the controller runs [s]")
    args = p.parse_args()
    out = args.out
    out.mkdir(parents=True, exist_ok=False)
    scenario, seed = SCENE
    arm = ["--servo-latency-s", str(args.latency_s), "--servo-gain", str(args.gain)]
    arm += ["--servo-time-constant-s", str(args.time_constant_s)]
    twin = subprocess.Popen(
        _cli("twin", "--host", args.host, "--scenario", scenario, "--seed", str(seed), *arm)
    )
    try:
        time.sleep(8.0)  # the twin builds its scene
        t0 = time.perf_counter()
        # the sequence is 1005 cycles, 33.5 s at 30 Hz; 45 s lets a loop slowed by a busy machine
        # (25 Hz at a load average of 8) finish it (then the excitation commands rest)
        _bridge(args.host, out, "excitation", "--policy", "excitation", "--duration", "45",
                "--record", str(out / "excitation"))  # fmt: skip
        t_record = time.perf_counter() - t0
        _bridge(args.host, out, "admittance", "--duration", str(args.duration))
    finally:
        twin.send_signal(2)
        twin.wait(10)
    t0 = time.perf_counter()
    calib = out / "calib.yml"
    try:
        _inspect_env("calibrate", "servo", str(out / "excitation"), "--out", str(calib))
    except subprocess.CalledProcessError:
        return 1
    t_fit = time.perf_counter() - t0
    real_s = _twin_convergence_s(out / "admittance.jsonl")
    nominal_s, _ = _eval_convergence_s(out / "eval-nominal", args.duration)
    calibrated_s, record = _eval_convergence_s(
        out / "eval-calibrated", args.duration, "--calibration", str(calib)
    )
    end = json.loads((out / "excitation" / "end.json").read_text())
    print(f"the arm the twin played: latency {args.latency_s} s, gain {args.gain}, "
          f"time constant {args.time_constant_s} s")  # fmt: skip
    print(f"record: {t_record:.0f} s, {end['cycles']} cycles, {end['bytes'] / 1e6:.2f} MB, "
          f"write median {end['write_ms_median']} ms p99 {end['write_ms_p99']} ms; "
          f"fit: {t_fit:.0f} s")  # fmt: skip
    print("convergence time of the paper's controller (30 deg to within 1 deg):")
    print(f"  twin (the 'real' arm):     {real_s:.2f} s")
    print(f"  sim, nominal servo:        {nominal_s:.2f} s  ({nominal_s - real_s:+.2f} s)")
    print(f"  sim, calibrated servo:     {calibrated_s:.2f} s  ({calibrated_s - real_s:+.2f} s)")
    print(f"calibration in results.json: {record}")
    return 0 if np.isfinite(real_s) else 1


if __name__ == "__main__":
    sys.exit(main())
