"""``ppo_residual_v2.yml`` (issue 26 item 4): the below-band reward and the speed margin it
declares reach the env and the executed twist (docs/rl.md, "The residual's two gaps")."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import inspect_env  # noqa: F401  (registers the ids)
from inspect_env.core.constants import ACTION_LINEAR_SCALE_MPS
from inspect_env.training import zoo
from inspect_env.training.policy_io import PolicyIO

HP = Path(__file__).resolve().parents[1] / "training" / "hyperparams"
ENV_ID = "InspectSurfaceLite-v1"


@pytest.fixture(scope="module")
def env():
    hp = zoo.load_hyperparams(HP / "ppo_residual_v2.yml", ENV_ID, "ppo")
    kwargs = {k: v for k, v in hp["env_kwargs"].items() if k != "max_episode_steps"}
    e = PolicyIO(gym.make(ENV_ID, **kwargs), **zoo.wrapper_options(hp, PolicyIO))
    yield e
    e.close()


def test_v2_trains_with_the_below_band_reward_and_a_0085_margin(env):
    assert env.unwrapped.cfg.reward.below_band == 1.0
    assert env.io.v_max_mps == pytest.approx(0.085)
    assert env.io.residual_config().v_max_mps == pytest.approx(0.085)


def test_v2_executed_twist_never_commands_more_than_the_margin(env):
    """The largest residuals in every direction: the executed linear speed stays at 0.085 m/s,
    so a servo gain of 1.05 stays under the task's 0.1 m/s."""
    env.reset(seed=5)
    rng = np.random.default_rng(0)
    speeds = []
    for _ in range(12):
        _, _, term, trunc, info = env.step(np.sign(rng.normal(size=2)).astype(np.float32))
        speeds.append(float(np.linalg.norm(info["executed_action"][:3])) * ACTION_LINEAR_SCALE_MPS)
        if term or trunc:
            break
    assert max(speeds) <= 0.085 + 1e-6
    assert max(speeds) > 0.08  # the largest residual does reach the limit (the test can fail)
    assert "below_band" in info["reward_terms"]
