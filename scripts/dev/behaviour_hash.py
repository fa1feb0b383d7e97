"""Hash observations, rewards and infos of a few hundred steps per env variant.

A refactor that must not change behaviour prints the same hashes before and after::

    MUJOCO_GL=egl .venv/bin/python scripts/dev/behaviour_hash.py [--steps 240]

``--env-version 0`` hashes the ``-v0`` ids (their own reward; with ``--no-reward`` the same
hashes as ``-v1``). Each variant runs the reference controller from seeds 0, 1, 2 with a
random perturbation of its action (so the hash covers more than the controller's own path).

The hashes are of the floats' bits, so they hold on one machine: another CPU (numpy's SIMD
paths) or a pinned package at another version gives other hashes for the same code. Compare
before and after on the same machine. Session 7's machine printed image 9ef9a2711f1287ed; the
AMD EPYC of 2026-12-25 prints image 14eca00509ad95c0 for the same commit (6252423), whose
main-job table is still the README's to the digit.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib

import gymnasium as gym
import numpy as np

import inspect_env  # noqa: F401  (registers the ids)
from inspect_env.envs.registration import ENV_VERSION


def _admittance():
    for name in ("inspect_env.controllers.policy", "inspect_env.controllers.policy"):
        try:
            return importlib.import_module(name).AdmittancePolicy
        except ImportError:
            continue
    raise ImportError("AdmittancePolicy not found")


VARIANTS = {
    "image": ("InspectSurface", {}),
    "lite": ("InspectSurfaceLite", {}),
    "surrogate": ("InspectSurfaceLite", {"perception_model": "surrogate"}),
    "fused": ("InspectSurfaceLite", {"estimator": "fused"}),
    "scan": (
        "InspectSurfaceLite",
        {
            "operator": {"kind": "scan", "speed_mps": 0.02},
            "surface_kinds": ("sphere", "cyl_concave"),
        },
    ),
    "paper": ("InspectSurfaceLite", {"preset": "paper"}),
}


def _feed(h, value) -> None:
    if isinstance(value, dict):
        for k in sorted(value):
            h.update(str(k).encode())
            _feed(h, value[k])
    elif isinstance(value, (list, tuple)):
        for v in value:
            _feed(h, v)
    elif isinstance(value, np.ndarray):
        h.update(str(value.dtype).encode())
        h.update(np.ascontiguousarray(value).tobytes())
    elif isinstance(value, (float, np.floating)):
        h.update(np.float64(value).tobytes())
    else:
        h.update(repr(value).encode())


def run(env_id: str, options: dict, steps: int, reward: bool = True) -> str:
    h = hashlib.sha256()
    env = gym.make(env_id, **options)
    policy = _admittance()(ctrl_dt_s=1 / 30)
    rng = np.random.default_rng(123)
    for seed in (0, 1, 2):
        obs, info = env.reset(seed=seed)
        policy.reset()
        _feed(h, [obs, info])
        for _ in range(steps // 3):
            a = np.clip(policy.act(obs) + rng.normal(0, 0.05, 6), -1, 1)
            obs, r, term, trunc, info = env.step(a)
            if not reward:  # a change meant to touch the reward only: hash the rest
                r, info = 0.0, {k: v for k, v in info.items() if k != "reward_terms"}
            _feed(h, [obs, r, term, trunc, info])
            if term or trunc:
                break
    env.close()
    return h.hexdigest()[:16]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=240)
    p.add_argument("--only", nargs="*", default=list(VARIANTS))
    p.add_argument("--no-reward", action="store_true", help="leave the reward and its terms out")
    p.add_argument(
        "--env-version", type=int, default=ENV_VERSION, help=f"id version (default {ENV_VERSION})"
    )
    args = p.parse_args()
    for name in args.only:
        env_name, options = VARIANTS[name]
        env_id = f"{env_name}-v{args.env_version}"
        print(f"{name:10s} {run(env_id, options, args.steps, not args.no_reward)}", flush=True)


if __name__ == "__main__":
    main()
