"""Speed of a part scene (issue 23): load + first reset of a 100k-triangle STL, and the step
rate with a 35k-triangle part against the plane scene, for both env ids.

The meshes are made here (a wavy plate tessellated to the triangle count asked for, written as
binary STL), so the figures need nothing but the package. Load: a fresh process imports the
package, then times ``gym.make(id, part=FILE)`` (read, weld, normals, MuJoCo compile) and the
first ``reset`` (BVH build, start sampling) apart from the imports. Step rate: the reference
controller on the plane scene (``surface_kinds=("plane",)``) and on the part, in interleaved
rounds (the machine is shared: compare ratios from the same run); only ``step`` is timed.

Usage: python scripts/bench/part_speed.py [--steps N] [--rounds R] [--only load|steps]
"""

from __future__ import annotations

import argparse
import math
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def wavy_plate(n_triangles: int, side_m: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """A square plate ``z = 3 mm sin(2 pi x / 0.1) cos(2 pi y / 0.15)`` of ~``n_triangles``."""
    n = max(2, round(math.sqrt(n_triangles / 2)) + 1)
    xs = np.linspace(-side_m / 2, side_m / 2, n)
    X, Y = np.meshgrid(xs, xs)
    Z = 0.003 * np.sin(2 * np.pi * X / 0.1) * np.cos(2 * np.pi * Y / 0.15)
    v = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    b, c, d = a + 1, a + n, a + n + 1
    faces = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    return v, faces


def write_stl(path: Path, v: np.ndarray, f: np.ndarray) -> Path:
    tri = v[f].astype(np.float32)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    rec = np.zeros(len(f), dtype=[("n", "<f4", 3), ("v", "<f4", 9), ("a", "<u2")])
    rec["n"], rec["v"] = n, tri.reshape(-1, 9)
    with path.open("wb") as out:
        out.write(b"part_speed wavy plate".ljust(80, b" ") + struct.pack("<I", len(f)))
        out.write(rec.tobytes())
    return path


LOAD_CHILD = """
import time, sys
t0 = time.perf_counter()
import gymnasium as gym, inspect_env, open3d, mujoco  # noqa
t1, c1 = time.perf_counter(), time.process_time()
env = gym.make(sys.argv[1], part=sys.argv[2])
t2 = time.perf_counter()
env.reset(seed=0)
t3, c3 = time.perf_counter(), time.process_time()
n = env.unwrapped.part_kinds[0].part.n_triangles
print(f"{t1 - t0:.3f} {t2 - t1:.3f} {t3 - t2:.3f} {c3 - c1:.3f} {n}")
"""


def bench_load(path: Path, env_id: str) -> None:
    out = subprocess.run(
        [sys.executable, "-c", LOAD_CHILD, env_id, str(path)],
        capture_output=True, text=True, check=True,
    ).stdout.split()  # fmt: skip
    imports, make, reset, cpu = (float(x) for x in out[:4])
    print(
        f"{env_id:<22} load {out[4]} triangles: gym.make {make:.2f} s + first reset {reset:.2f} s "
        f"= {make + reset:.2f} s wall, {cpu:.2f} s CPU (imports before it {imports:.2f} s)"
    )


def steps_per_s(env_id: str, steps: int, seed: int, **options) -> float:
    import gymnasium as gym

    import inspect_env  # noqa: F401
    from inspect_env.controllers.policy import AdmittancePolicy

    env = gym.make(env_id, **options).unwrapped
    policy = AdmittancePolicy(ctrl_dt_s=env.cfg.ctrl_dt_s)
    obs, _ = env.reset(seed=seed)
    elapsed = 0.0
    for k in range(steps):
        if k and k % 150 == 0:
            obs, _ = env.reset(seed=seed + k)
            policy.reset()
        action = policy.act(obs)
        t = time.perf_counter()
        obs, _, terminated, _, _ = env.step(action)
        elapsed += time.perf_counter() - t
        if terminated:
            obs, _ = env.reset(seed=seed + 10_000 + k)
            policy.reset()
    env.close()
    return steps / elapsed


def bench_steps(path: Path, steps: int, rounds: int) -> None:
    for env_id in ("InspectSurfaceLite-v1", "InspectSurface-v1"):
        plane, part = [], []
        for r in range(rounds):
            plane.append(steps_per_s(env_id, steps, r, surface_kinds=("plane",)))
            part.append(steps_per_s(env_id, steps, r, part=str(path)))
        p, q = float(np.median(plane)), float(np.median(part))
        print(
            f"{env_id:<22} plane {p:7.1f} steps/s, 35k-triangle part {q:7.1f} steps/s: "
            f"plane / part = {p / q:.2f} (median of {rounds} rounds of {steps} steps)"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--only", choices=("load", "steps"), default=None)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        if args.only in (None, "load"):
            big = write_stl(Path(tmp) / "plate_100k.stl", *wavy_plate(100_000))
            for env_id in ("InspectSurfaceLite-v1", "InspectSurface-v1"):
                bench_load(big, env_id)
        if args.only in (None, "steps"):
            mid = write_stl(Path(tmp) / "plate_35k.stl", *wavy_plate(35_000))
            bench_steps(mid, args.steps, args.rounds)


if __name__ == "__main__":
    main()
