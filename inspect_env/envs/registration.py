"""Gymnasium registration (string entry points, so importing this module is cheap).

Runs on ``import inspect_env``, so ``import inspect_env; gymnasium.make("InspectSurface-v0")``
works. The episode limit is a time, ``EPISODE_S`` (the option ``episode_s`` of ``gym.make``
changes it): :func:`make_timed` builds the env and wraps it in Gymnasium's ``TimeLimit`` with
``round(episode_s / ctrl_dt_s)`` steps, so a 60 Hz episode lasts 15 s as a 30 Hz one does
(900 steps, not the 450 of a fixed step count). ``gym.make(..., max_episode_steps=N)`` still
adds Gymnasium's own step limit on top.
``gymnasium.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")`` gives the
batched env (:mod:`inspect_env.envs.vector`), which truncates at the same time.
"""

from __future__ import annotations

from typing import Any

EPISODE_S = 15.0  # the scenarios' episode length [s]


def make_timed(episode_s: float = EPISODE_S, **options: Any) -> Any:
    """``InspectSurfaceEnv(**options)`` under a ``TimeLimit`` of ``episode_s`` [s] (> 0)."""
    import math

    from gymnasium.wrappers import TimeLimit

    from inspect_env.core.config import require
    from inspect_env.envs.env import InspectSurfaceEnv

    require(
        isinstance(episode_s, int | float) and math.isfinite(episode_s) and episode_s > 0,
        f"episode_s must be a number of seconds > 0, got {episode_s!r}",
    )
    env = InspectSurfaceEnv(**options)
    return TimeLimit(env, max_episode_steps=max(1, round(episode_s / env.cfg.ctrl_dt_s)))


def register_envs() -> None:
    """Register ``InspectSurface-v0`` (with depth image) and ``InspectSurfaceLite-v0`` (without)."""
    from gymnasium.envs.registration import register, registry

    specs = {
        "InspectSurface-v0": {"include_depth": True},
        "InspectSurfaceLite-v0": {"include_depth": False},
    }
    for env_id, kwargs in specs.items():
        if env_id in registry:
            continue
        register(
            id=env_id,
            entry_point="inspect_env.envs.registration:make_timed",
            vector_entry_point="inspect_env.envs.vector_procs:make_vector_env",
            kwargs=kwargs,
        )
