"""``inspect-env train --config FILE.yml`` (rl-zoo3 files) end to end, and rl-zoo3 itself."""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import stable_baselines3 as sb3
import torch

from inspect_env.core.errors import ConfigError, ModelError
from inspect_env.training import train, zoo
from inspect_env.training.curves import write_curves
from inspect_env.training.policies import ModelPolicy, load_model
from inspect_env.training.policy_io import PolicyIO, direct_action, residual_action
from inspect_env.training.residual import compose_action

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]
HP = ROOT / "training" / "hyperparams"
FILES = sorted(HP.glob("*.yml"))
TINY = {
    "ppo": ["n_steps:64", "batch_size:64", "n_epochs:2", "policy_kwargs:dict(net_arch=[8])"],
    "sac": ["learning_starts:64", "batch_size:32", "buffer_size:1000",
            "policy_kwargs:dict(net_arch=[8], log_std_init=-3.0)"],
}  # fmt: skip


def _tiny_run(path: Path, out: Path, seeds=("3",)) -> int:
    algo = path.stem.split("_")[0]
    argv = ["--config", str(path), "--seed", *seeds, "--timesteps", "256", "--n-envs", "2",
            "--eval-every", "128", "--eval-episodes", "1", "--eval-s", "0.3", "--out", str(out),
            "--name", "tiny", "--hyperparams", *TINY[algo]]  # fmt: skip
    return train.main(argv)


def test_shipped_files_are_valid_for_their_algorithm():
    assert {p.name for p in FILES} >= {"ppo.yml", "ppo_residual.yml", "sac_residual.yml"}
    for path in FILES:
        hp = zoo.load_hyperparams(path, "InspectSurfaceLite-v1", path.stem.split("_")[0])
        assert zoo.wrapper_options(hp, PolicyIO) is not None


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """One tiny training per shipped file (two seeds for the first, for the curves)."""
    out = {}
    for i, path in enumerate(FILES):
        folder = tmp_path_factory.mktemp(path.stem)
        assert _tiny_run(path, folder, ("3", "4") if i == 0 else ("3",)) == 0
        out[path.stem] = folder
    return out


def test_each_file_trains_and_writes_model_config_eval_and_curves(runs):
    for stem, folder in runs.items():
        seed = folder / "seed3"
        cfg = json.loads((seed / "tiny.json").read_text())
        assert cfg["policy_io"]["mode"] == ("residual" if "residual" in stem else "direct")
        assert cfg["timesteps_trained"] >= 256 and cfg["hyperparams"]["n_envs"] == 2
        assert (seed / "tiny.zip").is_file() and (seed / "eval.csv").is_file()
        assert (folder / "curve.png").is_file() and (folder / "curve.csv").is_file()
    two = (runs[FILES[0].stem] / "curve.csv").read_text()
    assert two.startswith("# 2 runs")


@pytest.mark.parametrize("stem", [p.stem for p in FILES])
def test_saved_model_acts_as_in_training(runs, stem):
    """The loaded policy's actions equal the SB3 model's through the training wrapper."""
    path = runs[stem] / "seed3" / "tiny.zip"
    loaded = load_model(path)
    policy = ModelPolicy(loaded)
    io = loaded.io
    algo = getattr(sb3, loaded.algorithm)
    model = algo.load(str(path), device="cpu")
    env = gym.make("InspectSurfaceLite-v1", perception_model="surrogate")
    wrapped = PolicyIO(
        gym.make("InspectSurfaceLite-v1", perception_model="surrogate"), **io.as_dict()
    )
    obs, _ = env.reset(seed=5)
    vec, _ = wrapped.reset(seed=5)
    policy.reset()
    for _ in range(10):
        a = policy.act(obs)
        raw = model.predict(vec, deterministic=True)[0]
        if io.mode == "direct":
            np.testing.assert_array_equal(a, direct_action(raw, io))
        else:
            inner = wrapped.env  # the ResidualWrapper: same base action, same composition
            base = inner._base_action
            r = residual_action(raw, io)
            expected = compose_action(base, r, inner.config, inner._gate)
            np.testing.assert_array_equal(a, expected)
        obs = env.step(a)[0]
        vec = wrapped.step(raw)[0]
    env.close()
    wrapped.close()


