"""Tests of inspect_env.controllers.policy: the Policy protocol, the action scaling, perception
dropout, error-rate modes, reset, bad observations, and a closed loop through the action space."""

from __future__ import annotations

import math

import numpy as np
import pytest

from inspect_env.controllers.admittance import AdmittanceConfig, derived
from inspect_env.controllers.policy import AdmittancePolicy, Policy
from inspect_env.controllers.reference_1dof import execute_twist, simulate_1dof
from inspect_env.core.constants import ACTION_ANGULAR_SCALE_RADPS, ACTION_LINEAR_SCALE_MPS
from inspect_env.core.errors import ActionError, ConfigError
from inspect_env.core.frames import alignment_error, rotvec_to_matrix

DT = 1.0 / 30.0
SCALE = np.array([ACTION_LINEAR_SCALE_MPS] * 3 + [ACTION_ANGULAR_SCALE_RADPS] * 3)
NOM = derived(AdmittanceConfig())


def obs(error=(0.0, 0.0, 0.0), valid=1.0, cmd=(0.0,) * 6) -> dict[str, np.ndarray]:
    """An observation as the env builds it (float32 arrays), with the keys the policy reads."""
    return {
        "error_cam": np.asarray(error, dtype=np.float32),
        "perception_valid": np.array([valid], dtype=np.float32),
        "operator_cmd": np.asarray(cmd, dtype=np.float32),
        "pivot_cam": np.array([0.0, 0.0, 0.3], dtype=np.float32),
        "normal_cam": np.array([0.0, 0.0, -1.0], dtype=np.float32),
        "tcp_twist_base": np.zeros(6, dtype=np.float32),
        "prev_action": np.zeros(6, dtype=np.float32),
    }


def test_admittance_policy_is_a_policy_and_scales_the_twist():
    policy = AdmittancePolicy()
    assert isinstance(policy, Policy)
    action = policy.act(obs(error=(0.3, -0.2, 0.0), cmd=(0.02, 0, 0, 0, 0, 0.1)))
    assert action.dtype == np.float32 and action.shape == (6,)
    assert np.all(np.abs(action) <= 1.0)
    twist = policy.last_output.twist_cam
    np.testing.assert_allclose(action, (twist / SCALE).astype(np.float32), rtol=1e-6)


def test_actions_are_clipped_to_the_box():
    policy = AdmittancePolicy(AdmittanceConfig(v_max_mps=5.0), angular_scale_radps=0.01)
    for _ in range(60):
        action = policy.act(obs(error=(0.0, 1.0, 0.0), cmd=(3.0, 0, 0, 0, 0, 2.0)))
    assert action.max() == 1.0 and action.min() >= -1.0


def test_dropout_applies_no_torque_and_lets_the_tilt_coast_down():
    policy = AdmittancePolicy()
    cmd = (0.02, 0.0, 0.0, 0.0, 0.0, 0.0)
    for _ in range(20):
        policy.act(obs(error=(0.0, 0.4, 0.0), cmd=cmd))
    w_before = policy.controller.omega_cam
    v_op_before = policy.controller.v_op_cam
    policy.act(obs(error=(math.nan, 5.0, 0.0), valid=0.0, cmd=cmd))  # stale or garbage error
    out = policy.last_output
    assert out.torque_norm_nm == 0.0 and not out.saturated
    decay = math.exp(-DT / NOM["T_tilt"])
    np.testing.assert_allclose(policy.controller.omega_cam, w_before * decay, rtol=1e-12)
    assert policy.controller.v_op_cam[0] > v_op_before[0]  # operator motion continues


def test_dropout_ignores_the_error_content():
    a, b = AdmittancePolicy(), AdmittancePolicy()
    for p in (a, b):
        p.act(obs(error=(0.2, 0.1, 0.0)))
    act_a = a.act(obs(error=(0.9, -0.9, 0.0), valid=0.0))
    act_b = b.act(obs(error=(0.0, 0.0, 0.0), valid=0.0))
    np.testing.assert_array_equal(act_a, act_b)


