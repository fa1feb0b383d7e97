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
* speed above v_max, action effort, standoff and operator tracking as before;
* an option, off by default (``below_band``, issue 26 item 4): a term that keeps paying below
  the band, 0 at 1 deg rising linearly to 1 at ``BELOW_BAND_FLOOR_DEG`` (0.2 deg), so a final
  error of 0.99 deg is no longer paid as well as one of 0.2 deg.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from inspect_env.envs.config import EnvConfig, RewardWeights
from inspect_env.scene.truth import AxisTruth

# The ids' -v0 reward, the default before issue 14 (inspect_env.envs.registration): every step
# negative and ending an episode free. in_band and terminated did not exist (weight 0).
REWARD_WEIGHTS_V0 = RewardWeights(
    alignment_deg=-0.1, in_band=0.0, terminated=0.0, operator_tracking=-10.0
)
MISSING_ERROR_DEG = 90.0  # alignment term when the optical axis misses the surface
IN_BAND_DEG = 1.0  # the convergence band of the harness (envs.metrics.BAND_DEG)
# The below-band term (RewardWeights.below_band, off by default) reaches 1 here [deg].
BELOW_BAND_FLOOR_DEG = 0.2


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
    terms = {
        "alignment_deg": float(err) if finite else MISSING_ERROR_DEG,
        "in_band": 1.0 if finite and err <= IN_BAND_DEG else 0.0,
        "terminated": 1.0 if terminated else 0.0,
        "action_effort": float(np.dot(action, action)),
        "speed_violation": max(0.0, info["camera_speed_mps"] - cfg.v_max_mps),
        "standoff": abs(standoff - cfg.standoff_m) if np.isfinite(standoff) else cfg.standoff_m,
        "operator_tracking": lateral + roll,
    }
    if cfg.reward.below_band != 0.0:  # an option, off by default: the default info unchanged
        terms["below_band"] = float(below_band_term(err))
    return terms


def below_band_term(error_deg: ArrayLike) -> NDArray[np.float64]:
    """0 at the band's edge (and outside it, and where the error is not finite), rising
    linearly to 1 at ``BELOW_BAND_FLOOR_DEG`` and under (``RewardWeights.below_band``); per
    element, so the batched env (``vector_batch``) computes it the same way."""
    e = np.asarray(error_deg, dtype=float)
    span = IN_BAND_DEG - BELOW_BAND_FLOOR_DEG
    return np.where(np.isfinite(e), np.clip((IN_BAND_DEG - e) / span, 0.0, 1.0), 0.0)


def weighted_sum(terms: dict[str, float], weights: RewardWeights) -> float:
    """sum(weight[k] * term[k]) over the fields of ``RewardWeights`` (a term left out, as
    ``below_band`` is when its weight is 0, counts 0)."""
    return float(sum(getattr(weights, f.name) * terms.get(f.name, 0.0) for f in fields(weights)))
