"""PolicyIO mode ``pixels`` (issue 26 item 1): the depth image and the previous action, nothing
from the perception pipeline; the direct action map; a tiny trained zip through
``inspect-env eval --policy`` and a model with another interface refused."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from inspect_env.core.constants import ACTION_ANGULAR_SCALE_RADPS
from inspect_env.core.errors import ConfigError, InspectEnvError, ModelError
from inspect_env.evaluation import harness
from inspect_env.training import train
from inspect_env.training.policies import ModelPolicy, load_model, resolve_policy
from inspect_env.training.policy_io import (
    PolicyIO,
    PolicyIOConfig,
    direct_action,
    observation_space,
    pixels_observation,
    relative_depth,
)

torch.set_num_threads(1)
PIXELS = PolicyIOConfig(mode="pixels")
RAYCAST = {"depth_obs_source": "raycast", "raycast_method": "analytic"}
PERCEPTION_KEYS = ("normal_cam", "pivot_cam", "perception_valid", "perception_quality",
                   "error_cam")  # fmt: skip


def _image_env(**kw) -> gym.Env:
    return gym.make("InspectSurface-v1", **RAYCAST, **kw)


def test_observation_is_the_image_and_the_previous_action_only():
    space = observation_space(PIXELS)
    assert isinstance(space, gym.spaces.Dict) and set(space.spaces) == {"depth", "prev_action"}
    assert space["depth"].shape == (60, 106, 1) and space["depth"].dtype == np.uint8
    assert space["prev_action"].shape == (2,)
    env = PolicyIO(_image_env(), mode="pixels")
    obs, _ = env.reset(seed=3)
    assert env.observation_space == space and space.contains(obs)
    assert not set(PERCEPTION_KEYS) & set(obs)
    raw = _image_env()  # the same image as the env's own observation, same seed
    raw_obs, _ = raw.reset(seed=3)
    np.testing.assert_array_equal(obs["depth"], raw_obs["depth"])
    assert 0 < np.count_nonzero(obs["depth"]) and np.ptp(obs["depth"]) > 0  # a real image
    env.close()
    raw.close()


def test_the_observation_ignores_every_perception_field():
    rng = np.random.default_rng(0)
    depth = rng.integers(0, 256, (60, 106, 1), dtype=np.uint8)
    w = 0.5 * PIXELS.w_max_radps / ACTION_ANGULAR_SCALE_RADPS  # half the tilt rate about x
    base = {"depth": depth, "prev_action": np.array([0, 0, 0, w, -2 * w, 0], np.float32)}
    x = pixels_observation(base, PIXELS)
    np.testing.assert_array_equal(x["depth"], depth)
    np.testing.assert_allclose(x["prev_action"], [0.5, -1.0], rtol=1e-5)
    noisy = {**base, **{k: rng.normal(size=3).astype(np.float32) for k in PERCEPTION_KEYS}}
    y = pixels_observation(noisy, PIXELS)
    np.testing.assert_array_equal(y["depth"], x["depth"])
    np.testing.assert_array_equal(y["prev_action"], x["prev_action"])


def test_the_relative_image_is_the_gradient_about_the_centre_without_holes():
    cols = np.arange(106)
    code = np.broadcast_to(100 + cols // 2, (60, 106)).astype(np.uint8)[:, :, None].copy()
    code[5, 7], code[6, 90] = 0, 255  # no data, beyond the range
    rel = relative_depth(code, 2.0)[:, :, 0].astype(int)
    ref = int(np.median(code[24:36, 47:59]))  # the central 12 x 12
    assert rel[30, 53] == 128 + 2 * (code[30, 53, 0] - ref)
    np.testing.assert_array_equal(
        rel[20, 40:60], np.clip(128 + 2 * (code[20, 40:60, 0] - ref), 1, 255)
    )
    assert rel[5, 7] == rel[6, 90] == 128  # holes and far pixels at the centre's level
    assert rel.min() >= 1 and rel.max() <= 255
    holes = np.zeros_like(code)  # nothing valid: flat
    assert np.all(relative_depth(holes, 2.0) == 128)
    obs = {"depth": code, "prev_action": np.zeros(6, np.float32)}
    np.testing.assert_array_equal(pixels_observation(obs, PIXELS)["depth"], code)  # gain 0: as is
    relative = PolicyIOConfig(mode="pixels", depth_gain=2.0)
    np.testing.assert_array_equal(pixels_observation(obs, relative)["depth"][:, :, 0], rel)


def test_the_previous_action_is_the_executed_tilt_read_back():
    env = PolicyIO(_image_env(), mode="pixels")
    env.reset(seed=4)
    for a in ([0.3, -0.6], [1.0, 1.0], [-0.2, 0.0]):
        obs, *_ = env.step(np.array(a, np.float32))
        executed = direct_action(np.array(a), PIXELS)  # [1, 1] is scaled down to v_max
        want = executed[3:5] * ACTION_ANGULAR_SCALE_RADPS / PIXELS.w_max_radps
        np.testing.assert_allclose(obs["prev_action"], want, rtol=1e-4, atol=1e-6)
    env.close()


def test_the_action_map_is_the_direct_one():
    env = PolicyIO(_image_env(), mode="pixels")
    env.reset(seed=5)
    sent = []
    inner_step = env.env.step
    env.env.step = lambda action: (sent.append(np.asarray(action)), inner_step(action))[1]
    a = np.array([0.7, -0.4], np.float32)
    env.step(a)
    np.testing.assert_array_equal(sent[0], direct_action(a, PIXELS))
    env.close()


def test_bad_set_ups_are_refused():
    with pytest.raises(ConfigError, match="needs the depth image"):
        PolicyIO(gym.make("InspectSurfaceLite-v1", perception_model="surrogate"), mode="pixels")
    with pytest.raises(ConfigError, match="tilt only"):
        PolicyIOConfig(mode="pixels", dofs="twist")
    with pytest.raises(ConfigError, match="for mode 'pixels' only"):
        PolicyIOConfig(mode="direct", depth_gain=2.0)
    with pytest.raises(ConfigError, match="depth_gain must be a finite number >= 0"):
        PolicyIOConfig(mode="pixels", depth_gain=-1.0)
    with pytest.raises(ConfigError, match="needs the depth image"):
        pixels_observation({"prev_action": np.zeros(6, np.float32)}, PIXELS)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    """A tiny pixels PPO trained with the shipped file (2 envs, 128 steps)."""
    out = tmp_path_factory.mktemp("pixels")
    argv = ["--config", "ppo_pixels.yml", "--seed", "3", "--timesteps", "128", "--n-envs", "2",
            "--eval-every", "128", "--eval-episodes", "1", "--eval-s", "0.3", "--out", str(out),
            "--name", "tiny", "--hyperparams", "n_steps:64", "batch_size:64", "n_epochs:1",
            "policy_kwargs:dict(net_arch=[8])"]  # fmt: skip
    assert train.main(argv) == 0
    return out / "seed3" / "tiny.zip"


def test_a_trained_zip_loads_with_its_interface_and_acts_as_in_training(tiny):
    cfg = json.loads(tiny.with_suffix(".json").read_text())
    assert cfg["env_id"] == "InspectSurface-v1" and cfg["policy_io"]["mode"] == "pixels"
    assert cfg["env"]["include_depth"] and cfg["env"]["depth_obs_source"] == "raycast"
    assert cfg["policy_io"]["depth_gain"] == 2.0  # the shipped file's relative image
    loaded = load_model(tiny)
    assert loaded.needs_image and loaded.io.mode == "pixels"
    assert dict(loaded.env_options()) == RAYCAST
    resolved = resolve_policy(tiny)
    assert resolved.needs_image and dict(resolved.env) == RAYCAST
    policy = ModelPolicy(loaded)
    env = _image_env()
    obs, _ = env.reset(seed=7)
    for _ in range(5):
        a = policy.act(obs)
        raw = loaded.model.predict(pixels_observation(obs, loaded.io), deterministic=True)[0]
        np.testing.assert_array_equal(a, direct_action(raw, loaded.io))
        obs = env.step(a)[0]
    env.close()


def test_eval_runs_a_trained_zip_on_the_observation_its_json_records(tiny, tmp_path, capsys):
    out = tmp_path / "ev"
    argv = ["--policy", str(tiny), "--scenario", "randomised", "--episodes", "1",
            "--duration", "0.3", "--workers", "1", "--no-plots", "--out", str(out)]  # fmt: skip
    assert harness.main(argv) == 0
    assert "image env (depth image ray-cast, no render)" in capsys.readouterr().out
    res = json.loads((out / "randomised" / "results.json").read_text())
    assert res["env"]["image"] and res["policy"]["interface"] == "pixels"
    assert res["env"]["options"]["depth_obs_source"] == "raycast"
    assert res["summary"]["n_episodes"] == 1
    rendered = tmp_path / "ev_render"
    assert harness.main([*argv[:-1], str(rendered), "--depth-obs", "render"]) == 0
    assert "image env (full depth render)" in capsys.readouterr().out
    res = json.loads((rendered / "randomised" / "results.json").read_text())
    assert res["env"]["options"]["depth_obs_source"] == "render"


def test_a_model_with_another_interface_is_refused(tiny, tmp_path):
    shutil.copy(tiny, tmp_path / "m.zip")
    cfg = json.loads(tiny.with_suffix(".json").read_text())
    cfg["policy_io"] = {"mode": "direct"}
    (tmp_path / "m.json").write_text(json.dumps(cfg))
    with pytest.raises(ModelError, match="observes a Dict, the interface gives a Box"):
        load_model(tmp_path / "m.zip")


def test_training_a_pixels_file_on_the_image_free_env_is_refused(tmp_path, capsys):
    argv = ["--config", "ppo_pixels.yml", "--env", "InspectSurfaceLite-v1",
            "--out", str(tmp_path)]  # fmt: skip
    assert train.main(argv) == 2
    assert "no entry for env 'InspectSurfaceLite-v1'" in capsys.readouterr().err
    argv = ["--config", "ppo_pixels.yml", "--eval-perception", "surrogate", "--out", str(tmp_path)]
    assert train.main(argv) == 2
    assert "makes no depth image" in capsys.readouterr().err


# --- every command that runs a policy builds the env the pixels zip records -----------------
def _job_env(job) -> dict:
    from inspect_env.evaluation import parallel as P

    env = P.make_env(job)
    try:
        cfg = env.cfg
        return {"image": cfg.include_depth, "depth_obs_source": cfg.depth_obs_source,
                "raycast_method": cfg.raycast_method}  # fmt: skip
    finally:
        env.close()


RECORDED = {"image": True, **RAYCAST}


def test_stress_runs_a_trained_zip_on_the_observation_its_json_records(tiny, tmp_path, capsys):
    from inspect_env.evaluation import stress
    from inspect_env.evaluation import sweep as S

    out = tmp_path / "st"
    argv = ["--stress", "servo_gain", "--policy", str(tiny), "--stress-levels", "2",
            "--stress-episodes", "1", "--duration", "0.3", "--workers", "1", "--no-plots",
            "--out", str(out)]  # fmt: skip
    assert harness.main(argv) == 0, capsys.readouterr().err
    sweep = json.loads((out / "tiny" / "servo_gain" / "sweep.json").read_text())
    assert sweep["spec"]["image"] and dict(sweep["spec"]["policy_env"]) == RAYCAST
    episodes = (out / "tiny" / "servo_gain" / "episodes.jsonl").read_text().splitlines()
    assert len(episodes) == 2  # both levels ran (a pixels policy on the image-free env raises)
    spec = stress.spec_of(harness.build_parser().parse_args(argv), argv)
    (group,) = stress.groups_of(spec, out)
    assert _job_env(S.job_of(group.spec, group.settings[0])) == RECORDED
    rendered = [*argv, "--depth-obs", "render"]
    args = harness.build_parser().parse_args(rendered)
    (group,) = stress.groups_of(stress.spec_of(args, rendered), out, args.depth_obs)
    assert _job_env(S.job_of(group.spec, {}))["depth_obs_source"] == "render"
    assert group.spec.depth_obs == "render"  # its sweep.json records the flag as sweep's does


def test_sweep_runs_a_trained_zip_on_the_observation_its_json_records(tiny, tmp_path, capsys):
    from inspect_env.evaluation import sweep as S

    out = tmp_path / "sw"
    argv = ["--param", "servo_gain=0.9,1.1", "--policy", str(tiny), "--episodes", "1",
            "--duration", "0.3", "--workers", "1", "--no-plots", "--out", str(out)]  # fmt: skip
    assert S.main(argv) == 0, capsys.readouterr().err
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 3  # nominal + 2
    spec = S._spec(S.build_parser().parse_args(argv))
    assert _job_env(S.job_of(spec, {"servo_gain": 0.9})) == RECORDED
    assert S.main([*argv[:-1], str(tmp_path / "sw2"), "--perception", "surrogate"]) == 2
    assert "--perception surrogate makes no depth image" in capsys.readouterr().err


def test_sweep_depth_obs_reaches_the_env_and_sweep_json(tiny, tmp_path, capsys):
    """``sweep --depth-obs render`` (eval's flag, one declaration) runs a ray-cast zip on the
    rendered image, records the flag and the env in sweep.json, and a resume needs it again."""
    from inspect_env.evaluation import sweep as S

    out = tmp_path / "sw"
    argv = ["--param", "servo_gain=1.1", "--policy", str(tiny), "--episodes", "1",
            "--duration", "0.1", "--workers", "1", "--no-plots", "--out", str(out),
            "--depth-obs", "render"]  # fmt: skip
    spec = S._spec(S.build_parser().parse_args(argv))
    rendered = {**RAYCAST, "depth_obs_source": "render"}
    assert spec.depth_obs == "render" and spec.image and dict(spec.policy_env) == rendered
    assert _job_env(S.job_of(spec, {"servo_gain": 1.1})) == {"image": True, **rendered}
    assert S.main(argv) == 0, capsys.readouterr().err
    stored = json.loads((out / "sweep.json").read_text())["spec"]
    assert stored["depth_obs"] == "render" and dict(stored["policy_env"]) == rendered
    assert S.main(argv[:-2]) == 2  # the same folder without the flag: another sweep
    assert "differs in: policy_env, depth_obs" in capsys.readouterr().err


def test_dataset_depth_obs_reaches_the_env_it_records(tiny, tmp_path, monkeypatch):
    minari = pytest.importorskip("minari")
    from inspect_env.cli import main as cli

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    argv = ["dataset", "--id", "inspect/test-rendered-v0", "--policy", str(tiny), "--episodes",
            "1", "--duration", "0.1", "--depth-obs", "render"]  # fmt: skip
    assert cli(argv) == 0
    spec = minari.load_dataset("inspect/test-rendered-v0").spec.env_spec
    assert spec.kwargs["include_depth"] and spec.kwargs["depth_obs_source"] == "render"


def test_dataset_records_a_trained_zip_on_the_observation_its_json_records(
    tiny, tmp_path, monkeypatch
):
    minari = pytest.importorskip("minari")
    from inspect_env.cli import main as cli

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    argv = ["dataset", "--id", "inspect/test-pixels-v0", "--policy", str(tiny), "--episodes",
            "1", "--seed", "5", "--duration", "0.3"]  # fmt: skip
    assert cli(argv) == 0
    ds = minari.load_dataset("inspect/test-pixels-v0")
    (ep,) = list(ds.iterate_episodes())
    n = ep.actions.shape[0]
    assert n == 9 and ep.observations["depth"].shape == (n + 1, 60, 106, 1)
    kwargs = ds.spec.env_spec.kwargs
    assert ds.spec.env_spec.id == "InspectSurface-v1" and kwargs["include_depth"]
    assert {k: kwargs[k] for k in RAYCAST} == RAYCAST
    env = ds.recover_environment()
    obs, _ = env.reset(seed=5)  # the recorded image, from the env the spec rebuilds
    np.testing.assert_array_equal(obs["depth"], ep.observations["depth"][0])
    env.close()


def test_the_bridge_and_replay_refuse_a_ray_cast_zip_in_one_line(tiny, tmp_path, capsys):
    from inspect_env.cli import main as cli
    from inspect_env.cli import real

    args = real._bridge_parser().parse_args(["--robot", "127.0.0.9", "--policy", str(tiny)])
    with pytest.raises(InspectEnvError, match="observes the ray-cast depth image") as exc:
        real.build_bridge(args, None)  # before it reaches for the arm
    assert "\n" not in str(exc.value)
    out = tmp_path / "rp"
    assert cli(["replay", str(tmp_path), "--policy", str(tiny), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "observes the ray-cast depth image" in err and "\n" not in err
    assert not out.exists()
    rendered = tmp_path / "rendered.zip"  # the same policy trained on the render: it runs
    shutil.copy(tiny, rendered)
    cfg = json.loads(tiny.with_suffix(".json").read_text())
    cfg["env"]["depth_obs_source"] = "render"
    rendered.with_suffix(".json").write_text(json.dumps(cfg))
    policy, needs_depth = real.load_policy(str(rendered), 1 / 30)
    assert needs_depth and isinstance(policy, ModelPolicy)


def test_compare_and_the_report_name_the_ray_cast_image(tiny, tmp_path, capsys):
    from inspect_env.evaluation import compare

    argv = ["--policy", str(tiny), "--scenario", "randomised", "--episodes", "1",
            "--duration", "0.3", "--workers", "1", "--no-plots", "--out"]  # fmt: skip
    ray, rendered = tmp_path / "ray", tmp_path / "rendered"
    assert harness.main([*argv, str(ray)]) == 0
    assert harness.main([*argv, str(rendered), "--depth-obs", "render"]) == 0
    assert "image env (depth image ray-cast);" in (ray / "report.md").read_text()
    assert "image env;" in (rendered / "report.md").read_text()
    out = tmp_path / "cmp"
    assert compare.main([str(ray), str(rendered), "--no-plots", "--out", str(out)]) == 0
    lines = (out / "comparison.md").read_text().splitlines()
    (ray_line,) = [x for x in lines if x.startswith("- **") and f"({ray};" in x]
    (render_line,) = [x for x in lines if x.startswith("- **") and f"({rendered};" in x]
    assert "image (depth image ray-cast), estimator" in ray_line
    assert ", image, estimator" in render_line