def test_reset_clears_the_episode_state():
    policy, fresh = AdmittancePolicy(), AdmittancePolicy()
    for _ in range(15):
        policy.act(obs(error=(0.3, 0.0, 0.0), cmd=(0.01,) * 6))
    policy.reset()
    assert policy.last_output is None
    o = obs(error=(0.1, 0.2, 0.0))
    np.testing.assert_array_equal(policy.act(o), fresh.act(o))


def ideal_1dof_through_policy(policy: AdmittancePolicy, theta0: float, n: int) -> np.ndarray:
    """Close the 1-DOF ideal loop through the action space: twist = action * scale."""
    theta, history = theta0, []
    for _ in range(n):
        history.append(theta)
        action = policy.act(obs(error=(theta, 0.0, 0.0)))
        theta -= float(action[3]) * ACTION_ANGULAR_SCALE_RADPS * DT
    return np.array(history)


def test_policy_loop_matches_the_reference_and_rate_modes_agree():
    """Ideal 1-DOF: the finite difference of the error equals -w exactly, so both modes agree
    with each other and with the reference simulation (up to the float32 observation)."""
    theta0, n = math.radians(30.0), 240
    model = ideal_1dof_through_policy(AdmittancePolicy(), theta0, n)
    diff = ideal_1dof_through_policy(AdmittancePolicy(error_rate="difference"), theta0, n)
    ref = simulate_1dof(theta0, dt_s=DT, duration_s=n * DT).theta_rad
    np.testing.assert_allclose(model, ref, atol=1e-6)
    np.testing.assert_allclose(diff, model, atol=1e-5)


def test_policy_aligns_a_camera_in_3d_through_the_action_space():
    policy = AdmittancePolicy()
    n_world = np.array([0.0, 0.0, 1.0])
    R = np.diag([1.0, -1.0, -1.0]) @ rotvec_to_matrix([0.3, -0.4, 0.0])
    p = np.zeros(3)
    for _ in range(300):
        action = policy.act(obs(error=alignment_error(R.T @ n_world)))
        R, p = execute_twist(R, p, action.astype(float) * SCALE, DT)
    assert np.degrees(np.linalg.norm(alignment_error(R.T @ n_world))) < 0.05


def test_bad_observations_and_arguments_raise():
    policy = AdmittancePolicy()
    o = obs()
    del o["operator_cmd"]
    with pytest.raises(ActionError, match="operator_cmd"):
        policy.act(o)
    with pytest.raises(ActionError, match="error_cam"):
        policy.act(obs(error=(math.nan, 0.0, 0.0)))
    for kwargs, name in (
        ({"ctrl_dt_s": 0.0}, "ctrl_dt_s"),
        ({"linear_scale_mps": -1.0}, "linear_scale_mps"),
        ({"angular_scale_radps": math.nan}, "angular_scale_radps"),
        ({"error_rate": "measured"}, "error_rate"),
    ):
        with pytest.raises(ConfigError, match=name):
            AdmittancePolicy(**kwargs)


@pytest.mark.parametrize("hz", [30, 60])
def test_a_policy_built_for_an_env_runs_at_its_rate_for_fifteen_seconds(hz):
    import gymnasium as gym

    import inspect_env  # noqa: F401 - registers the ids

    env = gym.make("InspectSurfaceLite-v1", ctrl_hz=hz, perception_model="surrogate")
    policy = AdmittancePolicy.for_env(env)
    assert policy.ctrl_dt_s == pytest.approx(1.0 / hz)
    assert env.spec.max_episode_steps == 15 * hz  # the limit is 15 s at any rate
    with pytest.raises(ActionError, match="from the env"):
        AdmittancePolicy.for_env(env, ctrl_dt_s=0.1)
    with pytest.raises(ActionError, match="not an InspectSurfaceEnv"):
        AdmittancePolicy.for_env(object())
    env.close()
