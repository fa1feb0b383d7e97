"""The base of the policies that wrap the paper's law (controllers/law_wrapper.py)."""

from __future__ import annotations

import numpy as np
import pytest

from inspect_env.controllers.curvature import CurvatureFeedforwardPolicy
from inspect_env.controllers.law_wrapper import AdmittanceWrapper
from inspect_env.controllers.policy import AdmittancePolicy, Policy
from inspect_env.controllers.range_calibration import RangeCalibratedPolicy
from inspect_env.core.errors import ActionError
from inspect_env.envs.env import InspectSurfaceEnv


def _obs(error_cam, valid=1.0):
    return {
        "error_cam": np.asarray(error_cam, np.float32),
        "perception_valid": np.array([valid], np.float32),
        "operator_cmd": np.zeros(6, np.float32),
    }


def test_identity_maps_are_the_law_exactly_dropout_included():
    law, wrapped = AdmittancePolicy(), AdmittanceWrapper()
    rng = np.random.default_rng(3)
    for k in range(120):
        obs = _obs(rng.normal(0, 0.3, 3), valid=0.0 if k % 17 == 5 else 1.0)
        np.testing.assert_array_equal(wrapped.act(obs), law.act(obs))
        np.testing.assert_array_equal(wrapped.last_output.twist_cam, law.last_output.twist_cam)
    wrapped.reset()
    assert wrapped.last_output is None  # the law's state went with the reset


class _Doubled(AdmittanceWrapper):
    """f doubles the error the law sees; g halves the action; counts its resets."""

    def reset_state(self) -> None:
        self.resets = getattr(self, "resets", 0) + 1

    def law_observation(self, observation):
        return {**observation, "error_cam": 2 * np.asarray(observation["error_cam"])}

    def command(self, observation, law_observation, action):
        return (0.5 * action).astype(np.float32)


def test_the_law_steps_on_f_of_the_observation_and_g_shapes_its_action():
    law, wrapped = AdmittancePolicy(), _Doubled()
    wrapped.reset()
    for e in ([0.1, 0.0, 0.0], [0.05, -0.02, 0.0], [0.0, 0.01, 0.0]):
        a_law = law.act(_obs(2 * np.asarray(e)))
        np.testing.assert_array_equal(wrapped.act(_obs(e)), (0.5 * a_law).astype(np.float32))
    wrapped.reset()
    assert wrapped.resets == 2 and isinstance(wrapped, Policy)


@pytest.mark.parametrize("cls", [AdmittanceWrapper, CurvatureFeedforwardPolicy,
                                 RangeCalibratedPolicy])  # fmt: skip
def test_for_env_takes_the_env_control_period(cls):
    env = InspectSurfaceEnv(preset="paper", include_depth=False, ctrl_hz=60)
    policy = cls.for_env(env)
    assert policy.ctrl_dt_s == env.cfg.ctrl_dt_s == policy.inner.ctrl_dt_s
    with pytest.raises(ActionError, match="ctrl_dt_s"):
        cls.for_env(env, ctrl_dt_s=0.1)
    with pytest.raises(ActionError, match="not an InspectSurfaceEnv"):
        cls.for_env(object())
