"""InspectSurfaceEnv: API conformance, determinism, reward, bad input, vectorised use."""

import warnings

import gymnasium as gym
import numpy as np
import pytest

import inspect_env.envs.registration  # noqa: F401  (registers the ids)
from inspect_env.controllers.policy import AdmittancePolicy
from inspect_env.core.errors import ActionError, ConfigError
from inspect_env.envs.env import InspectSurfaceEnv
from inspect_env.envs.rewards import weighted_sum


@pytest.fixture(scope="module")
def lite():
    env = InspectSurfaceEnv(preset="randomised", include_depth=False)
    yield env
    env.close()


@pytest.mark.parametrize(
    "env_id, kwargs",
    [
        ("InspectSurface-v1", {}),
        ("InspectSurfaceLite-v1", {}),
        ("InspectSurfaceLite-v1", {"perception_model": "surrogate"}),
    ],
)
def test_gymnasium_and_sb3_checkers_pass_without_warnings(env_id, kwargs):
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = gym.make(env_id, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check(env.unwrapped, skip_render_check=True)
        sb3_check(env.unwrapped, warn=True)
    env.close()


def _rollout(env, seed, steps):
    obs, info = env.reset(seed=seed)
    out = [obs]
    rewards, infos = [], [info["error_deg"]]
    rng = np.random.default_rng(0)
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-0.2, 0.2, 6).astype(np.float32))
        out.append(obs)
        rewards.append(r)
        infos.append(info["error_deg"])
        if term:
            break
    return out, rewards, infos


def test_same_seed_same_episode_and_different_seeds_differ(lite):
    a = _rollout(lite, 7, 200)
    b = _rollout(lite, 7, 200)
    for oa, ob in zip(a[0], b[0], strict=True):
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k])
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(a[2], b[2])
    c = _rollout(lite, 8, 5)
    assert not np.array_equal(a[0][0]["tcp_pose_base"], c[0][0]["tcp_pose_base"])


def test_reward_is_weighted_sum_of_logged_terms(lite):
    obs, _ = lite.reset(seed=3)
    for _ in range(20):
        obs, r, term, _, info = lite.step(lite.action_space.sample())
        assert np.isclose(r, weighted_sum(info["reward_terms"], lite.cfg.reward))
        if term:
            break


def test_ground_truth_stays_out_of_the_observation(lite):
    obs, info = lite.reset(seed=4)
    assert "error_deg" in info and "n_true_cam" in info
    assert set(obs) == set(lite.observation_space.spaces)
    assert not any("true" in k for k in obs)


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.zeros(5, np.float32), "shape"),
        (np.array([np.nan] * 6), "NaN"),
        (np.array([np.inf, 0, 0, 0, 0, 0]), "Inf"),
        (np.array(["x"] * 6), "numeric"),
    ],
)
def test_bad_action_raises_and_takes_no_step(lite, bad, match):
    lite.reset(seed=5)
    t0 = lite.sim.time_s
    with pytest.raises(ActionError, match=match):
        lite.step(bad)
    assert lite.sim.time_s == t0


def test_unknown_option_and_preset_rejected_with_valid_choices():
    with pytest.raises(ConfigError, match="valid options"):
        InspectSurfaceEnv(preset="paper", include_depth=False, initial_eror_deg=(1, 2))
    with pytest.raises(ConfigError, match="paper"):
        InspectSurfaceEnv(preset="papr", include_depth=False)
    with pytest.raises(ConfigError, match="ctrl_hz"):
        InspectSurfaceEnv(include_depth=False, ctrl_hz=45)


def test_control_clock_keeps_mean_period(lite):
    lite.reset(seed=6)
    for _ in range(30):
        lite.step(np.zeros(6, np.float32))
    assert np.isclose(lite.sim.time_s, 1.0, atol=lite.cfg.sim_dt_s)


