"""``inspect-env train --optimize --ray HOST:PORT``: the trials of a hyperparameter search as Ray
tasks on a loopback head (``ray start --head`` on this machine, one CPU, its own temp dir,
process group and token, as tests/test_ray_cluster.py starts it). Each trial's files come back
under --out, and its file trained here, as any hyperparameter file is, gives the Ray trial's
model bit for bit (SB3 on CPU, one torch thread). The search runs as the command, in a process
of its own: a process that has joined a cluster with a token keeps Ray's token mode for its
life, and the real-time tests after this one start private Ray instances in this process. Slow
(Ray start-up); skipped without Ray."""

from __future__ import annotations

import csv
import json
import os
import secrets
import subprocess
import tempfile
from pathlib import Path

import pytest
import torch
import yaml
from test_ray_cluster import CLI, _free_port, _node, _stop, _wait_for_cpus

from inspect_env.training import train, train_zoo

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "training" / "hyperparams" / "ppo_residual.yml"
EVAL = ["--eval-every", "64", "--eval-episodes", "1", "--eval-s", "0.3", "--name", "tiny"]


@pytest.fixture
def head(monkeypatch):
    """The address of a one-CPU loopback head; this process is disconnected and the head
    stopped after the test (only the processes it started)."""
    ray = pytest.importorskip(
        "ray", reason="Ray is an optional extra: pip install 'inspect-env[ray]'"
    )
    pytest.importorskip("optuna")
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths must fit
    token = Path(temp) / "auth_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    monkeypatch.setenv("RAY_AUTH_TOKEN_PATH", str(token))
    monkeypatch.delenv("RAY_AUTH_TOKEN", raising=False)
    port = _free_port()
    address = f"127.0.0.1:{port}"
    node = _node("--head", f"--port={port}", "--include-dashboard=false", temp=temp)
    try:
        _wait_for_cpus(address, 1)
        yield address
    finally:
        ray.shutdown()
        _stop(node)


def _params(path: Path) -> dict[str, torch.Tensor]:
    from stable_baselines3 import PPO

    return PPO.load(path, device="cpu").policy.state_dict()


def _eval_rows(path: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(path.open())]


def test_trials_as_ray_tasks_are_their_files_trained_here(head, tmp_path):
    out = tmp_path / "search"
    argv = ["--config", str(CONFIG), "--seed", "3", "--timesteps", "128", "--n-envs", "2",
            *EVAL, "--out", str(out), "--optimize", "--n-trials", "2", "--ray", head]  # fmt: skip
    env = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    done = subprocess.run([str(CLI), "train", *argv], env=env, capture_output=True, text=True,
                          timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr
    text = done.stdout
    assert f"2 trials as Ray tasks on {head}, 1 at a time" in text and "best: trial" in text
    rows = list(csv.DictReader((out / "trials.csv").open()))
    assert [r["state"] for r in rows] == ["COMPLETE", "COMPLETE"]
    assert rows[0]["params_learning_rate"] != rows[1]["params_learning_rate"]
    for row in rows:
        trial = out / f"trial_{row['number']}"
        entry = yaml.safe_load((trial / CONFIG.name).read_text())["InspectSurfaceLite-v1"]
        assert entry["learning_rate"] == float(row["params_learning_rate"])
        assert entry["n_epochs"] == int(row["params_n_epochs"])
        again = tmp_path / f"again{row['number']}"
        local = ["--config", str(trial / CONFIG.name), "--seed", "3", *EVAL, "--out", str(again)]
        assert train.main(local) == 0
        for name in ("tiny.zip", "best.zip"):
            pa, pb = _params(trial / "seed3" / name), _params(again / "seed3" / name)
            assert pa.keys() == pb.keys()
            assert all(torch.equal(pa[k], pb[k]) for k in pa), f"trial {row['number']} {name}"
        assert _eval_rows(trial / "seed3" / "eval.csv") == _eval_rows(again / "seed3" / "eval.csv")
        assert len(_eval_rows(trial / "seed3" / "eval.csv")) >= 2
        run = json.loads((trial / "seed3" / "tiny.json").read_text())
        assert run["config_file"] == str(trial / CONFIG.name)
        assert (
            run["hyperparams"]
            == json.loads((again / "seed3" / "tiny.json").read_text())["hyperparams"]
        )
    best = json.loads((out / "best_trial.json").read_text())
    assert best["value"] == max(float(r["value"]) for r in rows)
    best_yml = out / "ppo_residual_best.yml"
    assert yaml.safe_load(best_yml.read_text())["InspectSurfaceLite-v1"] == best["hyperparams"]
    _, hp = train_zoo.parse_args(["--config", str(best_yml)])  # ready to use as it is
    assert hp["learning_rate"] == best["hyperparams"]["learning_rate"]
