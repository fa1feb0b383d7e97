"""Residual wrapper, ``inspect-env train`` end to end, and loading saved models as policies."""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from inspect_env.controllers.policy import AdmittancePolicy
from inspect_env.core.constants import ACTION_LINEAR_SCALE_MPS
from inspect_env.core.errors import ConfigError, InspectEnvError, ModelError
from inspect_env.envs.env import InspectSurfaceEnv
from inspect_env.training import train
from inspect_env.training.policies import ModelPolicy, load_model, resolve_policy, run_config_path
from inspect_env.training.residual import (
    BASE_KEY,
    ResidualConfig,
    ResidualWrapper,
    compose_action,
    residual_gate,
)

torch.set_num_threads(1)

TINY = (
    "--first-round --timesteps 200 --n-envs 2 --vec dummy --eval-episodes 1 --eval-every 150 "
    "--eval-s 0.3 "
    "--episode-s 1 --learning-starts 50 --net-arch 8 --batch-size 16 --buffer-size 1000 "
    "--checkpoint-every 100 --name tiny --seed 3 --burn-in 100 --fade-deg 3 "
    "--bc-episodes 1 --bc-iterations 5 --bc-teacher theta_max_deg=6"
).split()


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory) -> Path:
    """A few hundred SAC steps with an 8-unit network, through ``train.main`` (with a tiny
    behaviour-cloning warm start, and the actor learning after 100 steps of critic burn-in)."""
    out = tmp_path_factory.mktemp("run")
    assert train.main([*TINY, "--out", str(out)]) == 0
    return out / "tiny.zip"


@pytest.fixture(scope="module")
def env_obs() -> list[dict]:
    env = InspectSurfaceEnv(preset="randomised", include_depth=False)
    obs, _ = env.reset(seed=10_000)
    seq = [obs]
    for _ in range(4):
        obs = env.step(np.full(6, 0.05, np.float32))[0]
        seq.append(obs)
    env.close()
    return seq


def test_tiny_training_writes_a_reproducible_run(tiny_model: Path) -> None:
    out = tiny_model.parent
    cfg = json.loads(run_config_path(tiny_model).read_text())
    assert cfg["residual"] and cfg["algorithm"] == "SAC" and cfg["seed"] == 3
    assert cfg["flags"]["timesteps"] == 200 and "stable_baselines3" in cfg["versions"]
    assert cfg["command"].startswith("inspect-env train --first-round --timesteps 200")
    assert (out / "best.zip").is_file() and any((out / "checkpoints").iterdir())
    assert any((out / "tb").rglob("events.out.tfevents*"))
    rows = (out / "eval.csv").read_text().splitlines()
    assert rows[0].startswith("timesteps,") and len(rows) >= 3
    assert (out / "tiny_curve.png").stat().st_size > 0
    assert (out / "bc_loss.csv").is_file() and cfg["flags"]["bc_teacher"] == {"theta_max_deg": 6}


def test_saved_policy_runs_in_the_harness(tiny_model: Path, env_obs: list[dict]) -> None:
    resolved = resolve_policy(tiny_model)
    assert resolved.details["residual"] and resolved.details["algorithm"] == "SAC"
    policy = resolved.make(None, 1.0 / 30.0)
    policy.reset()
    for obs in env_obs:
        a = policy.act(obs)
        assert a.shape == (6,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)


def _actions(policy: ModelPolicy, seq: list[dict]) -> np.ndarray:
    policy.reset()
    return np.array([policy.act(o) for o in seq])


def test_save_load_round_trip_gives_identical_actions(tiny_model, env_obs, tmp_path) -> None:
    first = load_model(tiny_model)
    copy = tmp_path / "copy.zip"
    first.model.save(copy)
    shutil.copy(run_config_path(tiny_model), run_config_path(copy))
    second = load_model(copy)
    a1, a2 = _actions(ModelPolicy(first), env_obs), _actions(ModelPolicy(second), env_obs)
    np.testing.assert_array_equal(a1, a2)
    sample = first.model.observation_space.sample()
    np.testing.assert_array_equal(
        first.model.predict(sample, deterministic=True)[0],
        second.model.predict(sample, deterministic=True)[0],
    )


