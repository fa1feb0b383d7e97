"""``inspect-env train --config FILE.yml`` (rl-zoo3 files) end to end, and rl-zoo3 itself."""

from __future__ import annotations

import importlib.util
import json
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import stable_baselines3 as sb3
import torch

from inspect_env.core.errors import ConfigError, ModelError
from inspect_env.training import train, zoo
from inspect_env.training.curves import write_curves
from inspect_env.training.policies import RUN_CONFIG_ENTRY, ModelPolicy, load_model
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
        env_id = "InspectSurface-v1" if "pixels" in path.stem else "InspectSurfaceLite-v1"
        assert list(zoo.read_yaml(path)) == [env_id]
        hp = zoo.load_hyperparams(path, env_id, path.stem.split("_")[0])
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


def test_a_sac_residual_with_gsde_starts_at_a_zero_residual(tmp_path):
    """SAC's mean layer is (Linear, Hardtanh) with gSDE; zeroing it used to raise."""
    from stable_baselines3 import SAC

    argv = ["--config", "sac_residual.yml", "--seed", "3", "--timesteps", "64", "--n-envs", "2",
            "--eval-every", "64", "--eval-episodes", "1", "--eval-s", "0.3",
            "--out", str(tmp_path), "--name", "tiny",
            "--hyperparams", *TINY["sac"], "use_sde:True"]  # fmt: skip
    assert train.main(argv) == 0
    model = SAC.load(tmp_path / "seed3" / "tiny.zip", device="cpu")
    assert model.use_sde
    obs = np.stack([model.observation_space.sample() for _ in range(8)])  # PolicyIO: one Box
    action, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(action, 0.0)


def test_each_file_trains_and_writes_model_config_eval_and_curves(runs):
    for stem, folder in runs.items():
        seed = folder / "seed3"
        cfg = json.loads((seed / "tiny.json").read_text())
        mode = "residual" if "residual" in stem else "pixels" if "pixels" in stem else "direct"
        assert cfg["policy_io"]["mode"] == mode
        assert cfg["timesteps_trained"] >= 256 and cfg["hyperparams"]["n_envs"] == 2
        assert (seed / "tiny.zip").is_file() and (seed / "eval.csv").is_file()
        for model in ("tiny", "best"):  # each zip carries its json: the zip alone loads
            with zipfile.ZipFile(seed / f"{model}.zip") as z:
                inside = json.loads(z.read(RUN_CONFIG_ENTRY))
            assert inside == json.loads((seed / f"{model}.json").read_text())
        assert (folder / "curve.png").is_file() and (folder / "curve.csv").is_file()
    two = (runs[FILES[0].stem] / "curve.csv").read_text()
    assert two.startswith("# 2 runs")


def _acts_as_sb3_behind_policy_io(path: Path, loaded, seed: int, steps: int) -> None:
    """The loaded policy's actions equal the SB3 model's through the training wrapper."""
    policy, io = ModelPolicy(loaded), loaded.io
    model = getattr(sb3, loaded.algorithm).load(str(path), device="cpu")
    kw = {"perception_model": "surrogate"}
    if io.mode == "pixels":  # the image env, observed as the run config records it
        kw = {"perception_model": "pipeline", **dict(loaded.env_options())}
    env = gym.make(loaded.env_id, **kw)
    wrapped = PolicyIO(gym.make(loaded.env_id, **kw), **io.as_dict())
    obs, _ = env.reset(seed=seed)
    vec, _ = wrapped.reset(seed=seed)
    policy.reset()
    for _ in range(steps):
        a = policy.act(obs)
        raw = model.predict(vec, deterministic=True)[0]
        if io.mode in ("direct", "pixels"):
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


@pytest.mark.parametrize("stem", [p.stem for p in FILES])
def test_saved_model_acts_as_in_training(runs, stem):
    path = runs[stem] / "seed3" / "tiny.zip"
    _acts_as_sb3_behind_policy_io(path, load_model(path), seed=5, steps=10)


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


