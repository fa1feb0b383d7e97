"""Reward: named, unscaled terms, weighted in one place (``EnvConfig.reward``).

Incentives (the default ``RewardWeights``; the choices and why are in its docstring):

* a step within the convergence band (true error <= ``IN_BAND_DEG`` = 1 deg, the harness's
  band) earns ``in_band`` (+1), so the return counts the time spent aligned: the earlier the
  error enters the band for good (``convergence_time_s``), the more it pays;
* every degree of true error costs ``alignment_deg`` (-0.02 per deg per step): a dense signal
  toward the band, and a step at 50 deg costs what a step in the band earns;
* ending the episode (collision, lost view, joint limit, workspace exit) costs ``terminated``
  (-100) once: more than 100 steps (the 0.99 discount's horizon) at 45 deg, so no policy gains
  by ending early (with only negative terms, ending early was the best return);
* speed above v_max, action effort, standoff and operator tracking as before.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import numpy as np

from inspect_env.envs.config import EnvConfig, RewardWeights
from inspect_env.scene.truth import AxisTruth

# The ids' -v0 reward, the default before issue 14 (inspect_env.envs.registration): every step
# negative and ending an episode free. in_band and terminated did not exist (weight 0).
REWARD_WEIGHTS_V0 = RewardWeights(
    alignment_deg=-0.1, in_band=0.0, terminated=0.0, operator_tracking=-10.0
)
MISSING_ERROR_DEG = 90.0  # alignment term when the optical axis misses the surface
IN_BAND_DEG = 1.0  # the convergence band of the harness (envs.metrics.BAND_DEG)


def reward_terms(
    truth: AxisTruth,
    info: dict[str, Any],
    action: np.ndarray,
    operator_cmd_cam: np.ndarray,
    cfg: EnvConfig,
    terminated: bool = False,
) -> dict[str, float]:
    """The unscaled reward terms of one step (names and units in ``RewardWeights``): the
    alignment and standoff terms from the ground-truth record, the motion terms from the
    step's ``info`` (``twist_cam`` [cam], ``camera_speed_mps``); ``terminated``: this step
    ended the episode."""
    err = truth.error_deg
    standoff = truth.standoff_m
    twist = np.asarray(info["twist_cam"])
    op = np.asarray(operator_cmd_cam)
    # The operator owns translation along the surface (x, y) and roll (z); compare those.
    lateral = float(np.linalg.norm(twist[:2] - op[:2]))
    roll = abs(float(twist[5] - op[5])) * cfg.standoff_m
    finite = bool(np.isfinite(err))
    return {
        "alignment_deg": float(err) if finite else MISSING_ERROR_DEG,
        "in_band": 1.0 if finite and err <= IN_BAND_DEG else 0.0,
        "terminated": 1.0 if terminated else 0.0,
        "action_effort": float(np.dot(action, action)),
        "speed_violation": max(0.0, info["camera_speed_mps"] - cfg.v_max_mps),
        "standoff": abs(standoff - cfg.standoff_m) if np.isfinite(standoff) else cfg.standoff_m,
        "operator_tracking": lateral + roll,
    }


def weighted_sum(terms: dict[str, float], weights: RewardWeights) -> float:
    """sum(weight[k] * term[k]) over the fields of ``RewardWeights``."""
    return float(sum(getattr(weights, f.name) * terms[f.name] for f in fields(weights)))