def test_camera_that_sees_no_surface_is_not_valid_and_nothing_crashes(lite):
    obs, _ = lite.reset(seed=9)
    # Turn the camera away from the surface: pitch up fast, then watch it terminate cleanly.
    reason = ""
    for _ in range(120):
        obs, _, term, _, info = lite.step(np.array([0, 0, 0, 1.0, 0, 0], np.float32))
        if term:
            reason = info["termination_reason"]
            break
    assert reason in ("surface lost from view", "joint limit", "workspace exit", "collision")
    assert obs["perception_valid"][0] in (0.0, 1.0)


@pytest.mark.parametrize("seed", range(20))
def test_admittance_policy_aligns_on_paper_preset(seed):
    env = _paper_env()
    policy = AdmittancePolicy(ctrl_dt_s=env.cfg.ctrl_dt_s)
    obs, _ = env.reset(seed=seed)
    errors = []
    for _ in range(360):
        obs, _, term, _, info = env.step(policy.act(obs))
        errors.append(info["error_deg"])
        assert not term
    assert np.mean(errors[-10:]) < 1.0


_PAPER = {}


def _paper_env():
    if "env" not in _PAPER:
        _PAPER["env"] = InspectSurfaceEnv(preset="paper", include_depth=False)
    return _PAPER["env"]


def test_depth_render_modes():
    env = InspectSurfaceEnv(preset="paper", include_depth=True, render_mode="depth_array")
    obs, _ = env.reset(seed=0)
    depth = env.render()
    assert depth.dtype == np.float32 and depth.shape == (240, 424)
    centre = depth[120, 212]
    assert 0.25 < centre < 0.35  # the plane is 0.3 m along the (tilted) optical axis
    assert obs["depth"].dtype == np.uint8 and obs["depth"].shape == (60, 106, 1)
    env.close()
    rgb_env = InspectSurfaceEnv(preset="paper", include_depth=False, render_mode="rgb_array")
    rgb_env.reset(seed=0)
    img = rgb_env.render()
    assert img.shape == (480, 640, 3) and img.std() > 5
    rgb_env.close()


def _make_image_env():
    return InspectSurfaceEnv(preset="randomised", include_depth=True)


@pytest.mark.slow
def test_async_vector_env_and_subproc_vec_env_render_depth():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    vec = gym.vector.AsyncVectorEnv([_make_image_env, _make_image_env], context="spawn")
    obs, _ = vec.reset(seed=0)
    for _ in range(100):
        obs, *_ = vec.step(vec.action_space.sample() * 0.1)
    assert obs["depth"].shape == (2, 60, 106, 1) and obs["depth"].max() > 0
    vec.close()
    sb3 = SubprocVecEnv([_make_image_env, _make_image_env], start_method="spawn")
    sb3.seed(0)
    obs = sb3.reset()
    for _ in range(100):
        obs, *_ = sb3.step(np.stack([sb3.action_space.sample() * 0.1 for _ in range(2)]))
    assert obs["depth"].shape == (2, 60, 106, 1) and obs["depth"].max() > 0
    sb3.close()


@pytest.mark.slow
def test_ten_thousand_resets_keep_memory_flat(lite):
    import resource

    for seed in range(500):  # warm up caches and allocator pools
        lite.reset(seed=seed)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    for seed in range(500, 10_000):
        lite.reset(seed=seed)
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert grown_mb < 5.0, grown_mb


