"""Gymnasium registration (string entry points, so importing this module is cheap).

Runs on ``import inspect_env``, so ``import inspect_env; gymnasium.make("InspectSurface-v1")``
works. The ids, and what each version changed (the env's Version History is in
:class:`inspect_env.envs.env.InspectSurfaceEnv`):

- ``InspectSurface-v1`` (with the depth image) and ``InspectSurfaceLite-v1`` (without): the
  current env, reward of issue 14 (``RewardWeights()``).
- ``InspectSurface-v0`` and ``InspectSurfaceLite-v0``: the same env with the reward before
  issue 14 (:data:`inspect_env.envs.rewards.REWARD_WEIGHTS_V0`); observations, dynamics,
  termination and ``info`` are those of ``-v1`` (``info["reward_terms"]`` holds every term of
  ``-v1``, weighted 0 where ``-v0`` had none). A ``reward`` option of ``gym.make`` goes on top
  of the version's own weights.

The episode limit is a time, ``EPISODE_S`` (the option ``episode_s`` of ``gym.make``
changes it): :func:`make_timed` builds the env and wraps it in Gymnasium's ``TimeLimit`` with
``round(episode_s / ctrl_dt_s)`` steps, so a 60 Hz episode lasts 15 s as a 30 Hz one does
(900 steps, not the 450 of a fixed step count). ``gym.make(..., max_episode_steps=N)`` still
adds Gymnasium's own step limit on top.
``gymnasium.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")`` gives the
batched env (:mod:`inspect_env.envs.vector`), which truncates at the same time.
"""

from __future__ import annotations

import re
from typing import Any

EPISODE_S = 15.0  # the scenarios' episode length [s]
ENV_VERSION = 1  # the current version of both ids
ENV_NAMES = {True: "InspectSurface", False: "InspectSurfaceLite"}  # by include_depth
_ID = re.compile(r"^(?P<name>[A-Za-z]+)-v(?P<version>\d+)$")


def env_id(include_depth: bool, version: int = ENV_VERSION) -> str:
    """The registered id of the env with (``include_depth``) or without the depth image."""
    return f"{ENV_NAMES[bool(include_depth)]}-v{version}"


ENV_ID = env_id(True)  # "InspectSurface-v1"
LITE_ENV_ID = env_id(False)  # "InspectSurfaceLite-v1"


def id_version(env_id_: str) -> int | None:
    """The version number of an id ``Name-vN`` (None: not of that form)."""
    match = _ID.match(str(env_id_))
    return int(match["version"]) if match else None


def version_mismatch(trained_on: str | None, env_id_: str) -> str | None:
    """A one-line warning where a policy trained on id ``trained_on`` is run on ``env_id_``
    of another version, else None (``trained_on`` None: the policy does not say)."""
    if trained_on is None:
        return None
    have, want = id_version(env_id_), id_version(trained_on)
    if have is None or want is None or have == want:
        return None
    return (
        f"the policy was trained on {trained_on} and runs on {env_id_}: the versions differ "
        "(see the Version History of inspect_env.envs.env.InspectSurfaceEnv; observations and "
        "actions are unchanged, what it was trained to maximise is not)"
    )


def _v0_options(options: dict[str, Any]) -> dict[str, Any]:
    """``options`` with the ``-v0`` reward under the caller's ``reward`` (dict or weights)."""
    from inspect_env.core.config import from_mapping
    from inspect_env.envs.config import RewardWeights
    from inspect_env.envs.rewards import REWARD_WEIGHTS_V0

    if "config" in options:  # an explicit EnvConfig carries its own reward
        return options
    reward = options.get("reward")
    if not isinstance(reward, RewardWeights):
        from dataclasses import asdict

        reward = from_mapping(RewardWeights, asdict(REWARD_WEIGHTS_V0), **dict(reward or {}))
    return {**options, "reward": reward}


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


def make_timed_v0(episode_s: float = EPISODE_S, **options: Any) -> Any:
    """:func:`make_timed` with the ``-v0`` reward (module docstring)."""
    return make_timed(episode_s, **_v0_options(options))


def make_vector_v0(num_envs: int, workers: int = 1, **options: Any) -> Any:
    """The batched env (:mod:`inspect_env.envs.vector_procs`) with the ``-v0`` reward."""
    from inspect_env.envs.vector_procs import make_vector_env

    return make_vector_env(num_envs, workers, **_v0_options(options))


def register_envs() -> None:
    """Register the ``-v1`` ids and their ``-v0`` (module docstring)."""
    from gymnasium.envs.registration import register, registry

    here = "inspect_env.envs.registration"
    entry_points = {
        ENV_VERSION: (f"{here}:make_timed", "inspect_env.envs.vector_procs:make_vector_env"),
        0: (f"{here}:make_timed_v0", f"{here}:make_vector_v0"),
    }
    for version, (entry_point, vector_entry_point) in entry_points.items():
        for include_depth in (True, False):
            id_ = env_id(include_depth, version)
            if id_ in registry:
                continue
            register(
                id=id_,
                entry_point=entry_point,
                vector_entry_point=vector_entry_point,
                kwargs={"include_depth": include_depth},
            )