@pytest.fixture(scope="module")
def zoo_run(tmp_path_factory) -> Path:
    """A tiny ``python -m rl_zoo3.train`` run of the shipped residual file (a subprocess: importing
    rl_zoo3 patches Gymnasium's TimeLimit process-wide, which would leak into other tests)."""
    if importlib.util.find_spec("rl_zoo3") is None:
        pytest.skip("rl_zoo3 not installed (pip install -e .[rl])")
    logs = tmp_path_factory.mktemp("zoo")
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env",
           "InspectSurfaceLite-v1", "--gym-packages", "inspect_env", "--conf-file",
           str(HP / "ppo_residual.yml"), "-n", "128", "--eval-freq", "-1", "--log-folder",
           str(logs), "--seed", "1", "--hyperparams", "n_envs:2", "n_steps:64",
           "batch_size:64"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    (model,) = logs.glob("ppo/InspectSurfaceLite-v1_*/InspectSurfaceLite-v1.zip")
    return model


def test_rl_zoo3_model_loads_with_the_wrapper_of_its_file(zoo_run):
    """The settings rl-zoo3 leaves beside the model (ENV/config.yml, args.yml) name PolicyIO:
    the loaded policy acts as the SB3 model does behind that wrapper."""
    loaded = load_model(zoo_run)
    assert loaded.algorithm == "PPO" and loaded.io is not None and loaded.io.mode == "residual"
    assert loaded.run_config["env_id"] == "InspectSurfaceLite-v1"
    assert loaded.run_config["seed"] == 1 and loaded.residual.scale == 0.3
    _acts_as_sb3_behind_policy_io(zoo_run, loaded, seed=7, steps=5)


def test_rl_zoo3_model_evaluates_in_inspect_env_eval(zoo_run, tmp_path):
    from inspect_env.evaluation import harness

    out = tmp_path / "res"
    argv = ["--policy", str(zoo_run), "--scenario", "randomised", "--episodes", "1",
            "--duration", "0.5", "--workers", "1", "--no-plots", "--out", str(out)]  # fmt: skip
    harness.main(argv)
    (results,) = out.rglob("results.json")
    assert "InspectSurfaceLite-v1.zip" in results.read_text()


def _zoo_copy(zoo_run: Path, tmp_path: Path, edit) -> Path:
    run = tmp_path / "run"
    shutil.copytree(zoo_run.parent, run)
    config = run / "InspectSurfaceLite-v1" / "config.yml"
    config.write_text(edit(config.read_text()))
    return run / "InspectSurfaceLite-v1.zip"


def test_rl_zoo3_model_with_normalised_observations_is_refused(zoo_run, tmp_path):
    path = _zoo_copy(zoo_run, tmp_path, lambda t: t.replace("norm_obs=False", "norm_obs=True"))
    with pytest.raises(ModelError, match="normalised observations"):
        load_model(path)


def test_rl_zoo3_model_without_policy_io_is_refused(zoo_run, tmp_path):
    path = _zoo_copy(zoo_run, tmp_path, lambda t: t.replace("policy_io.PolicyIO", "x.Other"))
    with pytest.raises(ModelError, match="without the inspect_env.training.policy_io.PolicyIO"):
        load_model(path)


