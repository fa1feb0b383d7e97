"""The DAgger warm start of a pixels policy (``inspect-env train --dagger-rounds``, issue 26 item
1): the teacher's labels drive the camera to alignment through the pixels action map, the pairs
hold the observation PPO sees, and a tiny run writes an imitation zip eval loads."""

from __future__ import annotations

import csv
import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from inspect_env.evaluation import harness
from inspect_env.training import dagger, train_zoo
from inspect_env.training.policies import load_model
from inspect_env.training.policy_io import PolicyIO

torch.set_num_threads(1)
CONFIG = ["--config", "ppo_pixels_dagger.yml"]


def _env(seed: int):
    args, hp = train_zoo.parse_args(CONFIG)
    return train_zoo.make_env_fn(args, hp, seed, 0, dagger=True)(), train_zoo.io_config(hp), hp


@pytest.mark.parametrize("law", [True, False], ids=["law", "proportional"])
def test_the_teacher_labels_align_the_camera_through_the_pixels_action(law):
    env, io, _ = _env(5001)
    teacher = dagger.AdmittancePolicy.for_env(env) if law else None
    env.reset()
    if law:
        teacher.reset()
    start = env.env.info["error_deg"]
    for _ in range(240):  # 8 s
        label = dagger.teacher_label(teacher, env.env.obs, env.env.info, io)
        assert label.shape == (2,) and np.all(np.abs(label) <= 1)
        _, _, terminated, _, info = env.step(label)
        assert not terminated
    env.close()
    assert start > 5 and info["error_deg"] < 0.25  # 35.8 deg to 0.14 (law) in 8 s


def test_the_proportional_label_is_the_error_over_its_time_constant():
    io = train_zoo.io_config(train_zoo.parse_args(CONFIG)[1])
    e = np.radians(2.0)  # 2 deg about the camera's y axis: the normal tilted in x
    info = {"n_true_cam": np.array([-np.sin(e), 0.0, -np.cos(e)]), "in_view": True}
    obs = {"prev_action": np.zeros(6, np.float32)}
    label = dagger.teacher_label(None, obs, info, io)
    np.testing.assert_allclose(label, [0.0, e / (dagger.TAU_S * io.w_max_radps)], rtol=1e-6)
    far = {"n_true_cam": np.array([-1.0, 0.0, -1.0]), "in_view": True}  # 45 deg: clipped
    np.testing.assert_array_equal(dagger.teacher_label(None, obs, far, io), [0.0, 1.0])
    lost = {"n_true_cam": np.full(3, np.nan), "in_view": False}
    np.testing.assert_array_equal(dagger.teacher_label(None, obs, lost, io), [0.0, 0.0])


def test_the_pairs_hold_the_observation_ppo_sees(tmp_path):
    args, hp = train_zoo.parse_args([*CONFIG, "--n-envs", "1"])
    venv = train_zoo.make_vec_env(args, hp, 0)
    model = train_zoo.build_model(args, hp, venv, 0)
    venv.close()
    env, io, _ = _env(5002)
    x, y = dagger.collect(model, env, env.env, io, 1, 3, False, np.random.default_rng(0), 0.0)
    env.close()
    assert x["depth"].shape == (3, 1, 60, 106) and y.shape == (3, 2)  # channel first, as SB3
    wrapped = PolicyIO(gym.make("InspectSurface-v1", **hp["env_kwargs"]), **io.as_dict())
    first, _ = wrapped.reset(seed=5002)
    wrapped.close()
    np.testing.assert_array_equal(x["depth"][0], np.moveaxis(first["depth"], -1, 0))
    np.testing.assert_array_equal(x["prev_action"][0], first["prev_action"])


@pytest.mark.slow
def test_a_tiny_dagger_run_writes_an_imitation_zip_eval_loads(tmp_path, capsys):
    argv = [*CONFIG, "--seed", "3", "--timesteps", "64", "--n-envs", "1", "--eval-every", "64",
            "--eval-episodes", "1", "--eval-s", "0.5", "--out", str(tmp_path), "--hyperparams",
            "n_steps:64", "batch_size:64", "n_epochs:1", "--dagger-rounds", "2",
            "--dagger-episodes", "1", "--dagger-epochs", "3"]  # fmt: skip
    assert train_zoo.main(argv) == 0
    seed = tmp_path / "seed3"
    rows = list(csv.DictReader((seed / "dagger.csv").open()))
    assert [int(r["round"]) for r in rows] == [0, 1] and int(rows[1]["pairs"]) == 30
    assert float(rows[0]["mse_after"]) < float(rows[0]["mse_before"])  # the fit learnt
    cfg = json.loads((seed / "dagger.json").read_text())
    assert cfg["timesteps_trained"] == 0 and cfg["dagger"]["seeds"] == "5003 .. 5004"
    assert cfg["wall_time_s"] >= cfg["dagger"]["wall_time_s"] > 0
    assert json.loads((seed / "policy.json").read_text())["dagger"] == cfg["dagger"]
    loaded = load_model(seed / "dagger.zip")
    assert loaded.io.mode == "pixels" and loaded.needs_image
    out = tmp_path / "ev"
    ev = ["--policy", str(seed / "dagger.zip"), "--scenario", "randomised", "--episodes", "1",
          "--duration", "0.3", "--workers", "1", "--no-plots", "--out", str(out)]  # fmt: skip
    assert harness.main(ev) == 0
    res = json.loads((out / "randomised" / "results.json").read_text())
    assert res["policy"]["interface"] == "pixels" and res["summary"]["n_episodes"] == 1


def test_dagger_on_a_vector_file_is_refused(tmp_path, capsys):
    argv = ["--config", "ppo.yml", "--dagger-rounds", "1", "--out", str(tmp_path)]
    assert train_zoo.main(argv) == 2
    assert "--dagger-rounds warm-starts a PPO pixels file" in capsys.readouterr().err
    assert train_zoo.main([*CONFIG, "--dagger-rounds", "1", "--dagger-lr", "0"]) == 2
    assert "--dagger-lr > 0" in capsys.readouterr().err
