"""Where a step of the batched env (``InspectSurfaceVectorEnv``) spends its time: cProfile
over the reference controller (one per env) on randomised scenes, the cumulative time of the
step's parts per env step.

    python scripts/bench/profile_batch.py [--num-envs 16] [--calls 100] [--pipeline]
        [--raycast analytic] [--per-env-finish]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats

import numpy as np

from inspect_env.controllers.policy import AdmittancePolicy
from inspect_env.envs.vector import InspectSurfaceVectorEnv

PARTS = {  # label -> (file suffix, function name) whose cumulative time is that part
    "physics (ArmBatch.step: one C call, all arms)": ("robot/sim.py", "step"),
    "  of it: the C servo loop itself": ("robot/native.py", "run"),
    "speedL commands": ("envs/vector_batch.py", "command"),
    "finish (batched)": ("envs/vector_batch.py", "finish"),
    "  perception: surrogate batch": ("sensing/surrogate.py", "estimate_batch"),
    "  perception: ROI ray casts + noise + estimator": (
        "sensing/sim_d405.py",
        "estimate_raycast_batch",
    ),
    "    depth error model (batched)": ("sensing/depth_noise.py", "apply_depth_noise_batch"),
    "    estimator (per env)": ("perception/estimator.py", "estimate_normal"),
    "    of it: local quadric fits": ("perception/estimator.py", "_local_fit"),
    "    of it: RANSAC (open3d)": ("", "segment_plane"),
    "  ground truth (batched)": ("scene/truth.py", "axis_truths"),
    "  observation rows": ("envs/vector_batch.py", "_observations"),
    "  termination": ("envs/vector_batch.py", "_termination"),
    "finish (per env, the old path)": ("envs/env.py", "finish_step"),
    "batched infos": ("envs/vector_batch.py", "batched"),
    "infos (batch_infos)": ("envs/vector.py", "batch_infos"),
    "autoresets (env.reset)": ("envs/env.py", "reset"),
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--calls", type=int, default=100)
    p.add_argument("--pipeline", action="store_true", help="real perception (default surrogate)")
    p.add_argument("--raycast", default="mujoco")
    p.add_argument("--per-env-finish", action="store_true", help="batched_finish=False")
    args = p.parse_args()
    options = {"raycast_method": args.raycast} if args.pipeline else {}
    n = args.num_envs
    envs = InspectSurfaceVectorEnv(
        n,
        max_episode_steps=150,
        include_depth=False,
        perception_model="pipeline" if args.pipeline else "surrogate",
        batched_finish=not args.per_env_finish,
        **options,
    )
    policies = [AdmittancePolicy(ctrl_dt_s=envs.envs[0].cfg.ctrl_dt_s) for _ in range(n)]
    obs, _ = envs.reset(seed=0)
    ended = np.zeros(n, dtype=bool)
    prof = cProfile.Profile()
    for _ in range(args.calls):
        actions = np.stack([pol.act({k: v[i] for k, v in obs.items()}) for i, pol in
                            enumerate(policies)])  # fmt: skip
        prof.enable()
        obs, _, terminated, truncated, _ = envs.step(actions)
        prof.disable()
        for i in np.flatnonzero(ended).tolist():
            policies[i].reset()
        ended = terminated | truncated
    envs.close()
    stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]
    step = next(v[3] for (f, _, name), v in stats.items() if f.endswith("envs/vector.py")
                and name == "step")  # fmt: skip
    per = 1e6 / (args.calls * n)
    label = ("pipeline, " + args.raycast if args.pipeline else "surrogate") + (
        ", per-env finish" if args.per_env_finish else ""
    )
    print(f"batched x{n}, {label}: {args.calls} calls, {step * per:.0f} us an env step under "
          "the profiler")  # fmt: skip
    for part, (suffix, name) in PARTS.items():
        cum = sum(
            v[3]
            for (f, _, fn), v in stats.items()
            if f.endswith(suffix) and (fn == name or (not suffix and name in fn))
        )
        if cum:
            print(f"  {part:<48} {cum * per:7.1f} us  {100 * cum / step:5.1f} %")


if __name__ == "__main__":
    main()
