"""The reward's terms and incentives (issue 14): what it pays for and what termination costs."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest

from inspect_env.core.errors import ConfigError
from inspect_env.envs.config import EnvConfig, RewardWeights
from inspect_env.envs.env import InspectSurfaceEnv
from inspect_env.envs.metrics import BAND_DEG
from inspect_env.envs.rewards import (
    BELOW_BAND_FLOOR_DEG,
    IN_BAND_DEG,
    below_band_term,
    reward_terms,
    weighted_sum,
)
from inspect_env.scene.truth import AxisTruth

CFG = EnvConfig(include_depth=False)


def _truth(error_deg: float) -> AxisTruth:
    """A camera looking down +z at 0.3 m, the surface normal tilted by ``error_deg``."""
    if not np.isfinite(error_deg):
        return AxisTruth(np.eye(3), float("nan"), None)  # the axis misses the surface
    e = np.radians(error_deg)
    return AxisTruth(np.eye(3), 0.3, -np.array([np.sin(e), 0.0, np.cos(e)]))


def _info(speed: float = 0.0) -> dict:
    return {"twist_cam": np.zeros(6), "camera_speed_mps": speed}


def _terms(error_deg: float, terminated: bool = False, speed: float = 0.0) -> dict[str, float]:
    args = (_truth(error_deg), _info(speed), np.zeros(6), np.zeros(6), CFG, terminated)
    return reward_terms(*args)


def test_every_weight_has_a_term_and_the_sum_is_weighted():
    terms = reward_terms(_truth(3.0), _info(0.2), np.full(6, 0.5), np.zeros(6), CFG, True)
    assert terms["alignment_deg"] == pytest.approx(3.0)
    # below_band is an option, off by default: its term is then left out (the ids' info as before)
    assert set(terms) == {f.name for f in fields(RewardWeights)} - {"below_band"}
    w = RewardWeights()
    expected = sum(getattr(w, k) * v for k, v in terms.items())
    assert weighted_sum(terms, w) == pytest.approx(expected)
    assert terms["speed_violation"] == pytest.approx(0.1)


def test_in_band_is_the_harness_band_and_pays_only_inside_it():
    assert IN_BAND_DEG == BAND_DEG
    assert _terms(0.99)["in_band"] == 1.0
    assert _terms(1.01)["in_band"] == 0.0
    assert _terms(float("nan"))["in_band"] == 0.0  # axis off the surface


def test_aligned_steps_pay_and_reward_falls_with_error():
    w = RewardWeights()
    r = [weighted_sum(_terms(e), w) for e in (0.2, 0.9, 2.0, 10.0, 45.0)]
    assert r[0] > 0 and r[1] > 0
    assert all(a > b for a, b in zip(r, r[1:], strict=False))


def test_ending_early_never_pays():
    """Termination costs more than 100 steps (the 0.99 discount's horizon) at 45 deg, the
    largest start error, so no policy gains by ending an episode early."""
    w = RewardWeights()
    step_45 = weighted_sum(_terms(45.0), w)
    cost = weighted_sum(_terms(45.0, terminated=True), w) - step_45
    assert cost == pytest.approx(w.terminated)
    assert cost < 100 * step_45 < 0


def test_env_charges_termination_once_and_truncation_never():
    # A workspace box that excludes the start pose: the first step terminates.
    env = InspectSurfaceEnv(
        include_depth=False, perception_model="surrogate", workspace_m=((5, 6), (5, 6), (5, 6))
    )
    env.reset(seed=1)
    _, r, terminated, truncated, info = env.step(np.zeros(6, np.float32))
    assert terminated and not truncated and info["termination_reason"] == "workspace exit"
    assert info["reward_terms"]["terminated"] == 1.0
    assert r == pytest.approx(weighted_sum(info["reward_terms"], env.cfg.reward))
    assert r < RewardWeights().terminated / 2
    free = InspectSurfaceEnv(include_depth=False, perception_model="surrogate")
    free.reset(seed=1)
    _, _, terminated, _, info = free.step(np.zeros(6, np.float32))
    assert not terminated and info["reward_terms"]["terminated"] == 0.0


BELOW = EnvConfig(include_depth=False, reward={"below_band": 1.0})


def test_below_band_is_off_by_default_and_pays_inside_the_band_when_on():
    """Issue 26 item 4: in_band is flat inside the band; below_band keeps paying down to 0.2 deg."""
    assert RewardWeights().below_band == 0.0
    assert "below_band" not in _terms(0.5)
    assert BELOW_BAND_FLOOR_DEG == pytest.approx(0.2)
    term = [below_band_term(e) for e in (5.0, 1.01, 1.0, 0.6, 0.2, 0.05)]
    assert term == pytest.approx([0.0, 0.0, 0.0, 0.5, 1.0, 1.0])
    args = (np.zeros(6), np.zeros(6), BELOW)
    on = [reward_terms(_truth(e), _info(), *args) for e in (0.9, 0.5, 0.2, float("nan"))]
    assert [t["below_band"] for t in on] == pytest.approx([0.125, 0.625, 1.0, 0.0])
    r = [weighted_sum(t, BELOW.reward) for t in on[:3]]
    assert r[0] < r[1] < r[2]  # the default reward pays 0.9, 0.5 and 0.2 deg almost alike
    default = [weighted_sum(_terms(e), RewardWeights()) for e in (0.9, 0.2)]
    assert r[2] - r[0] > 10 * (default[1] - default[0])


def test_below_band_from_gym_make_kwargs_and_bad_weights_refused():
    env = InspectSurfaceEnv(
        include_depth=False, perception_model="surrogate", reward={"below_band": 2.0}
    )
    env.reset(seed=3)
    _, r, _, _, info = env.step(np.zeros(6, np.float32))
    assert "below_band" in info["reward_terms"]
    assert r == pytest.approx(weighted_sum(info["reward_terms"], env.cfg.reward))
    with pytest.raises(ConfigError, match="below_band"):
        RewardWeights(below_band=-1.0)