def test_model_with_another_interface_is_refused(runs, tmp_path):
    src = runs["ppo_residual"] / "seed3"
    shutil.copy(src / "tiny.zip", tmp_path / "m.zip")
    cfg = json.loads((src / "tiny.json").read_text())
    cfg["policy_io"] = {"mode": "direct"}
    (tmp_path / "m.json").write_text(json.dumps(cfg))
    with pytest.raises(ModelError, match="observation"):
        load_model(tmp_path / "m.zip")


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "ppo_x.yml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "extra, env, algo, match",
    [
        ("  n_epoch: 3\n", "InspectSurfaceLite-v1", "ppo", r"n_epoch.*valid keys"),
        ("", "InspectSurface-v9", "ppo", "valid: InspectSurfaceLite-v1"),
        ("  n_epochs: 3\n", "InspectSurfaceLite-v1", "sac", r"written for ppo.*valid algorithms"),
        ("  policy_kwargs: \"__import__('os')\"\n", "InspectSurfaceLite-v1", "ppo", "only"),
        ("  frame_stack: 2\n", "InspectSurfaceLite-v1", "ppo", "not supported"),
    ],
)
def test_bad_files_are_refused_with_the_valid_choices(tmp_path, extra, env, algo, match):
    base = (HP / "ppo.yml").read_text()
    path = _write(tmp_path, base + extra)
    with pytest.raises(ConfigError, match=match):
        zoo.load_hyperparams(path, env, algo)


def test_cli_bad_input_exits_2(tmp_path, capsys):
    path = _write(tmp_path, (HP / "ppo.yml").read_text() + "  n_epoch: 3\n")
    assert train.main(["--config", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "n_epoch" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_curves_aggregate_runs(tmp_path):
    rows = "timesteps,wall_s,median_convergence_s,p90_convergence_s,mean_final_error_deg,"
    rows += "success_rate,max_speed_mps,mean_return\n"
    for i, (ok, tc) in enumerate([(0.5, "inf"), (1.0, "3.0")]):
        (tmp_path / f"r{i}").mkdir()
        (tmp_path / f"r{i}" / "eval.csv").write_text(rows + f"100,10,{tc},4,0.3,{ok},0.09,1\n")
    png = write_curves([tmp_path / "r0", tmp_path / "r1"], tmp_path / "c", never_s=15.0)
    lines = png.with_suffix(".csv").read_text().splitlines()
    head, row = lines[1].split(","), [float(x) for x in lines[2].split(",")]
    got = dict(zip(head, row, strict=True))
    assert got["success_rate_mean"] == 0.75 and got["median_convergence_s_max"] == 15.0
    assert got["median_convergence_s_min"] == 3.0


def test_rl_zoo3_trains_with_our_file(tmp_path):
    # find, not import: importing rl_zoo3 patches Gymnasium's TimeLimit process-wide (it adds
    # "TimeLimit.truncated" to infos), which would leak into the other tests of this worker
    if importlib.util.find_spec("rl_zoo3") is None:
        pytest.skip("rl_zoo3 not installed (pip install -e .[zoo])")
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env",
           "InspectSurfaceLite-v1", "--gym-packages", "inspect_env", "--conf-file",
           str(HP / "ppo.yml"), "-n", "128", "--eval-freq", "-1", "--log-folder",
           str(tmp_path), "--seed", "1", "--hyperparams", "n_envs:2", "n_steps:64",
           "batch_size:64"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    assert list(tmp_path.glob("ppo/InspectSurfaceLite-v1_*/InspectSurfaceLite-v1.zip"))


@pytest.mark.parametrize("name, mode", [("residual_ppo", "residual"), ("direct_ppo", "direct")])
def test_shipped_rl_policies_load_with_their_interface(name, mode):
    path = ROOT / "models" / "policies" / f"{name}.zip"
    loaded = load_model(path)
    assert loaded.io is not None and loaded.io.mode == mode and loaded.algorithm == "PPO"
    assert path.stat().st_size < 2_000_000
    assert loaded.run_config["hyperparams"] and loaded.run_config["wall_time_s"] > 0
