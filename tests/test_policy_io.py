"""The learned policy's interface (inspect_env.training.policy_io): scales, action maps, the
wrapper."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from inspect_env.core.constants import ACTION_ANGULAR_SCALE_RADPS, ACTION_LINEAR_SCALE_MPS
from inspect_env.core.errors import ActionError, ConfigError
from inspect_env.training.policy_io import (
    OBS_CLIP,
    PolicyIO,
    PolicyIOConfig,
    direct_action,
    feature_names,
    observation_space,
    policy_observation,
    residual_action,
)

DIRECT = PolicyIOConfig()  # tilt (w_x, w_y) about the pivot
TWIST = PolicyIOConfig(dofs="twist")
RESIDUAL = PolicyIOConfig(mode="residual", residual={"scale": 0.3, "fade_deg": 2.0})


def _obs(error_deg: float = 10.0) -> dict[str, np.ndarray]:
    e = math.radians(error_deg)
    return {
        "normal_cam": np.array([0.0, -math.sin(e), -math.cos(e)], np.float32),
        "pivot_cam": np.array([0.0, 0.0, 0.3], np.float32),
        "perception_valid": np.ones(1, np.float32),
        "perception_quality": np.array([1.0, 1.0, 1.3], np.float32),
        "error_cam": np.array([e, 0.0, 0.0], np.float32),
        "operator_cmd": np.zeros(6, np.float32),
        "prev_action": np.array([0.4, 0, 0, 0, 0, 1 / 3], np.float32),
    }


def _twist(env_action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(env_action, dtype=float)
    return a[:3] * ACTION_LINEAR_SCALE_MPS, a[3:] * ACTION_ANGULAR_SCALE_RADPS


def test_observation_scales_and_layout():
    x = policy_observation(_obs(10.0), DIRECT)
    assert x.shape == observation_space(DIRECT).shape == (sum(n for _, n in feature_names(DIRECT)),)
    assert x[0] == pytest.approx(1.0, rel=1e-5)  # error_coarse: 10 deg -> 1
    assert x[2] == pytest.approx(5.0)  # error_fine clipped at 5 (1 deg units)
    assert x[4] == pytest.approx(1.0, rel=1e-5)  # error_norm
    assert x[10] == pytest.approx(1.0, rel=1e-5)  # pivot z / standoff
    assert np.abs(x).max() <= OBS_CLIP
    fine = policy_observation(_obs(0.5), DIRECT)
    assert fine[2] == pytest.approx(0.5, rel=1e-4)  # resolution inside the 1 deg band
    prev = x[-6:]  # prev_twist: 0.1 m/s and 1/3 rad/s over (v_max, w_max)
    assert prev[0] == pytest.approx(0.1 / 0.095, rel=1e-5)
    assert prev[5] == pytest.approx((1 / 3) / (0.095 / 0.3), rel=1e-5)


def test_residual_observation_needs_and_scales_the_base_action():
    with pytest.raises(ConfigError, match="base action"):
        policy_observation(_obs(), RESIDUAL)
    x = policy_observation(_obs(), RESIDUAL, np.zeros(6, np.float32))
    assert x.shape == observation_space(RESIDUAL).shape
    assert x.shape[0] == observation_space(DIRECT).shape[0] + 6


@pytest.mark.parametrize("seed", range(20))
@pytest.mark.parametrize("cfg", [DIRECT, TWIST], ids=["tilt", "twist"])
def test_direct_action_never_exceeds_the_speed_limits(seed, cfg):
    a = np.random.default_rng(seed).uniform(-1, 1, cfg.action_size) * 3  # also out of the box
    v, w = _twist(direct_action(a, cfg))
    assert np.linalg.norm(v) <= cfg.v_max_mps * (1 + 1e-6)
    assert np.linalg.norm(w[:2]) <= cfg.w_max_radps * (1 + 1e-6)


def test_a_pure_tilt_about_the_pivot_is_the_orbit():
    """w about the pivot at d gives v_B = w x (0, 0, -d): the pivot point does not move."""
    d = DIRECT.standoff_m
    for v, w in (
        _twist(direct_action(np.array([0.5, -0.3]), DIRECT)),
        _twist(direct_action(np.array([0, 0, 0, 0.5, -0.3, 0.0]), TWIST)),
        _twist(residual_action(np.array([0.5, -0.3]), RESIDUAL)),
    ):
        assert np.linalg.norm(w) > 0.1
        np.testing.assert_allclose(v + np.cross(w, [0.0, 0.0, d]), 0.0, atol=1e-7)
    v, w = _twist(direct_action(np.array([1.0, 1.0]), DIRECT))
    assert np.linalg.norm(w[:2]) == pytest.approx(DIRECT.w_max_radps, rel=1e-5)  # hits both
    assert np.linalg.norm(v) == pytest.approx(DIRECT.v_max_mps, rel=1e-5)  # limits at once
    cam = PolicyIOConfig(twist_point="camera", dofs="twist")
    v, _ = _twist(direct_action(np.array([0, 0, 0, 0.5, -0.3, 0.0]), cam))
    assert np.allclose(v, 0.0)  # about the camera origin: a turn in place


def test_residual_bound_covers_the_moved_box():
    twist = PolicyIOConfig(mode="residual", dofs="twist")
    res = twist.residual_config()
    r = residual_action(np.ones(6), twist)
    assert np.abs(r).max() <= res.bound + 1e-9
    with pytest.raises(ConfigError, match="cut"):
        PolicyIOConfig(mode="residual", residual={"bound": 1.0})


def test_bad_config_and_action_are_refused():
    with pytest.raises(ConfigError, match="mode"):
        PolicyIOConfig(mode="sideways")
    with pytest.raises(ConfigError, match="valid"):
        PolicyIOConfig.from_dict({"scal": 1})
    with pytest.raises(ConfigError, match="residual"):
        PolicyIOConfig(residual={"scale": 0.3})
    with pytest.raises(ActionError):
        direct_action(np.array([np.nan] * 2), DIRECT)
    with pytest.raises(ActionError, match="2 finite"):
        direct_action(np.zeros(6), DIRECT)


@pytest.mark.parametrize("mode", ["direct", "residual"])
def test_wrapper_spaces_and_steps(mode):
    env = PolicyIO(
        gym.make("InspectSurfaceLite-v1", perception_model="surrogate", max_episode_steps=5),
        mode=mode,
    )
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert env.action_space.shape == (2,) and env.action_space.high.max() == 1.0
    for _ in range(5):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs) and np.isfinite(r)
    assert trunc
    env.close()


@pytest.mark.parametrize("mode", ["direct", "residual"])
def test_smooth_penalty_charges_the_change_of_the_policy_action(mode):
    """``smooth_penalty`` (off by default) takes ``k |a_t - a_{t-1}|^2`` of the policy's action
    off the reward, ``a_{-1} = 0`` after each reset; the env itself steps the same."""

    def run(**options):
        env = PolicyIO(
            gym.make("InspectSurfaceLite-v1", perception_model="surrogate", max_episode_steps=9),
            mode=mode,
            **options,
        )
        rewards, penalties = [], []
        for _ in range(2):  # the first action of each episode is charged against zero
            env.reset(seed=3)
            for a in ([0.5, -0.5], [0.5, -0.5], [-1.0, 2.0]):  # 2.0: clipped to the box
                _, r, _, _, info = env.step(np.array(a, np.float32))
                rewards.append(r)
                penalties.append(info.get("smooth_penalty"))
        env.close()
        return np.array(rewards), penalties

    plain, none = run()
    assert none == [None] * 6
    shaped, charged = run(smooth_penalty=2.0)
    want = 2.0 * np.array([0.5, 0.0, 1.5**2 + 1.5**2] * 2)
    np.testing.assert_allclose(charged, want)
    np.testing.assert_allclose(plain - shaped, want, atol=1e-9)
    both, _ = run(smooth_penalty=2.0, action_penalty=0.5)  # and |a_t|^2: 0.5, 0.5, 2 (clipped)
    np.testing.assert_allclose(plain - both, want + 0.5 * np.array([0.5, 0.5, 2.0] * 2), atol=1e-9)


@pytest.mark.parametrize("name", ["smooth_penalty", "action_penalty"])
def test_shaping_penalties_are_checked_and_off_by_default(name):
    assert getattr(PolicyIOConfig(), name) == 0.0
    for bad in (-1.0, float("nan"), "1"):
        with pytest.raises(ConfigError, match=name):
            PolicyIOConfig(**{name: bad})