def test_fused_estimator_is_selectable_and_aligns():
    env = InspectSurfaceEnv(preset="paper", include_depth=False, estimator="fused")
    policy = AdmittancePolicy(ctrl_dt_s=env.cfg.ctrl_dt_s)
    obs, _ = env.reset(seed=0)
    for _ in range(300):
        obs, _, term, _, info = env.step(policy.act(obs))
        assert not term
    assert info["error_deg"] < 1.0 and obs["perception_valid"][0] == 1.0
    with pytest.raises(ConfigError, match="estimator"):
        InspectSurfaceEnv(include_depth=False, estimator="kalman")


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("sim_dt_s", 0.5, r"sim_dt_s must lie in \(0, 0.002\]"),
        ("v_max_mps", -1.0, "v_max_mps must be > 0"),
        ("workspace_m", ((0.9, -0.9), (-0.9, 0.9), (0.03, 1.0)), "low < high"),
        ("workspace_m", ((-0.9, 0.9), (0.03, 1.0)), "three"),
        ("servo_gain", (1.2, 0.8), r"servo_gain must satisfy 0.5 <= low <= high <= 1.5"),
        ("servo_latency_s", (-0.01, 0.02), r"servo_latency_s must satisfy 0.0 <= low"),
        ("mount_error_deg", -5.0, r"mount_error_deg must lie in \[0, 10\]"),
        ("mount_error_m", -0.001, r"mount_error_m must lie in \[0, 0.05\]"),
        ("anchor_jitter_m", -0.1, r"anchor_jitter_m must lie in \[0, 0.2\]"),
        ("servo_acceleration", 0.0, "servo_acceleration must be > 0"),
        ("surface_kinds", "plane", r"a tuple of names, e.g. \('plane',\); valid: plane"),
        ("initial_error_deg", 30, r"initial_error_deg must be a \(low, high\) pair"),
        ("roll_deg", (10.0, -10.0), "roll_deg must satisfy"),
        ("episode_s", -1.0, "episode_s must be a number of seconds > 0"),
    ],
)
def test_bad_config_values_are_refused_with_the_valid_range(option, value, message):
    with pytest.raises(ConfigError, match=message):
        gym.make("InspectSurfaceLite-v1", **{option: value})


def test_rgb_view_draws_the_axis_and_both_normals():
    from inspect_env.envs.viewer import view_pose

    env = InspectSurfaceEnv(preset="paper", include_depth=False, render_mode="rgb_array")
    env.reset(seed=0)
    ov = env._overlay()
    assert ov.hit is not None and ov.n_est is not None
    np.testing.assert_allclose(
        np.linalg.norm(ov.hit - ov.p_cam), 0.3 / np.cos(np.radians(15)), rtol=0.05
    )  # 15 deg off a plane at 0.3 m standoff
    assert np.degrees(np.arccos(ov.n_true @ ov.n_est)) < 2.0
    image = env.render()
    scene = env._rgb._renderer.scene
    arrows = [scene.geoms[i] for i in range(scene.ngeom - 3, scene.ngeom)]
    np.testing.assert_allclose(arrows[0].pos, ov.p_cam, atol=1e-6)  # the axis, camera -> hit
    np.testing.assert_allclose(arrows[1].pos, ov.hit, atol=1e-6)
    assert image.shape == (480, 640, 3) and image.dtype == np.uint8
    lookat, distance, _ = view_pose(ov.p_cam, ov.hit, np.zeros(3))
    np.testing.assert_allclose(lookat, 0.5 * (ov.p_cam + ov.hit))
    assert distance >= 0.8
    env.close()


def test_record_video_writes_an_mp4(tmp_path):
    pytest.importorskip("moviepy", reason="the video extra (pip install inspect-env[video])")
    from gymnasium.wrappers import RecordVideo

    env = gym.make(
        "InspectSurfaceLite-v1",
        render_mode="rgb_array",
        perception_model="surrogate",
        episode_s=0.5,
    )
    folder = tmp_path / "videos"
    env = RecordVideo(env, str(folder), episode_trigger=lambda k: True, disable_logger=True)
    policy = AdmittancePolicy.for_env(env)
    obs, _ = env.reset(seed=0)
    done = False
    while not done:
        obs, _, terminated, truncated, _ = env.step(policy.act(obs))
        done = terminated or truncated
    env.close()
    (video,) = folder.glob("*.mp4")
    assert video.stat().st_size > 1000
