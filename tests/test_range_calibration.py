"""The experimental range calibration (controllers/range_calibration.py): the fit recovers a
range-proportional bias exactly, rejects what it cannot trust, and in the closed loop beats the
plain controller on planes, where the model is exact; an operator cancels it."""

from __future__ import annotations

import numpy as np
import pytest

from inspect_env.controllers.policy import AdmittancePolicy
from inspect_env.controllers.range_calibration import (
    RangeCalibratedPolicy,
    RangeCalibrationConfig,
    fit_range_bias,
)
from inspect_env.core.errors import ConfigError
from inspect_env.core.frames import rotvec_to_matrix
from inspect_env.envs import metrics as M
from inspect_env.envs.env import InspectSurfaceEnv
from inspect_env.envs.rollout import rollout


def test_the_fit_recovers_a_range_proportional_bias():
    rng = np.random.default_rng(0)
    R = rotvec_to_matrix([0.3, -0.2, 0.1])
    n_true = R @ np.array([0.01, -0.02, -1.0])
    n_true /= np.linalg.norm(n_true)
    c_true = np.array([2e-3, -5e-3, 0.0])  # 0.1 deg of tilt at 0.3 m
    z = np.concatenate([np.linspace(0.3, 0.1, 60), np.linspace(0.1, 0.3, 60)])
    n_base = n_true + z[:, None] * (R @ c_true)
    n0, c = fit_range_bias(n_base, z, R)
    np.testing.assert_allclose(c, c_true, atol=1e-12)
    assert np.degrees(np.arccos(np.clip(n0 @ n_true, -1, 1))) < 1e-4
    # With noise the bias at 0.3 m is known to sigma / (sqrt(k) std(z)) * 0.3 per axis (the
    # lever of a 0.2 m dip is what limits the method: 0.09 deg here for 0.2 deg per frame).
    sigma = np.radians(0.2)
    noisy = n_base + rng.normal(0, sigma, n_base.shape)
    _, c_noisy = fit_range_bias(noisy, z, R)
    bound = 3 * np.sqrt(2) * sigma / (np.sqrt(len(z)) * np.std(z)) * 0.3
    assert np.linalg.norm(c_noisy - c_true) * 0.3 < bound


def test_config_rejects_out_of_range_values():
    for bad in ({"near_m": 0.05}, {"speed_mps": 0.2}, {"min_frames": 3}, {"start_deg": 0}):
        with pytest.raises(ConfigError):
            RangeCalibrationConfig(**bad)


def _final(policy, seed: int) -> tuple[float, float]:
    env = InspectSurfaceEnv(preset="paper", include_depth=False)
    trace, _ = rollout(env, policy, seed, 450)
    env.close()
    return M.final_error_deg(trace.error_deg), float(np.nanmax(trace.linear_speed_mps))


def test_on_planes_it_beats_the_plain_controller_within_the_speed_limit():
    """Measured (paper preset, seeds 0-2): final 0.018 / 0.058 / 0.060 deg with it against
    0.126 / 0.251 / 0.117 without, peak speed 0.077 m/s; the randomised preset (where curved
    kinds can get worse) is in docs/fusion.md."""
    for seed in range(3):
        cal = RangeCalibratedPolicy()
        with_cal, peak = _final(cal, seed)
        without, _ = _final(AdmittancePolicy(), seed)
        assert cal.calibrated and cal.phase == "track"
        assert peak <= 0.1 * 1.05
        assert with_cal < 0.6 * without, (seed, with_cal, without)


def test_an_operator_command_cancels_the_calibration():
    policy = RangeCalibratedPolicy()
    obs = {
        "error_cam": np.zeros(3, np.float32),
        "perception_valid": np.ones(1, np.float32),
        "operator_cmd": np.array([0.01, 0, 0, 0, 0, 0], np.float32),
        "normal_cam": np.array([0, 0, -1.0], np.float32),
        "pivot_cam": np.array([0, 0, 0.3], np.float32),
        "tcp_pose_base": np.zeros(6, np.float32),
    }
    action = policy.act(obs)
    assert policy.phase == "track" and not policy.calibrated
    np.testing.assert_allclose(action, AdmittancePolicy().act(obs))


def test_a_dip_that_loses_perception_turns_back_and_ends_in_bounded_time():
    policy = RangeCalibratedPolicy()
    seen = {
        "error_cam": np.zeros(3, np.float32),
        "perception_valid": np.ones(1, np.float32),
        "operator_cmd": np.zeros(6, np.float32),
        "normal_cam": np.array([0, 0, -1.0], np.float32),
        "pivot_cam": np.array([0, 0, 0.3], np.float32),
        "tcp_pose_base": np.zeros(6, np.float32),
    }
    axial = []
    while policy.phase == "align":  # converged: the dip starts
        policy.act(seen)
    assert policy.phase == "dip_in"
    lost = {**seen, "perception_valid": np.zeros(1, np.float32)}
    for _ in range(1000):  # never valid again
        axial.append(float(policy.act(lost)[2]))
        if policy.phase == "track":
            break
    assert policy.phase == "track" and not policy.calibrated
    n_in = sum(a > 0 for a in axial)
    n_out = sum(a < 0 for a in axial)
    leg = 1.5 * (0.3 - 0.1) / 0.06 * 30
    assert n_in <= leg + 1 and n_out <= leg + 1  # bounded, and as far out as in
    assert abs(n_in - n_out) <= 1
