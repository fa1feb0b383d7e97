"""``ppo_residual_v3.yml`` (issues 23 and 26 item 4): trained on the real perception, with a hold
zone in which the paper's law alone holds the final alignment (docs/rl.md, "v3")."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import inspect_env  # noqa: F401  (registers the ids)
from inspect_env.training import zoo
from inspect_env.training.policy_io import PolicyIO, PolicyIOConfig
from inspect_env.training.residual import ResidualWrapper, residual_gate

HP = Path(__file__).resolve().parents[1] / "training" / "hyperparams"
ENV_ID = "InspectSurfaceLite-v1"


def _perceived_deg(obs) -> float:
    return math.degrees(float(np.linalg.norm(obs["error_cam"])))


def test_v3_trains_on_the_pipeline_and_leaves_the_final_alignment_to_the_law():
    hp = zoo.load_hyperparams(HP / "ppo_residual_v3.yml", ENV_ID, "ppo")
    kwargs = {k: v for k, v in hp["env_kwargs"].items() if k != "max_episode_steps"}
    assert kwargs["perception_model"] == "pipeline"
    io = PolicyIOConfig.from_dict(zoo.wrapper_options(hp, PolicyIO))
    cfg = io.residual_config()
    assert (cfg.hold_deg, cfg.fade_deg, cfg.v_max_mps) == (0.5, 2.0, pytest.approx(0.085))
    env = ResidualWrapper(gym.make(ENV_ID, **kwargs), cfg)
    try:
        obs, _ = env.reset(seed=3)
        for _ in range(450):  # the law alone (a zero residual) until it is well inside the zone
            if obs["perception_valid"][0] > 0.5 and _perceived_deg(obs) < 0.4:
                break
            obs, _, term, trunc, _ = env.step(np.zeros(6, np.float32))
            assert not (term or trunc)
        else:
            pytest.fail("the law did not bring the perceived error under 0.4 deg in 15 s")
        _, _, _, _, info = env.step(np.ones(6, np.float32))  # the largest residual
        np.testing.assert_array_equal(info["executed_action"], info["base_action"])
        # Without the hold zone the same residual would act here (the test can fail).
        assert residual_gate(obs, dataclasses.replace(cfg, hold_deg=0.0)) > 0.1
    finally:
        env.close()