def test_predict_is_deterministic(tiny_model, env_obs) -> None:
    policy = ModelPolicy(load_model(tiny_model))
    np.testing.assert_array_equal(_actions(policy, env_obs), _actions(policy, env_obs))


def test_zero_residual_is_the_admittance_law() -> None:
    env = ResidualWrapper(InspectSurfaceEnv(preset="paper", include_depth=False))
    ref_env = InspectSurfaceEnv(preset="paper", include_depth=False)
    base = AdmittancePolicy(ctrl_dt_s=ref_env.cfg.ctrl_dt_s)
    obs, _ = env.reset(seed=7)
    ref_obs, _ = ref_env.reset(seed=7)
    base.reset()
    for _ in range(5):
        assert env.observation_space.contains(obs)
        a_ref = base.act(ref_obs)
        np.testing.assert_array_equal(obs[BASE_KEY], a_ref)
        obs, _, _, _, info = env.step(np.zeros(6, np.float32))
        np.testing.assert_array_equal(info["executed_action"], a_ref)
        ref_obs = ref_env.step(a_ref)[0]
    env.close()
    ref_env.close()


finite = st.floats(-1e3, 1e3, allow_nan=False, width=32)


@settings(max_examples=300, deadline=None)
@given(
    base=st.lists(finite, min_size=6, max_size=6),
    res=st.lists(finite, min_size=6, max_size=6),
    scale=st.floats(1e-3, 5.0),
    bound=st.floats(1e-3, 5.0),
    v_max=st.floats(1e-3, 0.4),
    w_max=st.floats(1e-3, 2.0),
    gate=st.floats(-1.0, 2.0),
)
def test_clipping_never_exceeds_the_limits(base, res, scale, bound, v_max, w_max, gate) -> None:
    cfg = ResidualConfig(scale=scale, bound=bound, v_max_mps=v_max, w_max_radps=w_max)
    a = compose_action(base, res, cfg, gate)
    assert a.dtype == np.float32 and np.all(np.abs(a) <= 1.0)
    assert np.linalg.norm(a[:3].astype(float)) * ACTION_LINEAR_SCALE_MPS <= v_max
    assert np.linalg.norm(a[3:5].astype(float)) <= w_max


def test_missing_and_corrupt_files_are_refused(tmp_path) -> None:
    with pytest.raises(ModelError, match="not found"):
        load_model(tmp_path / "nothing.zip")
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"this is not a zip")
    with pytest.raises(ModelError, match="corrupt"):
        load_model(bad)


def test_corrupt_run_config_is_refused(tiny_model, tmp_path) -> None:
    copy = tmp_path / "m.zip"
    shutil.copy(tiny_model, copy)
    run_config_path(copy).write_text("{ not json")
    with pytest.raises(ModelError, match="not valid JSON"):
        load_model(copy)


def test_model_for_another_observation_layout_is_refused(tiny_model, tmp_path) -> None:
    copy = tmp_path / "m.zip"
    shutil.copy(tiny_model, copy)
    cfg = json.loads(run_config_path(tiny_model).read_text())
    cfg["residual_config"]["keys"] = ["error_cam", "tcp_pose_base"]
    run_config_path(copy).write_text(json.dumps(cfg))
    with pytest.raises(ModelError, match=r"\['normal_cam'.*in the model but not in the env"):
        load_model(copy)


def test_non_dict_model_is_refused(tmp_path) -> None:
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", gym.make("Pendulum-v1"), n_steps=8, batch_size=8, device="cpu")
    model.save(tmp_path / "pendulum.zip")
    with pytest.raises(ModelError, match="observation: model takes Box"):
        load_model(tmp_path / "pendulum.zip")


def test_residual_fades_out_near_alignment_and_without_perception() -> None:
    cfg = ResidualConfig(fade_deg=3.0)
    obs = {"perception_valid": np.array([1.0]), "error_cam": np.array([np.radians(1.5), 0, 0])}
    assert residual_gate(obs, cfg) == pytest.approx(0.5)
    assert residual_gate({**obs, "perception_valid": np.array([0.0])}, cfg) == 0.0
    assert residual_gate(obs, ResidualConfig()) == 1.0
    base = np.array([0.1, 0, 0, 0.05, 0, 0], np.float32)
    np.testing.assert_array_equal(compose_action(base, np.ones(6), cfg, 0.0), base)


