"""``inspect-env train --ray``: the seeds of a run as Ray tasks give the files and the models of a
local run, seed by seed (SB3 on CPU, one torch thread: bit-identical parameters)."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import pytest
import torch

from inspect_env.training import train

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "training" / "hyperparams" / "ppo_residual.yml"
SEEDS = ("3", "4")


def _argv(out: Path, *extra: str) -> list[str]:
    return ["--config", str(CONFIG), "--seed", *SEEDS, "--timesteps", "128", "--n-envs", "2",
            "--eval-every", "64", "--eval-episodes", "1", "--eval-s", "0.3", "--out", str(out),
            "--name", "tiny", "--hyperparams", "n_steps:32", "batch_size:32", "n_epochs:1",
            "policy_kwargs:dict(net_arch=[8])", *extra]  # fmt: skip


def _params(path: Path) -> dict[str, torch.Tensor]:
    from stable_baselines3 import PPO

    return PPO.load(path, device="cpu").policy.state_dict()


def _eval_rows(path: Path) -> list[dict[str, str]]:
    """eval.csv without its wall-clock column."""
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(path.open())]


def _config(path: Path) -> dict:
    """A run config without what a run on another machine or at another time must differ in."""
    cfg = json.loads(path.read_text())
    for key in ("wall_time_s", "command", "machine"):
        cfg.pop(key)
    cfg["versions"].pop("git_commit", None)
    return cfg


@pytest.mark.slow
def test_seeds_as_ray_tasks_give_the_local_runs_files_and_models(tmp_path, capsys):
    ray = pytest.importorskip("ray")
    local, remote = tmp_path / "local", tmp_path / "ray"
    assert train.main(_argv(local)) == 0
    # a private instance in this process (ray.init through ray_backend.connect), shut down after
    assert train.main(_argv(remote, "--ray", "local")) == 0
    assert not ray.is_initialized()
    assert "2 seeds as Ray tasks" in capsys.readouterr().out
    for seed in SEEDS:
        a, b = local / f"seed{seed}", remote / f"seed{seed}"
        assert sorted(p.name for p in a.iterdir()) == sorted(p.name for p in b.iterdir())
        for name in ("tiny.zip", "best.zip"):
            pa, pb = _params(a / name), _params(b / name)
            assert pa.keys() == pb.keys()
            assert all(torch.equal(pa[k], pb[k]) for k in pa), f"seed {seed} {name}"
        assert _eval_rows(a / "eval.csv") == _eval_rows(b / "eval.csv")
        assert len(_eval_rows(a / "eval.csv")) >= 2
        assert _config(a / "tiny.json") == _config(b / "tiny.json")
        assert "--ray local" in json.loads((b / "tiny.json").read_text())["command"]
    # the seeds differ from each other (the comparison above could not pass by accident)
    p3, p4 = _params(local / "seed3" / "tiny.zip"), _params(local / "seed4" / "tiny.zip")
    assert not all(torch.equal(p3[k], p4[k]) for k in p3)
    for name in ("curve.png", "curve.csv"):
        assert (remote / name).is_file()


def test_without_ray_it_is_one_line_naming_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    out = tmp_path / "never"
    assert train.main(_argv(out, "--ray")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install 'inspect-env[ray]'" in err[0], err
    assert not out.exists()
