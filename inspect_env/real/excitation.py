"""``--policy excitation``: small bounded twists that identify the arm's speedL response.

Open loop and deterministic (a seeded sequence): one camera axis at a time (vx, vy, vz, wx,
wy, wz), each for ``segment_s``, the twist switching between ``+a`` and ``-a`` of that axis
after random holds of ``hold_cycles`` (a pseudo-random binary sequence: its edges, at many
spacings, carry the response's dead time, gain and time constant over a wide band), with
``rest_s`` at rest between axes. Levels are ``linear_mps`` and ``angular_radps``; each edge
(``2 a``) stays inside the supervisor's per-cycle acceleration step (``accel_max / fps``) and
far inside its speed limits, so the supervisor passes the commands unchanged, and the
sequence's mean is zero so the camera wanders a few millimetres at most. The operator's command
is ignored (stand clear; the supervisor's checks all still apply).

The action is the camera twist in [-1, 1]^6 of the task's action scale (``core.task``).
``inspect-env calibrate servo`` fits the recorded response to it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inspect_env.core.config import require
from inspect_env.core.task import TASK


@dataclass(frozen=True)
class ExcitationConfig:
    """Levels [m/s, rad/s], holds [cycles] and timing [s] of the excitation (module docstring)."""

    linear_mps: float = 0.015
    angular_radps: float = 0.015
    hold_cycles: tuple[int, int] = (2, 8)  # each level is held for a random count in this range
    segment_s: float = 5.0  # per axis
    rest_s: float = 0.5  # at rest before each axis
    seed: int = 0

    def __post_init__(self) -> None:
        require(0 < self.linear_mps <= 0.05, "linear_mps must be in (0, 0.05] m/s")
        require(0 < self.angular_radps <= 0.2, "angular_radps must be in (0, 0.2] rad/s")
        lo, hi = self.hold_cycles
        require(1 <= lo <= hi, f"hold_cycles must satisfy 1 <= lo <= hi, got {self.hold_cycles}")
        require(self.segment_s > 0 and self.rest_s >= 0, "segment_s > 0 and rest_s >= 0")


def excitation_sequence(config: ExcitationConfig, ctrl_dt_s: float) -> np.ndarray:
    """The whole sequence of camera twists (n, 6) [m/s, rad/s], one row per control cycle."""
    rng = np.random.default_rng(config.seed)
    n_seg = int(round(config.segment_s / ctrl_dt_s))
    n_rest = int(round(config.rest_s / ctrl_dt_s))
    rows = []
    for axis in range(6):
        a = config.linear_mps if axis < 3 else config.angular_radps
        seg = np.zeros((n_rest + n_seg, 6))
        k, sign = n_rest, 1.0
        while k < n_rest + n_seg - 1:
            hold = int(rng.integers(config.hold_cycles[0], config.hold_cycles[1] + 1))
            seg[k : min(k + hold, n_rest + n_seg - 1), axis] = sign * a
            k, sign = k + hold, -sign
        rows.append(seg)
    rows.append(np.zeros((n_rest, 6)))
    return np.concatenate(rows)


class ExcitationPolicy:
    """The excitation as a ``Policy``: ``act`` returns the next row of the sequence (as an
    action in [-1, 1]), then zeros once it is done."""

    def __init__(self, ctrl_dt_s: float, config: ExcitationConfig | None = None) -> None:
        self.config = config or ExcitationConfig()
        self.ctrl_dt_s = ctrl_dt_s
        self.twists = excitation_sequence(self.config, ctrl_dt_s)
        self.k = 0

    @property
    def duration_s(self) -> float:
        """How long the sequence runs [s]: give the bridge at least this ``--duration``."""
        return len(self.twists) * self.ctrl_dt_s

    def reset(self) -> None:
        self.k = 0

    def act(self, obs: object) -> np.ndarray:
        twist = self.twists[self.k] if self.k < len(self.twists) else np.zeros(6)
        self.k += 1
        return (twist / TASK.action_scale).astype(np.float32)