def _gate_at(error_deg: float, cfg: ResidualConfig) -> float:
    obs = {
        "perception_valid": np.array([1.0]),
        "error_cam": np.array([0, np.radians(error_deg), 0]),
    }
    return residual_gate(obs, cfg)


def test_inside_the_hold_zone_the_residual_is_off_and_the_law_alone_acts() -> None:
    cfg = ResidualConfig(fade_deg=2.0, hold_deg=0.5)
    assert [_gate_at(e, cfg) for e in (0.0, 0.3, 0.5)] == [0.0, 0.0, 0.0]
    assert _gate_at(1.25, cfg) == pytest.approx(0.5)  # linear from 0.5 deg (0) to 2 deg (1)
    assert [_gate_at(e, cfg) for e in (2.0, 10.0)] == [1.0, 1.0]
    step = ResidualConfig(hold_deg=0.5)  # no fade: a step at the hold zone's edge
    assert [_gate_at(e, step) for e in (0.4, 0.6)] == [0.0, 1.0]
    # Without a hold zone the linear fade is as before (the shipped policies' gate).
    assert _gate_at(1.5, ResidualConfig(fade_deg=3.0)) == pytest.approx(0.5)
    base = np.array([0.1, 0, 0, 0.05, 0, 0], np.float32)
    gate = _gate_at(0.3, cfg)
    np.testing.assert_array_equal(compose_action(base, np.ones(6), cfg, gate), base)
    # An old run config (no hold_deg) loads with the zone off.
    assert ResidualConfig.from_dict({"fade_deg": 2.0}).hold_deg == 0.0


@pytest.mark.parametrize("fade, hold", [(2.0, 2.0), (2.0, 3.0), (0.0, -0.1), (0.0, 90.0)])
def test_a_hold_zone_not_under_the_fade_is_refused(fade, hold) -> None:
    with pytest.raises(ConfigError, match="hold_deg"):
        ResidualConfig(fade_deg=fade, hold_deg=hold)


def test_a_saved_policy_is_one_file(tiny_model, env_obs, tmp_path) -> None:
    from inspect_env.training.policies import RUN_CONFIG_ENTRY, embed_run_config

    alone = tmp_path / "alone.zip"  # a copy without its .json still rebuilds the residual
    shutil.copy(tiny_model, alone)
    cfg = json.loads(run_config_path(tiny_model).read_text())
    loaded = load_model(alone)
    assert loaded.residual == ResidualConfig.from_dict(cfg["residual_config"])
    assert cfg["provenance"]["command"].startswith("inspect-env train ")
    a = ModelPolicy(loaded).act(env_obs[0])
    np.testing.assert_array_equal(a, ModelPolicy(load_model(tiny_model)).act(env_obs[0]))
    bare = tmp_path / "bare.zip"  # an old-style zip with no config anywhere: refused by name
    with zipfile.ZipFile(tiny_model) as src, zipfile.ZipFile(bare, "w") as dst:
        for name in src.namelist():
            if name != RUN_CONFIG_ENTRY:
                dst.writestr(name, src.read(name))
    with pytest.raises(ModelError, match=r"residual policy .*/bare\.json is missing"):
        load_model(bare)
    embed_run_config(bare, cfg)  # and the config put back makes it whole again
    assert load_model(bare).residual == loaded.residual


def test_shipped_policy_loads(tmp_path) -> None:
    path = Path(__file__).parents[1] / "models" / "policies" / "residual_sac_bc.zip"
    loaded = load_model(path)
    assert loaded.residual is not None and loaded.algorithm == "SAC" and not loaded.needs_image
    assert path.stat().st_size < 3_000_000
    copy = tmp_path / "residual_sac.zip"  # the zip alone, as someone would mail it
    shutil.copy(path, copy)
    assert load_model(copy).residual == loaded.residual


def test_surrogate_perception_applies_to_training_envs_only():
    args = train.parse_args(["--perception", "surrogate"])
    assert train.env_kwargs(args, training=True)["perception_model"] == "surrogate"
    assert "perception_model" not in train.env_kwargs(args, training=False)  # evaluation: pipeline
    assert train.env_kwargs(train.parse_args([]), training=True)["perception_model"] == "pipeline"


