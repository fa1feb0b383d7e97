"""``inspect-env train --optimize``: the hyperparameter search (Optuna, rl-zoo3's samplers) run
locally: its files, a continued study, failed and interrupted trials, bad input. Its trials as Ray
tasks: tests/test_train_optimize_ray.py."""

from __future__ import annotations

import csv
import importlib.util
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from inspect_env.training import optimize, train, train_zoo, zoo

pytest.importorskip("optuna")
if importlib.util.find_spec("rl_zoo3") is None:  # found, not imported: importing it patches
    pytest.skip("rl_zoo3 is in the [rl] extra", allow_module_level=True)  # gymnasium (below)

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "training" / "hyperparams" / "ppo_residual.yml"
EVAL = ["--eval-every", "64", "--eval-episodes", "1", "--eval-s", "0.3", "--name", "tiny"]


def _argv(out: Path, *extra: str) -> list[str]:
    return ["--config", str(CONFIG), "--seed", "3", "--timesteps", "128", "--n-envs", "2",
            *EVAL, "--out", str(out), "--optimize", *extra]  # fmt: skip


def _trials(out: Path) -> list[dict[str, str]]:
    return list(csv.DictReader((out / "trials.csv").open()))


def _params(path: Path) -> dict[str, torch.Tensor]:
    from stable_baselines3 import PPO

    return PPO.load(path, device="cpu").policy.state_dict()


def _eval_rows(path: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(path.open())]


def test_a_study_continues_and_refuses_other_settings(tmp_path, capsys):
    out, db = tmp_path / "s", f"sqlite:///{tmp_path / 'study.db'}"
    assert train.main(_argv(out, "--n-trials", "1", "--storage", db)) == 0
    assert train.main(_argv(out, "--n-trials", "1", "--storage", db)) == 0
    rows = _trials(out)
    assert [r["state"] for r in rows] == ["COMPLETE", "COMPLETE"]
    # the second process's sampler did not repeat the first one's draw
    assert rows[0]["params_learning_rate"] != rows[1]["params_learning_rate"]
    assert "1 trials so far" in capsys.readouterr().out
    # the same study with another budget: refused before anything trains
    assert train.main(_argv(out, "--n-trials", "1", "--storage", db, "--timesteps", "64")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "other settings (timesteps_asked)" in err[0], err
    assert len(_trials(out)) == 2


def test_interrupted_failing_and_orphaned_trials_are_marked_failed(tmp_path, monkeypatch, capsys):
    out = tmp_path / "s"
    calls = []

    def breaks(*a, **k):
        calls.append(1)
        raise KeyboardInterrupt if len(calls) == 1 else RuntimeError("diverged")

    monkeypatch.setattr(train_zoo, "train_one", breaks)
    assert train.main(_argv(out, "--n-trials", "2")) == 130  # the first trial interrupted
    assert "interrupted; trials [0] marked failed" in capsys.readouterr().err
    assert train.main(_argv(out, "--n-trials", "2")) == 1  # both raise; the search goes on
    err = capsys.readouterr().err
    assert "trial 1 failed: RuntimeError: diverged" in err and "trial 2 failed" in err
    # a trial left running by a process of this machine that is gone
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    import optuna

    storage, _ = optimize.open_storage(None, out)
    study = optuna.load_study(study_name="ppo_residual-InspectSurfaceLite-v1", storage=storage)
    orphan = study.ask()
    orphan.set_user_attr("owner", f"{socket.gethostname()}:{dead.pid}")
    assert train.main(_argv(out, "--n-trials", "1")) == 1
    assert f"trials [{orphan.number}] of a killed run marked failed" in capsys.readouterr().out
    assert [r["state"] for r in _trials(out)] == ["FAIL"] * 5
    assert not (out / "best_trial.json").exists()


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        (["--n-trials", "0"], "--n-trials must be >= 1"),
        (["--n-trials", "1", "--seed", "1", "2"], "give one --seed"),
        (["--storage", "redis://localhost:6379"], "unknown scheme 'redis'"),
    ],
)
def test_bad_search_input_is_one_line(tmp_path, capsys, extra, says):
    out = tmp_path / "never"
    assert train.main(_argv(out, *extra)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
    assert not out.exists()


def test_search_flags_need_optimize_and_the_file_path(tmp_path, capsys, monkeypatch):
    base = ["--config", str(CONFIG), "--out", str(tmp_path / "never")]
    assert train.main([*base, "--n-trials", "3"]) == 2
    assert "--n-trials: option(s) of a search: add --optimize" in capsys.readouterr().err
    assert train.main(["--first-round", "--optimize", "--out", str(tmp_path / "never")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not on the first-round residual" in err[0], err
    monkeypatch.setitem(sys.modules, "optuna", None)  # import optuna raises ImportError
    assert train.main([*base, "--optimize"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install 'inspect-env[rl]'" in err[0], err
    assert not (tmp_path / "never").exists()


def test_a_trial_file_reads_back_as_sampled():
    import optuna

    base = zoo.read_yaml(CONFIG)["InspectSurfaceLite-v1"]
    trial = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1)).ask()
    sampled = optimize.sample(trial, "ppo", base, 2)
    entry = optimize.trial_entry(base, sampled)
    kwargs = zoo.parse_expression(entry["policy_kwargs"], "policy_kwargs")
    assert kwargs == {"log_std_init": -1.0, **sampled["policy_kwargs"]}  # the file's key kept
    text = optimize.dump_entry("InspectSurfaceLite-v1", entry, ["a header"])
    assert yaml.safe_load(text) == {"InspectSurfaceLite-v1": entry}
    for key in ("gamma", "learning_rate", "n_steps", "batch_size", "n_epochs"):
        assert entry[key] == sampled[key]


def test_the_search_leaves_gymnasiums_time_limit_as_it_was():
    """Importing rl_zoo3 replaces gymnasium's TimeLimit process-wide (rl_zoo3.gym_patches);
    the search puts it back, or every env made after a search in the same process (the
    batched env's comparison with gym.make in tests/test_vector_env.py) would differ."""
    import gymnasium
    import gymnasium.envs.registration

    from inspect_env.training import optimize

    before = gymnasium.wrappers.TimeLimit
    assert before.__name__ == "TimeLimit"  # gymnasium's own (nothing patched it before)
    optimize.import_optuna()
    assert gymnasium.wrappers.TimeLimit is before
    assert getattr(gymnasium.envs.registration, "TimeLimit", before) is before
    assert gymnasium.wrappers.common.TimeLimit is before
    import rl_zoo3.gym_patches  # imported, and its class is not the one in use

    assert rl_zoo3.gym_patches.PatchedTimeLimit is not before
