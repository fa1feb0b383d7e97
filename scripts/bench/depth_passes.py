"""Depth render time with MuJoCo's shadow, reflection, skybox, fog and haze passes on (its
defaults) against off (``camera.DEPTH_UNUSED_RENDER_FLAGS``, what ``DepthRenderer`` does), on the
plane and on the shipped 35k-triangle weld plate: interleaved on the same states, so a shared
machine's load falls on both; and whether the depth is the same to the bit.

Usage: MUJOCO_GL=egl python scripts/bench/depth_passes.py [--renders N]
"""

from __future__ import annotations

import argparse
import importlib.resources as ir
import time

import gymnasium as gym
import mujoco
import numpy as np

import inspect_env  # noqa: F401  (registers the ids)
from inspect_env.sensing.camera import DEPTH_UNUSED_RENDER_FLAGS


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--renders", type=int, default=60, help="states rendered both ways per scene")
    args = p.parse_args()
    plate = str(ir.files("inspect_env.models") / "parts" / "weld_plate.ply")
    flags = [int(getattr(mujoco.mjtRndFlag, f)) for f in DEPTH_UNUSED_RENDER_FLAGS]
    scenes = (("plane", {"surface_kinds": ("plane",)}), ("weld plate 35k", {"part": plate}))
    for name, options in scenes:
        env = gym.make("InspectSurface-v1", **options).unwrapped
        env.reset(seed=0)
        env.sensor.render_depth(env.data)  # the GL context
        scene = env.sensor._renderer._renderer.scene
        times: dict[int, list[float]] = {0: [], 1: []}
        same = True
        for k in range(args.renders):
            env.step(np.random.default_rng(k).uniform(-0.3, 0.3, 6))
            depth = {}
            for on in (0, 1) if k % 2 else (1, 0):  # alternate which goes first
                scene.flags[flags] = on
                t0 = time.perf_counter()
                depth[on] = env.sensor.render_depth(env.data)
                times[on].append(time.perf_counter() - t0)
            same &= bool(np.array_equal(depth[0], depth[1]))
        scene.flags[flags] = 0
        print(
            f"{name}: depth render median {1e3 * np.median(times[1]):.1f} ms with the passes, "
            f"{1e3 * np.median(times[0]):.1f} ms without; depth identical: {same}"
        )
        env.close()


if __name__ == "__main__":
    main()
