"""What Gymnasium's own env suite asks of a registered env (its tests/envs/test_envs.py and
test_rendering.py: API checker, determinism, pickling, render modes), for our ids."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence

import inspect_env  # noqa: F401  (registers the ids)

IDS = ("InspectSurface-v1", "InspectSurfaceLite-v1")
ACTION = np.array([0.02, -0.01, 0.0, 0.05, -0.04, 0.01], np.float32)


def _same_step(a: gym.Env, b: gym.Env) -> None:
    assert data_equivalence(a.step(ACTION), b.step(ACTION))


@pytest.mark.parametrize("env_id", IDS)
def test_pickled_env_continues_identically_at_every_stage(env_id: str) -> None:
    modes = ("depth_array", "rgb_array") if env_id == IDS[0] else ("depth_array",)
    for mode in modes:
        env = gym.make(env_id, render_mode=mode)
        fresh = pickle.loads(pickle.dumps(env))  # before reset
        assert data_equivalence(env.reset(seed=3), fresh.reset(seed=3))
        after_reset = pickle.loads(pickle.dumps(env))
        _same_step(env, after_reset)
        after_step = pickle.loads(pickle.dumps(env))
        _same_step(env, after_step)
        frame = env.render()
        after_render = pickle.loads(pickle.dumps(env))
        assert data_equivalence(frame, after_render.render())
        _same_step(env, after_render)
        for e in (env, fresh, after_reset, after_step, after_render):
            e.close()


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_rollout(env_id: str) -> None:
    a, b = gym.make(env_id), gym.make(env_id)
    assert data_equivalence(a.reset(seed=11), b.reset(seed=11))
    rng = np.random.default_rng(0)
    for _ in range(20):
        action = (0.1 * rng.standard_normal(6)).astype(np.float32)
        assert data_equivalence(a.step(action), b.step(action))
    a.close()
    b.close()


@pytest.mark.parametrize("env_id", IDS)
def test_render_modes_give_frames_of_the_declared_kind(env_id: str) -> None:
    env = gym.make(env_id, render_mode="depth_array")
    env.reset(seed=0)
    depth = env.render()
    h, w = env.unwrapped.intrinsics.shape
    assert depth.shape == (h, w) and depth.dtype == np.float32 and (depth > 0).any()
    env.close()
    plain = gym.make(env_id)
    plain.reset(seed=0)
    assert plain.render() is None  # no render_mode: nothing rendered
    plain.close()
