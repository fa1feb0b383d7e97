"""Experimental: the admittance controller plus a range calibration of the stereo bias.

Why: what is left of the final alignment error is the D405's per-episode stereo calibration
error, a tilt of every plane it sees that is fixed in the camera and grows with range (a
disparity error linear across the image tilts a plane by ``Z g / B``). Averaging frames at one
standoff cannot see it (docs/fusion.md); changing the range can.

How: once the estimated error is below ``start_deg``, the camera dips along its optical axis
to ``near_m`` and comes back (at ``speed_mps``) while the admittance law keeps aligning (its
orbit scaled from the law's pivot distance to the range now, so tilting keeps the hit point). Each
valid frame gives the estimated normal in the base frame ``R n_cam`` (``R`` the TCP pose of the
frame before, the frame's capture time under the one-frame perception latency) and the range
``Z`` (the pivot's depth). The model ``R n_cam = n + Z R c`` (true normal ``n`` in base; bias
per metre ``c`` fixed in the camera; ``R`` nearly constant over the dip) is fitted by least
squares; from then on the policy aligns on ``normalize(n_cam - Z c)``.

Guards: fewer than ``min_frames`` valid frames, a range span under half the dip, or a bias over
``max_bias_deg`` at the far standoff drop the calibration (``calibrated`` False; the policy goes
on uncorrected). Each leg of the dip is bounded to 1.5x its nominal time (it turns back, or
ends, even if perception is lost), and no dip starts within 5 cm of ``near_m``. An operator
command before the calibration is done cancels it.

Limits (measured, docs/fusion.md): large gains on planes, wavy and freeform panels; worse on spheres
and convex cylinders, where the commanded axis (the nominal TCP's, off the true one by the
mount error) lets the hit point slide over a tightly curved surface during the dip, and the
fit takes the changing true normal for bias.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from inspect_env.controllers.admittance import AdmittanceConfig
from inspect_env.controllers.law_wrapper import AdmittanceWrapper
from inspect_env.controllers.policy import Observation
from inspect_env.core.config import require
from inspect_env.core.constants import ACTION_LINEAR_SCALE_MPS
from inspect_env.core.frames import alignment_error, rotvec_to_matrix

F = NDArray[np.float64]


@dataclass(frozen=True)
class RangeCalibrationConfig:
    """Parameters of the calibration dip (SI units)."""

    start_deg: float = 2.0  # estimated error (low-passed 0.3 s) below which the dip starts
    near_m: float = 0.10  # turning range; the D405 sees from 0.07 m at 424x240
    speed_mps: float = 0.06  # along the optical axis; with the law's own motion under 0.1 m/s
    min_frames: int = 60  # valid frames needed for the fit
    max_bias_deg: float = 1.0  # a larger fitted bias at the far standoff is rejected

    def __post_init__(self) -> None:
        require(self.start_deg > 0, f"start_deg must be > 0, got {self.start_deg}")
        require(0.07 <= self.near_m <= 0.5, f"near_m must be in [0.07, 0.5], got {self.near_m}")
        require(0 < self.speed_mps <= 0.1, f"speed_mps must be in (0, 0.1], got {self.speed_mps}")
        require(self.min_frames >= 10, "min_frames must be >= 10")
        require(self.max_bias_deg > 0, "max_bias_deg must be > 0")


def fit_range_bias(n_base: F, z_m: F, R_base_cam: F) -> tuple[F, F]:
    """Least squares of ``n_base[k] = n + z_m[k] * R_base_cam @ c`` over the frames ``k``.

    ``n_base`` (k, 3): estimated normals in the base frame; ``z_m`` (k,): their ranges;
    ``R_base_cam``: the camera orientation over the dip (nearly constant). Returns ``(n, c)``:
    the unit normal at zero range (base frame) and the bias per metre in the camera frame,
    without its component along the optical axis (only the tilt matters)."""
    n_base, z_m = np.asarray(n_base, dtype=float), np.asarray(z_m, dtype=float)
    A = np.column_stack([np.ones_like(z_m), z_m])
    (n0, slope), *_ = np.linalg.lstsq(A, n_base, rcond=None)
    c = np.asarray(R_base_cam, dtype=float).T @ slope
    c[2] = 0.0
    return n0 / np.linalg.norm(n0), c


class RangeCalibratedPolicy(AdmittanceWrapper):
    """``AdmittancePolicy`` with the calibration dip of the module docstring (a ``Policy``;
    ``f``: the normal corrected by the fitted bias, ``g``: the dip along the optical axis,
    ``controllers/law_wrapper``)."""

    def __init__(
        self,
        config: AdmittanceConfig | None = None,
        ctrl_dt_s: float = 1.0 / 30.0,
        calibration: RangeCalibrationConfig | None = None,
    ) -> None:
        super().__init__(config, ctrl_dt_s)
        self.cal = calibration or RangeCalibrationConfig()
        self.reset()

    def reset_state(self) -> None:
        self.phase = "align"  # align -> dip_in -> dip_out -> track
        self.calibrated = False
        self.bias_per_m: F | None = None  # c, camera frame [1/m]
        self._error_lp: F | None = None
        self._far_m = math.nan
        self._prev_R: F | None = None
        self._samples: list[tuple[F, float, F]] = []  # (R n_cam, Z, R)
        self._phase_steps = 0  # steps in the current dip phase (bounded: see _leg_limit)
        self._frame = (False, math.nan)  # this step's (valid, range Z [m]), for command()

    def law_observation(self, observation: Observation) -> Observation:
        """Collect the dip's samples; the normal corrected once the bias is fitted."""
        obs = dict(observation)
        valid = float(np.asarray(obs["perception_valid"]).reshape(-1)[0]) > 0.5
        z = float(np.asarray(obs["pivot_cam"], dtype=float)[2]) if valid else math.nan
        self._frame = (valid, z)
        R_now = rotvec_to_matrix(np.asarray(obs["tcp_pose_base"], dtype=float)[3:6])
        R_capture, self._prev_R = (self._prev_R if self._prev_R is not None else R_now), R_now
        if self.phase != "track" and np.any(np.asarray(obs["operator_cmd"])):
            self.phase = "track"  # the operator moves the camera: no calibration this episode
        if self.phase in ("dip_in", "dip_out") and valid:
            n_base = R_capture @ np.asarray(obs["normal_cam"], dtype=float)
            self._samples.append((n_base, z, R_capture))
        if self.bias_per_m is not None and valid:
            obs = self._corrected(obs, z, self.bias_per_m)
        return obs

    def command(
        self, observation: Observation, law_observation: Observation, action: NDArray[np.float32]
    ) -> NDArray[np.float32]:
        """The law's action; during the dip, with the motion along the axis added."""
        valid, z = self._frame
        if self.phase == "align":
            self._watch_convergence(dict(law_observation), valid, z)
            return action
        if self.phase not in ("dip_in", "dip_out"):
            return action
        # Each leg is bounded in time, so a dip can never run on (perception lost at the near
        # range, say): past 1.5x its nominal duration it turns back, or ends.
        self._phase_steps += 1
        overdue = self._phase_steps > self._leg_limit()
        if self.phase == "dip_in":
            if (valid and z <= self.cal.near_m) or overdue:
                self.phase, self._phase_steps = "dip_out", 0
            return self._add_axial(action, +1.0, z)
        if (valid and z >= self._far_m) or overdue:
            self._fit()
            self.phase = "track"
            return action
        return self._add_axial(action, -1.0, z)

    def _leg_limit(self) -> float:
        return 1.5 * (self._far_m - self.cal.near_m) / self.cal.speed_mps / self.ctrl_dt_s

    def _watch_convergence(self, obs: dict, valid: bool, z: float) -> None:
        if not valid:
            return
        e = np.asarray(obs["error_cam"], dtype=float)
        k = min(1.0, self.ctrl_dt_s / 0.3)
        self._error_lp = e if self._error_lp is None else self._error_lp + k * (e - self._error_lp)
        if math.degrees(float(np.linalg.norm(self._error_lp))) < self.cal.start_deg:
            if z > self.cal.near_m + 0.05:  # room for a dip
                self._far_m, self.phase, self._phase_steps = z, "dip_in", 0
            else:
                self.phase = "track"

    def _fit(self) -> None:
        if len(self._samples) < self.cal.min_frames:
            return
        n_b = np.array([s[0] for s in self._samples])
        zs = np.array([s[1] for s in self._samples])
        if np.ptp(zs) < 0.5 * (self._far_m - self.cal.near_m):
            return
        _, c = fit_range_bias(n_b, zs, self._samples[len(self._samples) // 2][2])
        if math.degrees(float(np.linalg.norm(c)) * self._far_m) <= self.cal.max_bias_deg:
            self.bias_per_m, self.calibrated = c, True

    @staticmethod
    def _corrected(obs: dict, z: float, bias_per_m: F) -> dict:
        n = np.asarray(obs["normal_cam"], dtype=float) - z * bias_per_m
        n /= np.linalg.norm(n)
        obs["normal_cam"] = n.astype(np.float32)
        obs["error_cam"] = alignment_error(n).astype(np.float32)
        return obs

    def _add_axial(self, action: NDArray[np.float32], sign: float, z: float) -> NDArray[np.float32]:
        """The law's action, its orbit moved from the law's pivot distance ``d`` to the range
        ``z`` now (so tilting keeps the hit point), plus the motion along the axis."""
        a = action.copy()
        if math.isfinite(z):
            a[:2] *= z / self.inner.config.d_m
        a[2] = np.clip(a[2] + sign * self.cal.speed_mps / ACTION_LINEAR_SCALE_MPS, -1.0, 1.0)
        return a
