"""Simulated operators for the shared-autonomy case.

An operator issues a camera-frame twist command ``(v, w)`` [m/s, rad/s] each control step;
it reaches the policy through ``observation["operator_cmd"]``. The operator owns the
translation along the surface (camera x, y) and the roll about the optical axis (camera z);
it never commands tilt. All randomness comes from the generator passed to ``reset``.

- ``none``: always zero.
- ``scan``: translates along the surface at ``speed_mps`` in a direction drawn per episode,
  reversing every ``leg_s`` seconds (a raster), and now and then (Poisson, ``roll_rate_hz``)
  rolls about the optical axis at ``roll_speed_radps`` for ``roll_duration_s``. Its speed can
  be capped from one command to the next (``cap_speed``: on a part, the env slows it where the
  part curves, ``part_scan_turn_frac``), and it can be turned around (``turn_around``: on a
  part, the env turns it where the surface ahead is not inspectable, ``part_scan_lookahead_m``).
- ``human``: the scanning pattern seen through a human: speed and direction wander
  (Ornstein-Uhlenbeck, time constant 0.5 s), with pauses (Poisson, mean 0.8 s), a reaction
  delay of 0.25 s and small roll jitter.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from inspect_env.core.config import check_options, option, require
from inspect_env.core.errors import ConfigError

OPERATOR_KINDS = ("none", "scan", "human")


@dataclass(frozen=True)
class OperatorConfig:
    """Parameters of the simulated operators (SI units)."""

    kind: str = "none"
    speed_mps: float = option(0.02, help="scanning operator speed", units="m/s", low=0.0)
    leg_s: float = 4.0
    roll_rate_hz: float = 0.1
    roll_speed_radps: float = 0.3
    roll_duration_s: float = 1.0
    noise_mps: float = 0.006
    pause_rate_hz: float = 0.15
    delay_s: float = 0.25

    def __post_init__(self) -> None:
        if self.kind not in OPERATOR_KINDS:
            raise ConfigError(f"unknown operator {self.kind!r}; valid: {', '.join(OPERATOR_KINDS)}")
        check_options(self)
        require(self.leg_s > 0, f"leg_s must be > 0 s, got {self.leg_s!r}")


class Operator:
    """A simulated operator; :meth:`command` advances it by ``dt_s`` and returns its twist."""

    def __init__(self, config: OperatorConfig | None = None) -> None:
        self.config = config or OperatorConfig()
        self.reset(np.random.default_rng(0))

    def reset(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._t = 0.0
        self._speed_mps = self.config.speed_mps
        self._leg_t0 = 0.0  # when the current raster began (turn_around restarts it)
        angle = rng.uniform(0.0, 2 * np.pi)
        self._dir = np.array([np.cos(angle), np.sin(angle)])
        self._roll_left = 0.0
        self._roll_sign = 1.0
        self._pause_left = 0.0
        self._wander = np.zeros(2)
        self._delay: deque[NDArray[np.float64]] = deque()

    def command(self, dt_s: float) -> NDArray[np.float64]:
        """The command for the next ``dt_s`` seconds, camera-frame twist [m/s, rad/s]."""
        cfg = self.config
        self._t += dt_s
        if cfg.kind == "none":
            return np.zeros(6)
        v_xy = self._speed_mps * self._dir * self._leg_sign(self._t)
        roll = self._roll(dt_s)
        if cfg.kind == "human":
            v_xy, roll = self._humanise(v_xy, roll, dt_s)
        return np.array([v_xy[0], v_xy[1], 0.0, 0.0, 0.0, roll])

    @property
    def speed_mps(self) -> float:
        """The translation speed of the next command [m/s]: ``speed_mps``, or less under
        :meth:`cap_speed`."""
        return self._speed_mps

    @property
    def direction_cam(self) -> NDArray[np.float64]:
        """The line of travel in the camera's x, y (unit (2,); a leg runs along it or back)."""
        return self._dir.copy()

    def heading_cam(self, dt_s: float) -> NDArray[np.float64]:
        """The way the next command of ``dt_s`` seconds translates, in the camera's x, y (unit
        (2,): :attr:`direction_cam` or its reverse, as the raster's leg then runs)."""
        return self._dir * self._leg_sign(self._t + dt_s)

    def turn_around(self, dt_s: float) -> None:
        """Run the other way from the next command (of ``dt_s`` seconds) on, a fresh leg of
        ``leg_s`` (:meth:`heading_cam` reversed): a part scan turns where the surface ahead
        is not inspectable (``part_scan_lookahead_m``, the env)."""
        self._dir = -self.heading_cam(dt_s)
        self._leg_t0 = self._t

    def _leg_sign(self, t_s: float) -> float:
        leg = int((t_s - self._leg_t0) // self.config.leg_s)
        return 1.0 if leg % 2 == 0 else -1.0

    def cap_speed(self, speed_mps: float) -> None:
        """Translate at ``min(config speed_mps, speed_mps)`` [m/s] from the next command on
        (inf: the set speed): a part scan slows where the part curves (``part_scan_turn_frac``,
        the env)."""
        require(speed_mps >= 0, f"speed cap must be >= 0 m/s, got {speed_mps}")
        self._speed_mps = min(self.config.speed_mps, float(speed_mps))

    def _roll(self, dt_s: float) -> float:
        cfg = self.config
        if self._roll_left <= 0.0 and self._rng.random() < cfg.roll_rate_hz * dt_s:
            self._roll_left = cfg.roll_duration_s
            self._roll_sign = 1.0 if self._rng.random() < 0.5 else -1.0
        if self._roll_left > 0.0:
            self._roll_left -= dt_s
            return self._roll_sign * cfg.roll_speed_radps
        return 0.0

    def _humanise(self, v_xy: NDArray, roll: float, dt_s: float) -> tuple[NDArray, float]:
        cfg = self.config
        tau = 0.5
        self._wander += -self._wander * dt_s / tau + cfg.noise_mps * np.sqrt(
            2 * dt_s / tau
        ) * self._rng.standard_normal(2)
        if self._pause_left <= 0.0 and self._rng.random() < cfg.pause_rate_hz * dt_s:
            self._pause_left = self._rng.exponential(0.8)
        cmd = np.zeros(2) if self._pause_left > 0.0 else v_xy + self._wander
        self._pause_left -= dt_s
        roll = roll + 0.02 * self._rng.standard_normal()
        self._delay.append(np.array([cmd[0], cmd[1], roll]))
        n_delay = max(1, int(round(cfg.delay_s / dt_s)))
        if len(self._delay) <= n_delay:
            return np.zeros(2), 0.0
        out = self._delay.popleft()
        return out[:2], float(out[2])
