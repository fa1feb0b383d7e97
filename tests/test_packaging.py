"""Packaging (issue 27): the package without extras is the env, the controllers, the harness,
teleop and the twin, with no torch; each optional part is an extra whose absence a command names
in one line; the set-up installs everything under the pinned versions of constraints.txt.

"Not installed" is simulated in a fresh interpreter by a meta-path finder that refuses the
extras' modules (a real fresh venv without extras was checked by hand, docs/training.md)."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BLOCKED = ("torch", "stable_baselines3", "tensorboard", "rl_zoo3", "imageio", "sb3_contrib")
NEEDS_RL = {"inspect_env.training.callbacks", "inspect_env.training.sb3_vec_env"}

PRELUDE = f"""
import importlib.abc, sys
BLOCKED = {BLOCKED!r}

class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {{name!r}} (blocked by the test)")
        return None

sys.meta_path.insert(0, Block())
"""

WITHOUT_EXTRAS = """
import contextlib, io, json, pkgutil, importlib
import gymnasium as gym
import numpy as np
import inspect_env
from inspect_env.cli import main as cli

out = {"imported": [], "refused": {}, "envs": {}}
# controllers/, training/, evaluation/ install as inspect_env.* from folders of their own
packages = [inspect_env] + [importlib.import_module(f"inspect_env.{name}")
                            for name in ("controllers", "training", "evaluation")]
names = {info.name for pkg in packages
         for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + ".")}
for name in sorted(names):
    try:
        importlib.import_module(name)
        out["imported"].append(name)
    except ImportError as exc:
        out["refused"][name] = str(exc)
for env_id in [k for k in gym.registry if k.startswith("InspectSurface")]:
    env = gym.make(env_id)
    obs, _ = env.reset(seed=3)
    obs, reward, *_ = env.step(np.zeros(env.action_space.shape, np.float32))
    out["envs"][env_id] = float(reward)
    env.close()

def run(argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = cli(argv)
    return code, err.getvalue()

out["eval"] = run(["eval", "--scenario", "paper-15", "--episodes", "1", "--duration", "0.3",
                   "--workers", "1", "--no-plots", "--out", OUT + "/eval"])
out["train"] = run(["train", "--out", OUT + "/train"])
out["eval_zip"] = run(["eval", "--policy", POLICY, "--scenario", "paper-15", "--episodes", "1",
                       "--duration", "0.3", "--workers", "1", "--out", OUT + "/zip"])
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def without_extras(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("noextras")
    policy = ROOT / "models" / "policies" / "residual_ppo.zip"
    code = PRELUDE + f"OUT, POLICY = {str(out)!r}, {str(policy)!r}\n" + WITHOUT_EXTRAS
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=600, cwd=out
    )
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    result["out"] = out
    return result


def test_every_module_but_the_training_ones_imports_without_torch(without_extras):
    assert set(without_extras["refused"]) == NEEDS_RL, without_extras["refused"]
    assert "inspect_env.envs.env" in without_extras["imported"]
    for name in ("controllers.admittance", "evaluation.harness", "evaluation.teleop"):
        assert f"inspect_env.{name}" in without_extras["imported"]
    for name in ("twin.server", "twin.mujoco_backend", "training.policies"):
        assert f"inspect_env.{name}" in without_extras["imported"]


def test_each_env_id_resets_and_steps_without_torch(without_extras):
    assert {f"InspectSurface{k}-v{v}" for k in ("", "Lite") for v in (0, 1)} <= set(
        without_extras["envs"]
    )


def test_eval_runs_without_torch(without_extras):
    code, err = without_extras["eval"]
    assert code == 0, err
    assert list((without_extras["out"] / "eval").rglob("results.json"))


@pytest.mark.parametrize(
    "key, what", [("train", "inspect-env train"), ("eval_zip", "residual_ppo.zip")]
)
def test_a_command_needing_the_rl_extra_says_so_in_one_line(without_extras, key, what):
    code, err = without_extras[key]
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1, err
    assert what in lines[0] and "needs the [rl] extra: pip install 'inspect-env[rl]'" in lines[0]


def test_extras_split_the_dependencies():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    names = {d.split(">")[0].split("=")[0].strip().lower() for d in project["dependencies"]}
    assert not names & {"torch", "stable-baselines3", "tensorboard", "rl_zoo3", "imageio"}
    extras = project["optional-dependencies"]
    rl = {d.split(">")[0].lower() for d in extras["rl"]}
    assert rl == {"stable-baselines3", "torch", "tensorboard", "rl_zoo3", "optuna"}
    assert [d.split(">")[0] for d in extras["bench"]] == ["imageio"]


def test_setup_installs_every_extra_under_the_constraints():
    setup = (ROOT / "scripts" / "setup.sh").read_text()
    assert 'install -c constraints.txt -e ".[$EXTRAS]"' in setup
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = set(extras["optional-dependencies"])
    installed = setup.split("\nEXTRAS=")[1].split()[0].split(",")
    assert set(installed) == wanted
    pins = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        if line and not line.startswith("#"):
            name, _, version = line.partition("==")
            pins[name.lower().replace("_", "-")] = version
    for name in ("numpy", "mujoco", "gymnasium", "open3d", "torch", "stable-baselines3"):
        assert pins.get(name), f"constraints.txt does not pin {name}"
    assert json.dumps(pins)  # every line is NAME==VERSION
    assert all(v and " " not in v for v in pins.values())
