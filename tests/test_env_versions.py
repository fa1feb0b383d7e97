"""Versioned ids (issue 27 item 4): -v1 is the current reward, -v0 keeps the reward before
issue 14 with everything else unchanged, and a saved policy names the id it was trained on."""

from __future__ import annotations

import importlib.util
import warnings
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import inspect_env  # noqa: F401  (registers the ids)
from inspect_env.core.errors import EnvVersionWarning
from inspect_env.envs.config import RewardWeights
from inspect_env.envs.registration import (
    ENV_ID,
    LITE_ENV_ID,
    env_id,
    id_version,
    version_mismatch,
)
from inspect_env.envs.rewards import REWARD_WEIGHTS_V0, weighted_sum

FAST = {"perception_model": "surrogate"}
POLICIES = Path(inspect_env.__file__).resolve().parents[1] / "models" / "policies"
needs_sb3 = pytest.mark.skipif(
    importlib.util.find_spec("stable_baselines3") is None, reason="needs the [rl] extra"
)


def test_ids():
    assert (ENV_ID, LITE_ENV_ID) == ("InspectSurface-v1", "InspectSurfaceLite-v1")
    assert env_id(False, 0) == "InspectSurfaceLite-v0"
    for id_ in (ENV_ID, LITE_ENV_ID, env_id(True, 0), env_id(False, 0)):
        assert id_ in gym.registry
    assert id_version("InspectSurface-v12") == 12 and id_version("not an id") is None


def _rollout(id_: str, steps: int = 40, **options):
    env = gym.make(id_, **FAST, **options)
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    out = [obs]
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-0.3, 0.3, 6).astype(np.float32))
        out.append((obs, r, term, trunc, info))
        if term or trunc:
            break
    return env, out


def test_v0_and_v1_differ_only_in_the_reward():
    env0, run0 = _rollout(env_id(False, 0))
    env1, run1 = _rollout(LITE_ENV_ID)
    assert env0.unwrapped.cfg.reward == REWARD_WEIGHTS_V0
    assert env1.unwrapped.cfg.reward == RewardWeights()
    assert len(run0) == len(run1) > 1
    np.testing.assert_array_equal(run0[0]["error_cam"], run1[0]["error_cam"])
    rewards0, rewards1 = [], []
    for (o0, r0, t0, u0, i0), (o1, r1, t1, u1, i1) in zip(run0[1:], run1[1:], strict=True):
        for key in o0:
            np.testing.assert_array_equal(o0[key], o1[key])
        assert (t0, u0) == (t1, u1)
        assert i0["reward_terms"] == i1["reward_terms"]
        assert i0["error_deg"] == i1["error_deg"] or np.isnan(i0["error_deg"])
        assert r0 == pytest.approx(weighted_sum(i0["reward_terms"], REWARD_WEIGHTS_V0))
        assert r1 == pytest.approx(weighted_sum(i1["reward_terms"], RewardWeights()))
        rewards0.append(r0)
        rewards1.append(r1)
    assert rewards0 != rewards1


def test_v0_reward_is_the_old_one_every_step_negative_and_ending_free():
    """Before issue 14 no step paid and termination cost nothing (so ending early paid)."""
    box = {"workspace_m": ((5, 6), (5, 6), (5, 6))}  # excludes the start: the first step ends
    for id_, cost in ((env_id(False, 0), 0.0), (LITE_ENV_ID, RewardWeights().terminated)):
        env = gym.make(id_, **FAST, **box)
        env.reset(seed=1)
        _, r, terminated, _, info = env.step(np.zeros(6, np.float32))
        assert terminated and info["reward_terms"]["terminated"] == 1.0
        w = env.unwrapped.cfg.reward
        assert r - weighted_sum({**info["reward_terms"], "terminated": 0.0}, w) == pytest.approx(
            cost
        )
    w0 = REWARD_WEIGHTS_V0
    aligned = {"alignment_deg": 0.1, "in_band": 1.0, "terminated": 0.0, "action_effort": 0.0}
    aligned |= {"speed_violation": 0.0, "standoff": 0.0, "operator_tracking": 0.0}
    assert weighted_sum(aligned, w0) < 0 < weighted_sum(aligned, RewardWeights())


def test_a_reward_option_goes_on_top_of_the_versions_own_weights():
    env = gym.make(env_id(False, 0), reward={"standoff": -1.0}, **FAST)
    assert env.unwrapped.cfg.reward == replace(REWARD_WEIGHTS_V0, standoff=-1.0)
    env = gym.make(LITE_ENV_ID, reward={"standoff": -1.0}, **FAST)
    assert env.unwrapped.cfg.reward == replace(RewardWeights(), standoff=-1.0)


def test_batched_v0_has_the_v0_reward():
    envs = gym.make_vec(
        env_id(False, 0), num_envs=2, vectorization_mode="vector_entry_point", **FAST
    )
    assert all(e.cfg.reward == REWARD_WEIGHTS_V0 for e in envs.unwrapped.envs)
    envs.close()


def test_version_mismatch():
    assert version_mismatch(None, LITE_ENV_ID) is None  # not recorded: nothing to say
    assert version_mismatch(LITE_ENV_ID, LITE_ENV_ID) is None
    message = version_mismatch("InspectSurfaceLite-v0", LITE_ENV_ID)
    assert "InspectSurfaceLite-v0" in message and LITE_ENV_ID in message


@needs_sb3
def test_shipped_policies_record_their_id_and_another_version_warns():
    from inspect_env.training.policies import load_model, resolve_policy, warn_on_version

    with warnings.catch_warnings():
        warnings.simplefilter("error", EnvVersionWarning)
        resolved = resolve_policy(POLICIES / "residual_ppo.zip")  # trained on -v1: silent
        sac = resolve_policy(POLICIES / "residual_sac.zip")
    assert resolved.details["trained_on"] == sac.details["trained_on"] == LITE_ENV_ID
    loaded = load_model(POLICIES / "residual_ppo.zip")
    with pytest.warns(EnvVersionWarning, match="trained on InspectSurfaceLite-v1"):
        warn_on_version(loaded, env_id(False, 0))
    # The behaviour-cloned residual was trained before issue 14's reward: -v0.
    with pytest.warns(EnvVersionWarning, match="InspectSurfaceLite-v0 and runs on"):
        resolve_policy(POLICIES / "residual_sac_bc.zip")


@needs_sb3
def test_train_records_the_id_it_trains_on():
    from inspect_env.training import train

    args = train.parse_args(["--perception", "surrogate"])
    assert train.make_run_config(args, [])["env_id"] == LITE_ENV_ID
