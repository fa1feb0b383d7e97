"""Every shipped policy (``models/policies/*.zip``) keeps its run config beside it (the config,
seeds, versions, wall time, command) and its learning curve, and the zip carries the same
config (``training.policies.RUN_CONFIG_ENTRY``)."""

from __future__ import annotations

import csv
import json
import math
import zipfile
from pathlib import Path

import pytest

from inspect_env.training.policies import RUN_CONFIG_ENTRY

POLICIES = Path(__file__).resolve().parents[1] / "models" / "policies"
SHIPPED = sorted(POLICIES.glob("*.zip"))
# what a reader needs to know how a file was made; a value nobody recorded is "unknown"
REQUIRED = ("algorithm", "env_id", "seed", "train_seeds", "eval_seeds", "command", "versions",
            "wall_time_s", "timesteps_trained")  # fmt: skip
CONFIG_KEYS = ("hyperparams", "flags")  # the rl-zoo3 file as run, or the first-round flags
VERSION_KEYS = ("python", "numpy", "torch", "stable_baselines3", "gymnasium", "mujoco")
UNKNOWN = "unknown"


def test_models_policies_ships_policies():
    assert {"residual_ppo.zip", "direct_ppo.zip", "residual_sac.zip"} <= {p.name for p in SHIPPED}


@pytest.mark.parametrize("zip_path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_each_shipped_policy_has_its_json_with_the_required_keys(zip_path):
    side = zip_path.with_suffix(".json")
    assert side.is_file(), f"{zip_path.name} ships without {side.name}"
    cfg = json.loads(side.read_text())
    missing = [k for k in REQUIRED if k not in cfg]
    assert not missing, f"{side.name} lacks {missing}"
    assert any(isinstance(cfg.get(k), dict) and cfg[k] for k in CONFIG_KEYS), (
        f"{side.name}: no training config (one of {CONFIG_KEYS})"
    )
    assert all(cfg["versions"].get(k) for k in VERSION_KEYS), f"{side.name}: versions"
    wall = cfg["wall_time_s"]
    assert wall == UNKNOWN or (isinstance(wall, int | float) and math.isfinite(wall) and wall > 0)
    steps = cfg["timesteps_trained"]
    assert steps == UNKNOWN or (isinstance(steps, int) and steps > 0)
    assert cfg["command"] == UNKNOWN or cfg["command"].startswith(
        ("inspect-env train", "python -m rl_zoo3.train")
    )
    assert cfg["env_id"].startswith(("InspectSurface-v", "InspectSurfaceLite-v"))
    with zipfile.ZipFile(zip_path) as z:  # one file: the zip carries the same config
        assert RUN_CONFIG_ENTRY in z.namelist()
        assert json.loads(z.read(RUN_CONFIG_ENTRY)) == cfg


@pytest.mark.parametrize("zip_path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_each_shipped_policy_has_its_learning_curve(zip_path):
    png = zip_path.with_name(f"{zip_path.stem}_curve.png")
    table = zip_path.with_name(f"{zip_path.stem}_curve.csv")
    assert png.is_file() or table.is_file(), f"{zip_path.name}: no {png.name} or {table.name}"
    if png.is_file():
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    if table.is_file():
        lines = [x for x in table.read_text().splitlines() if not x.startswith("#")]
        rows = list(csv.DictReader(lines))
        assert len(rows) >= 2 and any("step" in k for k in rows[0])