def test_resolve_policy_takes_every_spec_the_bridge_and_eval_take() -> None:
    from inspect_env.controllers.policy import AdmittancePolicy
    from inspect_env.controllers.range_calibration import RangeCalibratedPolicy

    assert isinstance(resolve_policy("admittance").make(None, 1 / 30), AdmittancePolicy)
    rc = resolve_policy("admittance-rangecal").make(None, 1 / 60)
    assert isinstance(rc, RangeCalibratedPolicy) and rc.ctrl_dt_s == pytest.approx(1 / 60)
    by_path = resolve_policy("inspect_env.controllers.policy:AdmittancePolicy")
    assert isinstance(by_path.make(None, 1 / 30), AdmittancePolicy)
    with pytest.raises(InspectEnvError, match="module:attr"):
        resolve_policy("nosuchmodule:thing")
    with pytest.raises(InspectEnvError, match="Policy protocol"):
        resolve_policy("math:pi")
    with pytest.raises(InspectEnvError, match="admittance-rangecal"):
        resolve_policy("admitance")


def test_timesteps_below_learning_starts_warns(capsys) -> None:
    args = train.parse_args(["--timesteps", "100", "--learning-starts", "500"])
    assert args.timesteps == 100
    assert "no gradient step" in capsys.readouterr().err
    train.parse_args(["--timesteps", "1000", "--learning-starts", "500"])
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--eval-episodes", "0"], "--eval-episodes must be >= 1, got 0"),
        (["--episode-s", "-1"], "--episode-s must be > 0 s, got -1.0"),
        (["--eval-s", "0"], "--eval-s must be > 0 s"),
        (["--eval-every", "0"], "--eval-every must be >= 1 env steps"),
        (["--gamma", "2"], r"--gamma must be in (0, 1], got 2.0"),
        (["--learning-rate", "-1"], "--learning-rate must be > 0"),
        (["--seed", "-3"], "--seed must be >= 0"),
        (["--batch-size", "0"], "--batch-size must be >= 1"),
        (["--torch-threads", "0"], "--torch-threads must be >= 1"),
        (["--net-arch", "64,x"], "--net-arch must be layer sizes >= 1"),
        (["--eval-seed", "5", "--seed", "5"], "--eval-seed must be > --seed"),
    ],
)
def test_bad_train_flags_are_refused_before_anything_runs(flags, message, tmp_path, capsys):
    out = tmp_path / "never"
    assert train.main(["--first-round", *flags, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err and not out.exists()


def test_residual_on_the_curvature_base_with_zero_residual_is_that_controller() -> None:
    """ResidualConfig.base picks the base controller (issue 26 item 3: a residual for scanning
    on admittance-curvature-track); a zero residual executes that controller's action."""
    from inspect_env.controllers.curvature import CurvatureFeedforwardPolicy, tracking_policy

    kw = dict(preset="randomised", include_depth=False, operator={"kind": "scan"})
    cfg = ResidualConfig(base="admittance-curvature-track", scale=0.3, bound=2.2)
    env = ResidualWrapper(InspectSurfaceEnv(**kw), cfg)
    assert isinstance(env.base, CurvatureFeedforwardPolicy)
    assert env.base.cfg.tracking_gain_per_s > 0
    ref_env = InspectSurfaceEnv(**kw)
    base = tracking_policy(ctrl_dt_s=ref_env.cfg.ctrl_dt_s)
    obs, _ = env.reset(seed=3)
    ref_obs, _ = ref_env.reset(seed=3)
    base.reset()
    for _ in range(8):
        a_ref = base.act(ref_obs)
        obs, _, _, _, info = env.step(np.zeros(6, np.float32))
        np.testing.assert_array_equal(
            info["executed_action"], compose_action(a_ref, np.zeros(6), cfg)
        )
        ref_obs = ref_env.step(info["executed_action"])[0]
    env.close()
    ref_env.close()
    with pytest.raises(InspectEnvError, match="base must be one of"):
        ResidualConfig(base="curvature")