def test_rl_zoo3_best_model_finds_the_settings_of_its_run(zoo_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(zoo_run.parent, run)
    shutil.copy(run / "InspectSurfaceLite-v1.zip", run / "best_model.zip")
    assert zoo.zoo_settings_folder(run / "best_model.zip") == run / "InspectSurfaceLite-v1"
    assert load_model(run / "best_model.zip").io.mode == "residual"


def test_rl_zoo3_settings_are_read_without_constructing_python_objects(tmp_path):
    folder = tmp_path / "m"
    folder.mkdir()
    (tmp_path / "m.zip").write_bytes(b"")
    (folder / "args.yml").write_text("algo: ppo\n")
    (folder / "config.yml").write_text("!!python/object/apply:os.system [echo hi]\n")
    with pytest.raises(ConfigError, match="not readable"):
        zoo.zoo_run_config(tmp_path / "m.zip")


@pytest.mark.parametrize(
    "name, mode, algo, v_max",
    [
        ("residual_ppo", "residual", "PPO", 0.095),
        ("direct_ppo", "direct", "PPO", 0.095),
        ("residual_sac", "residual", "SAC", 0.085),
    ],
)
def test_shipped_rl_policies_load_with_their_interface(name, mode, algo, v_max):
    path = ROOT / "models" / "policies" / f"{name}.zip"
    loaded = load_model(path)
    assert loaded.io is not None and loaded.io.mode == mode and loaded.algorithm == algo
    assert loaded.io.v_max_mps == v_max  # the speed margin it trained with, kept at deployment
    assert path.stat().st_size < 2_000_000
    assert loaded.run_config["hyperparams"] and loaded.run_config["wall_time_s"] > 0


# --- inspect-env train's defaults (issue 28) ----------------------------------------------------
def test_train_without_flags_is_the_ppo_residual_file():
    from inspect_env.training import train_zoo

    assert not train.first_round([])
    args, hp = train_zoo.parse_args([])
    assert args.config == HP / "ppo_residual.yml" and args.algo == "ppo"
    assert zoo.wrapper_options(hp, PolicyIO)["mode"] == "residual"
    assert train.first_round(["--first-round"]) and train.first_round(["--config", "a.json"])


def test_train_help_describes_the_yaml_path(capsys):
    assert train.main(["--help"]) == 0
    text = capsys.readouterr().out
    assert "ppo_residual.yml" in text and "--eval-perception" in text and "--hyperparams" in text
    assert "JSON file of these options" not in text and "--eval-s 8" not in text
    assert "--first-round" in text
    assert train.main(["--first-round", "--help"]) == 0
    text = capsys.readouterr().out
    assert "0.333333 " in text.replace(")", " ") and "0.33333333333333337" not in text


@pytest.mark.parametrize(
    "algo, hp, asked, planned, n_steps, noted",
    [
        ("ppo", {"n_envs": 8, "n_steps": 256, "batch_size": 256}, 1000, 1000, 125, True),
        ("ppo", {"n_envs": 8, "n_steps": 256, "batch_size": 256}, 1001, 1008, 126, True),
        ("ppo", {"n_envs": 8, "n_steps": 256}, 50_000, 51_200, 256, True),  # the shipped run
        ("ppo", {"n_envs": 2, "n_steps": 64}, 256, 256, 64, False),
        ("ppo", {"n_envs": 2, "n_steps": 64, "batch_size": 64}, 20, 20, 10, True),
        ("sac", {"n_envs": 4}, 1001, 1004, None, True),
        ("sac", {"n_envs": 4}, 1000, 1000, None, False),
    ],
)
def test_timesteps_are_planned_in_whole_rollouts(algo, hp, asked, planned, n_steps, noted):
    from inspect_env.training.train_zoo import plan_timesteps

    got, note = plan_timesteps(algo, hp, asked)
    assert got == planned and hp.get("n_steps") == n_steps and (note is not None) == noted
    if algo == "ppo":  # a minibatch never larger than the rollout
        assert hp.get("batch_size", 64) <= hp["n_steps"] * hp["n_envs"]


def test_timesteps_under_one_rollout_train_exactly_that_many(tmp_path, capsys):
    argv = ["--timesteps", "100", "--n-envs", "2", "--eval-every", "1000", "--eval-episodes",
            "1", "--eval-s", "0.2", "--out", str(tmp_path), "--name", "t",
            "--hyperparams", "n_epochs:1", "policy_kwargs:dict(net_arch=[8])"]  # fmt: skip
    assert train.main(argv) == 0
    cfg = json.loads((tmp_path / "seed0" / "t.json").read_text())
    assert cfg["timesteps_trained"] == 100 and cfg["timesteps_asked"] == 100
    assert cfg["hyperparams"]["n_steps"] == 50 and cfg["config_file"].endswith("ppo_residual.yml")
    assert "100 env steps for 100 asked (n_steps 256 -> 50" in capsys.readouterr().out


@pytest.mark.parametrize("name", ["ppo_residual.yml", "training/hyperparams/ppo.yml"])
def test_shipped_files_resolve_by_name_from_any_folder(tmp_path, monkeypatch, name):
    from inspect_env.training import train_zoo

    monkeypatch.chdir(tmp_path)
    args, _ = train_zoo.parse_args(["--config", name])
    assert args.config == HP / Path(name).name and args.config.is_file()
    (tmp_path / "ppo_residual.yml").write_text((HP / "ppo.yml").read_text())
    assert train_zoo.resolve_config(Path("ppo_residual.yml")) == Path("ppo_residual.yml")


def test_unknown_config_names_the_shipped_files(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert train.main(["--config", "nope.yml"]) == 2
    err = capsys.readouterr().err
    assert "nope.yml" in err
    assert all(name in err for name in ("ppo.yml", "ppo_residual.yml", "sac_residual.yml"))


def test_hyperparams_readme_names_only_files_that_exist():
    """Every repository path the README of the hyperparameter files names is there (an installed
    path ``inspect_env/training/x`` is ``training/x`` in the checkout)."""
    text = (HP / "README.md").read_text()
    named = set(re.findall(r"`([\w./-]+/[\w.-]+\.(?:py|md|yml|zip|xml))`", text))
    assert "inspect_env/envs/config.py" in named
    for name in sorted(named):
        for installed in ("training", "controllers", "evaluation", "models"):
            name = name.replace(f"inspect_env/{installed}/", f"{installed}/")
        assert (ROOT / name).is_file(), f"training/hyperparams/README.md names {name}"


def test_a_first_round_option_without_first_round_says_how(tmp_path, capsys):
    assert train.main(["--bc-episodes", "5", "--scale=0.3", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "--bc-episodes, --scale: option(s) of the first-round residual" in err
    assert "add --first-round" in err and not (tmp_path / "o").exists()
    assert train.main(["--no-such-flag"]) == 2
    assert "unrecognized arguments: --no-such-flag" in capsys.readouterr().err


def test_a_file_callback_runs_and_a_burn_in_holds_the_zero_residual(tmp_path):
    """rl-zoo3's ``callback`` key: ``CriticBurnIn`` from the file holds the SAC actor at its
    zero residual for its ``burn_in`` steps (here the whole run) while the critics learn."""
    from stable_baselines3 import SAC

    data = zoo.read_yaml(HP / "sac_residual.yml")
    data["InspectSurfaceLite-v1"]["callback"] = [
        {"inspect_env.training.callbacks.CriticBurnIn": {"burn_in": 10_000}}
    ]
    import yaml

    path = tmp_path / "sac_burn_in.yml"
    path.write_text(yaml.safe_dump(data))
    argv = ["--config", str(path), "--seed", "3", "--timesteps", "256", "--n-envs", "2",
            "--eval-every", "256", "--eval-episodes", "1", "--eval-s", "0.3",
            "--out", str(tmp_path), "--name", "tiny",
            "--hyperparams", *TINY["sac"], "learning_starts:0"]  # fmt: skip
    assert train.main(argv) == 0
    model = SAC.load(tmp_path / "seed3" / "tiny.zip", device="cpu")
    assert model.num_timesteps == 256  # trained (critics from step 1)
    obs = np.stack([model.observation_space.sample() for _ in range(8)])
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], 0.0)
    data["InspectSurfaceLite-v1"]["callback"] = ["inspect_env.training.callbacks.NoSuch"]
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match="callback 'inspect_env.training.callbacks.NoSuch'"):
        zoo.load_hyperparams(path, "InspectSurfaceLite-v1", "sac")
