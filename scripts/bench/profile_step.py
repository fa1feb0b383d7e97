"""Where a step of the image-free env (or the image env) spends its time: cProfile over the
reference controller on randomised scenes, the cumulative time of the step's parts.

    python scripts/bench/profile_step.py [--image] [--raycast analytic] [--steps 600]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats

from inspect_env.controllers.policy import AdmittancePolicy
from inspect_env.envs.env import InspectSurfaceEnv

PARTS = {  # label -> (file suffix, function name) whose cumulative time is that part
    "physics (servo + mj_step, C)": ("robot/sim.py", "step"),
    "depth: render": ("sensing/camera.py", "render"),
    "depth: ROI ray cast": ("sensing/raycast.py", "capture"),
    "depth error model": ("sensing/depth_noise.py", "apply_depth_noise"),
    "perception (RANSAC, PCA, quadric)": ("perception/estimator.py", "estimate_normal"),
    "  of it: RANSAC (open3d)": ("", "segment_plane"),
    "  of it: local quadric fits": ("perception/estimator.py", "_local_fit"),
    "ground truth (axis ray, normal)": ("scene/truth.py", "axis_truth"),
    "observation": ("envs/env.py", "_observation"),
    "info": ("envs/env.py", "_info"),
    "reward terms": ("envs/rewards.py", "reward_terms"),
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--image", action="store_true")
    p.add_argument("--raycast", default="mujoco")
    p.add_argument("--steps", type=int, default=600)
    args = p.parse_args()
    options = {} if args.image else {"raycast_method": args.raycast}
    env = InspectSurfaceEnv(include_depth=args.image, **options)
    policy = AdmittancePolicy(ctrl_dt_s=env.cfg.ctrl_dt_s)
    obs, _ = env.reset(seed=0)
    prof = cProfile.Profile()
    for k in range(args.steps):
        if k and k % 150 == 0:
            obs, _ = env.reset(seed=k)
            policy.reset()
        action = policy.act(obs)
        prof.enable()
        obs, _, terminated, _, _ = env.step(action)
        prof.disable()
        if terminated:
            obs, _ = env.reset(seed=10_000 + k)
            policy.reset()
    stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]
    total = sum(v[2] for v in stats.values())  # tottime summed: the profiled time
    step = next(v[3] for (f, _, n), v in stats.items() if f.endswith("envs/env.py") and n == "step")
    label = "image" if args.image else "Lite, " + args.raycast
    print(
        f"{label}: {args.steps} steps, {1e3 * step / args.steps:.2f} ms a step under the "
        f"profiler (profiled total {total:.1f} s)"
    )
    for label, (suffix, name) in PARTS.items():
        cum = sum(
            v[3]
            for (f, _, n), v in stats.items()
            if f.endswith(suffix) and (n == name or (not suffix and name in n))
        )
        print(f"  {label:<36} {1e3 * cum / args.steps:6.2f} ms  {100 * cum / step:5.1f} %")


if __name__ == "__main__":
    main()
