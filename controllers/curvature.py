"""Curvature feed-forward on top of the paper's law, for an operator scanning a curved part.

Beyond the paper. The admittance law (``controllers/admittance.py``, untouched) was designed
for a static pivot; under an operator who moves the camera over a curved part the normal turns
under the camera and the law, a type-1 loop with about 1 rad/s of tilt bandwidth, lags it by
degrees. This policy predicts that turn from the local surface shape and the camera's own
commanded motion, and adds it to the law's twist; the law corrects what is left.

Frames and units: camera optical frame ``cam`` (x right, y down, z along the axis) unless a
name says ``base``; SI units. ``n`` the unit surface normal toward the camera, ``p`` the
pivot (where the optical axis meets the surface, ``p = s z`` with ``s`` the standoff).

Shape: ``K`` (3, 3) the shape operator in the tangent plane, ``dn = K dp`` for a step ``dp``
of the surface point along the surface (a convex sphere of radius R: ``K = P_t / R``; a
concave one ``-P_t / R``; ``P_t = I - n n^T``). It comes from the base-frame fusion of the
frames' normals and pivots (``inspect_env/perception/fusion.py``): the change of the normal with the
pivot's travel, learned while the operator scans; the policy feeds it the observation's
estimate with the TCP pose of its capture (``latency_frames`` old).

Feed-forward (:func:`feedforward_rate`). Under a camera twist ``(v, w)`` the axis point
``p`` moves with ``v + w x p``; kept on the tangent plane by sliding along the axis
(``Pi = I - z n^T / (n . z)``) the surface point moves at ``v_s = Pi (v + w x p)``, and the
normal turns at ``Omega_n = n x (K v_s)`` (its rate in base, in cam axes). The camera turns
with it if it adds ``w_ff = Omega_n``; that rotation about the camera moves the axis point
too (the lever: ``w_ff x p``), so ``v_s`` solves

    (I + Pi [p]x [n]x K) v_s = Pi (v + w x p),    w_ff = n x (K v_s).

Aligned, at standoff ``s``, with ``v_t`` the camera's lateral velocity: ``v_s = (I + s K)^-1
v_t`` and ``|w_ff| = |v_t| kappa / (1 + s kappa)``: ``|v_t| / (R + s)`` on a convex sphere,
``|v_t| / (R - s)`` on a concave one (the camera beyond the centre, ``s > R``, turns the other
way); singular at ``s = R`` (the camera at the centre of curvature), where the smallest
singular value of the matrix, ``min_lever``, bounds the travel of the surface point.

Standoff (:func:`standoff_rate`): the axis distance ``s = (n . p) / (n . z)`` changes at
``ds/dt = (n' . p - n . (v + w x p)) / n_z - s n'_z / n_z`` with ``n' = (Omega_n - w) x n``
(the frame turns, the normal turns under it). The policy adds ``v_z`` to hold ``s`` at the
standoff it had when the operator last set it (first valid frame, or while the operator
commands motion along the axis): ``v_z += ds/dt + k_s (s - s_ref)``. Translation along the
surface and roll stay the operator's; ``|v| <= v_max`` as the law (the whole twist scaled).

Error input: while the operator commands motion along the surface, the law aligns on the
fused estimate mapped to the pose *now*, which takes out the frame of perception latency with
the learned curvature (``"moving"``, the default); with the camera still, on the raw
per-frame estimate, as the paper's law does (there the fusion's averaging only delays the
convergence, docs/scanning.md). ``"fused"`` and ``"raw"`` use one of them always.

Tracking gain (``tracking_gain_per_s``, 0 = off by default; beyond the law): while the
operator moves the camera along the surface and the fused surface is usable, a proportional
tilt ``w_fb = k e`` on the error the law aligns on (the fused estimate now), about the
surface point (``v += p x w_fb`` with ``p = (0, 0, s)``, the range now, so the point under the
axis does not move), capped at ``max_tracking_radps``. The direct PPO policy's effective tilt
gain, 1.3 1/s of error against the law's 0.5 (docs/scanning.md, "Why the direct policy tracks
best"), is what this carries over; with the camera still it is off, so static scenes are the
law's.

Fall-back: no valid fused surface, fewer than ``min_fused_frames`` fused frames, or a
curvature along the motion less certain than ``max_curvature_sigma_per_m`` (1 sigma): no
feed-forward, and the law alone acts on the raw
estimate (``AdmittancePolicy`` exactly, perception dropout included).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from inspect_env.controllers.admittance import AdmittanceConfig
from inspect_env.controllers.law_wrapper import AdmittanceWrapper
from inspect_env.controllers.policy import Observation
from inspect_env.core.config import check_options, option, require
from inspect_env.core.frames import alignment_error, cross3, pose_to_T, skew
from inspect_env.core.task import TASK
from inspect_env.perception.estimator import NormalEstimate
from inspect_env.perception.fusion import FusedEstimate, FusionConfig, NormalFusion

F = NDArray[np.float64]
Z_CAM = np.array([0.0, 0.0, 1.0])
ERROR_SOURCES = ("moving", "fused", "raw")
# The fusion's curvature random walk for scanning: with the fusion's default (2 1/(m sqrt s))
# the curvature is forgotten faster than a scan at 0.02 m/s observes it, and the feed-forward
# stays gated off on most cylinders (docs/scanning.md; tuned on scan seeds 0-29).
SCAN_FUSION = {"curvature_walk_per_m_sqrt_s": 0.5}


@dataclass(frozen=True)
class CurvatureConfig:
    """Parameters of :class:`CurvatureFeedforwardPolicy` (SI units).

    Attributes:
        latency_frames: frames between a depth frame's capture and its observation (the
            env's ``perception_latency_frames``); each estimate is fused with the TCP pose
            of that many steps ago.
        feedforward_gain: scale of ``w_ff`` (1 = the prediction; 0 turns it off).
        max_curvature_sigma_per_m, max_curvature_rel_sigma: the shape is trusted (else the
            feed-forward is 0) while the 1-sigma of ``K u`` (``u`` the unit surface velocity)
            is below the larger of this [1/m] and this fraction of ``|K u|``.
        min_fused_frames: frames the fused surface must hold before it is used.
        min_lever: smallest singular value of ``I + Pi [p]x [n]x K`` accepted; below it the
            surface point's speed is capped at ``|Pi (v + w x p)| / min_lever``.
        max_feedforward_radps: cap on ``|w_ff|`` [rad/s].
        standoff_gain_per_s: ``k_s`` of the standoff hold [1/s]; 0 holds only the rate.
        error_source: "moving" (fused while the operator moves the camera along the surface,
            raw otherwise), "fused" (latency compensated) or "raw" (the observation's).
        fusion: the base-frame fusion's parameters (``SCAN_FUSION`` on its defaults).
        tracking_gain_per_s: ``k`` of the tracking tilt ``w_fb = k e`` [1/s] while the
            operator moves the camera (module docstring); 0 (off) by default.
        max_tracking_radps: cap on ``|w_fb|`` [rad/s].
    """

    latency_frames: int = 1
    feedforward_gain: float = 1.0
    max_curvature_sigma_per_m: float = 1.0
    max_curvature_rel_sigma: float = 0.5
    min_fused_frames: int = 5
    min_lever: float = 0.25
    max_feedforward_radps: float = 0.5
    standoff_gain_per_s: float = 1.0
    error_source: str = "moving"
    fusion: FusionConfig = field(default_factory=lambda: FusionConfig(**SCAN_FUSION))
    # tracking gain while scanning (issue 26 item 3; off by default)
    tracking_gain_per_s: float = option(
        0.0, help="proportional tilt rate on the error while the operator moves (0: off)",
        units="1/s", low=0.0, high=10.0,
    )  # fmt: skip
    max_tracking_radps: float = option(
        0.1, help="cap on the tracking tilt rate", units="rad/s", low=0.0, low_open=True
    )

    def __post_init__(self) -> None:
        check_options(self)
        require(self.latency_frames >= 0, "latency_frames must be >= 0")
        require(self.feedforward_gain >= 0, "feedforward_gain must be >= 0")
        require(self.max_curvature_sigma_per_m > 0, "max_curvature_sigma_per_m must be > 0")
        require(self.max_curvature_rel_sigma >= 0, "max_curvature_rel_sigma must be >= 0")
        require(self.min_fused_frames >= 1, "min_fused_frames must be >= 1")
        require(0 < self.min_lever <= 1, "min_lever must be in (0, 1]")
        require(self.max_feedforward_radps > 0, "max_feedforward_radps must be > 0")
        require(self.standoff_gain_per_s >= 0, "standoff_gain_per_s must be >= 0")
        require(
            self.error_source in ERROR_SOURCES,
            f"error_source must be one of {ERROR_SOURCES}, got {self.error_source!r}",
        )


# The tracking gain of ``--policy admittance-curvature-track``: the direct PPO's effective gain
# (1.3 1/s), checked on scan seeds 0-9 against 2.5 and 4 1/s (caps 0.2, 0.3 rad/s: peak speed
# 0.099 and 0.109 m/s, over v_max at 4), docs/scanning.md; ``admittance-curvature`` keeps it off.
TRACKING_GAIN_PER_S = 1.3
TRACKING_CAP_RADPS = 0.1


# --- the geometry (pure functions) -------------------------------------------------------------


def tangent_basis_cam(n_cam: F) -> F:
    """(3, 2) orthonormal basis of the plane perpendicular to unit ``n_cam``."""
    a = np.eye(3)[int(np.argmin(np.abs(n_cam)))]
    u = cross3(n_cam, a)
    u /= np.linalg.norm(u)
    return np.column_stack((u, cross3(n_cam, u)))


def shape_operator_cam(curvature_per_m: F, B_base: F, R_base_cam: F) -> F:
    """``K`` (3, 3) [1/m] in ``cam`` from the fusion's ``A = [[a0, a1], [a1, a2]]`` in the
    base-frame tangent basis ``B_base`` (3, 2) and the camera orientation ``R_base_cam``."""
    a = np.asarray(curvature_per_m, dtype=float)
    A = np.array([[a[0], a[1]], [a[1], a[2]]])
    T = R_base_cam.T @ B_base
    return T @ A @ T.T


def axis_slide(n_cam: F) -> F:
    """``Pi = I - z n^T / (n . z)`` (3, 3): a velocity of the axis point made a velocity on
    the tangent plane by sliding along the optical axis."""
    return np.eye(3) - np.outer(Z_CAM, n_cam) / float(n_cam[2])


def feedforward_rate(
    n_cam: F, p_cam: F, K_cam: F, v_cam: F, w_cam: F, min_lever: float = 0.0
) -> tuple[F, F]:
    """``(w_ff, v_s)``: the camera rotation [rad/s] that turns the optical axis with the
    surface normal under the twist ``(v, w)`` plus ``w_ff``, and the surface point's velocity
    [m/s] then (module docstring). ``n_cam`` unit normal, ``p_cam`` pivot [m], ``K_cam``
    (3, 3) shape operator [1/m]; ``n . z`` must not be 0 (the axis in the tangent plane)."""
    T = tangent_basis_cam(n_cam)
    Pi = axis_slide(n_cam)
    k = T.T @ K_cam @ T  # 2x2 in the basis T
    b = T.T @ Pi @ (v_cam + cross3(w_cam, p_cam))
    M = np.eye(2) + T.T @ Pi @ skew(p_cam) @ skew(n_cam) @ T @ k
    s2 = np.linalg.solve(M, b) if abs(np.linalg.det(M)) > 1e-12 else np.zeros(2)
    cap = float(np.linalg.norm(b)) / min_lever if min_lever > 0 else math.inf
    speed = float(np.linalg.norm(s2))
    if speed > cap:
        s2 *= cap / speed
    v_s = T @ s2
    return cross3(n_cam, K_cam @ v_s), v_s


def standoff_rate(n_cam: F, p_cam: F, v_cam: F, w_cam: F, omega_n_cam: F) -> float:
    """``ds/dt`` [m/s] of the axis distance to the tangent plane at ``p_cam`` under the camera
    twist ``(v, w)`` while the normal turns at ``omega_n_cam`` (module docstring)."""
    nz = float(n_cam[2])
    n_dot = cross3(omega_n_cam - w_cam, n_cam)
    s = float(n_cam @ p_cam) / nz
    c_dot = float(n_dot @ p_cam) - float(n_cam @ (v_cam + cross3(w_cam, p_cam)))
    return c_dot / nz - s * float(n_dot[2]) / nz


def motion_sigma_per_m(curvature_cov: F, B_base: F, R_base_cam: F, v_s_cam: F) -> float:
    """1-sigma [1/m] of the fused ``K u`` along the unit surface velocity ``u`` (largest
    axis of its 2x2 covariance); ``inf`` when the surface point does not move."""
    speed = float(np.linalg.norm(v_s_cam))
    if speed <= 0 or not np.all(np.isfinite(curvature_cov)):
        return math.inf
    d = B_base.T @ (R_base_cam @ v_s_cam) / speed
    J = np.array([[d[0], d[1], 0.0], [0.0, d[0], d[1]]])
    return math.sqrt(max(float(np.max(np.linalg.eigvalsh(J @ curvature_cov @ J.T))), 0.0))


# --- the policy --------------------------------------------------------------------------------


def _estimate_of(obs: Observation) -> NormalEstimate:
    """The observation's perception result as a :class:`NormalEstimate` (cam frame)."""
    if float(np.asarray(obs["perception_valid"]).reshape(-1)[0]) <= 0.5:
        return NormalEstimate.invalid("perception not valid")
    n = np.asarray(obs["normal_cam"], dtype=float)
    norm = float(np.linalg.norm(n))
    if not norm > 0:
        return NormalEstimate.invalid("zero normal")
    ratio, rms_mm, kpts = (float(x) for x in np.asarray(obs["perception_quality"]))
    p = np.asarray(obs["pivot_cam"], dtype=float)
    return NormalEstimate(n / norm, p, ratio, rms_mm * 1e-3, int(round(kpts * 1000)), True)


class CurvatureFeedforwardPolicy(AdmittanceWrapper):
    """The paper's law plus the curvature feed-forward of the module docstring (a ``Policy``;
    ``f``: the error of the fused surface while the operator moves the camera, ``g``: the
    feed-forward and the standoff hold added to the law's twist, ``controllers/law_wrapper``).

    ``last_output`` is the law's own output (its torque for the harness); ``last_feedforward``
    the rotation [rad/s, cam] added this step, ``last_reason`` why it is 0 when it is.
    """

    def __init__(
        self,
        config: AdmittanceConfig | None = None,
        ctrl_dt_s: float = 1.0 / 30.0,
        curvature: CurvatureConfig | None = None,
    ) -> None:
        super().__init__(config, ctrl_dt_s)
        self.cfg = curvature or CurvatureConfig()
        self.fusion = NormalFusion(self.cfg.fusion)
        self._inv_scale = 1.0 / TASK.action_scale
        self.reset()

    def reset_state(self) -> None:
        self.fusion.reset()
        self._poses: deque[F] = deque(maxlen=self.cfg.latency_frames + 1)
        self._step = 0
        self._standoff_ref_m = math.nan
        self.last_feedforward = np.zeros(3)
        self.last_reason = "no frame yet"
        self._now: tuple[F, tuple[NormalEstimate, FusedEstimate] | None] | None = None

    def law_observation(self, observation: Observation) -> Observation:
        """Fuse this frame; the law aligns on the fused surface now where ``error_source``
        says so. Keeps the pose and the surface now for :meth:`command`."""
        T_now = pose_to_T(np.asarray(observation["tcp_pose_base"], dtype=float))
        self._poses.append(T_now)
        t_now = self._step * self.ctrl_dt_s
        self._step += 1
        raw = _estimate_of(observation)
        t_cap = t_now - (len(self._poses) - 1) * self.ctrl_dt_s
        fused = self.fusion.update(raw, self._poses[0], t_cap) if raw.valid else None
        surface = self._surface_now(fused, T_now, t_now)
        self._now = (T_now, surface)
        obs = dict(observation)
        if surface is not None and self._fused_error(observation):
            obs["error_cam"] = alignment_error(surface[0].normal).astype(np.float32)
            obs["perception_valid"] = np.ones(1, np.float32)
        return obs

    def command(
        self, observation: Observation, law_observation: Observation, action: NDArray[np.float32]
    ) -> NDArray[np.float32]:
        """The law's twist plus the feed-forward (none without a usable surface)."""
        out = self.inner.last_output
        if out is None or self._now is None:
            raise RuntimeError("command() before the law stepped")  # act() always sets both
        T_now, surface = self._now
        twist = out.twist_cam.copy()
        if surface is not None:
            twist = self._feedforward(twist, surface, T_now, observation)
        else:
            self.last_feedforward = np.zeros(3)
        return np.clip(twist * self._inv_scale, -1.0, 1.0).astype(np.float32)

    def _fused_error(self, obs: Observation) -> bool:
        """Whether the law aligns on the fused surface this step (``error_source``)."""
        if self.cfg.error_source != "moving":
            return self.cfg.error_source == "fused"
        return bool(np.any(np.asarray(obs["operator_cmd"], dtype=float)[:2]))

    def _surface_now(
        self, fused: FusedEstimate | None, T_now: F, t_now: float
    ) -> tuple[NormalEstimate, FusedEstimate] | None:
        """The fused surface under the camera now and the fusion, or None (with the reason)
        when it cannot be used this step (the law then acts on the raw estimate alone)."""
        if fused is None:
            self.last_reason = "perception not valid"
            return None
        if fused.n_fused < self.cfg.min_fused_frames:
            self.last_reason = f"fused {fused.n_fused} < {self.cfg.min_fused_frames} frames"
            return None
        est = fused.in_camera(T_now, t_now)
        if not est.valid or abs(float(est.normal[2])) < 0.1:
            self.last_reason = est.reason or "axis grazes the surface"
            return None
        return est, fused

    def _feedforward(
        self, twist: F, surface: tuple[NormalEstimate, FusedEstimate], T_now: F, obs: Observation
    ) -> F:
        """The law's twist plus the orbit moved to the range now, ``w_ff`` and the standoff
        hold, scaled as a whole to ``|v| <= v_max``."""
        est, fused = surface
        n, p = est.normal, est.point
        R = T_now[:3, :3]
        s = float(n @ p) / float(n[2])  # range along the axis
        d_law = self.inner.config.d_m
        twist[0] -= (s - d_law) * twist[4]  # orbit about the pivot at the range now
        twist[1] += (s - d_law) * twist[3]
        if self.cfg.tracking_gain_per_s > 0 and self._fused_error(obs):
            twist += self._tracking_tilt(n, s)
        v, w = twist[:3], twist[3:]
        K = shape_operator_cam(fused.curvature_per_m, fused.B_base, R)
        w_ff, v_s = feedforward_rate(n, p, K, v, w, self.cfg.min_lever)
        sigma = motion_sigma_per_m(fused.curvature_cov, fused.B_base, R, v_s)
        speed = float(np.linalg.norm(v_s))
        k_u = float(np.linalg.norm(K @ v_s)) / speed if speed > 0 else 0.0
        if sigma > max(self.cfg.max_curvature_sigma_per_m, self.cfg.max_curvature_rel_sigma * k_u):
            self.last_reason = f"curvature along the motion uncertain ({sigma:.2f} 1/m)"
            w_ff = np.zeros(3)
        else:
            self.last_reason = ""
            w_ff = self.cfg.feedforward_gain * w_ff
            w_ff[2] = 0.0  # roll stays the operator's
            rate = float(np.linalg.norm(w_ff))
            if rate > self.cfg.max_feedforward_radps:
                w_ff *= self.cfg.max_feedforward_radps / rate
        twist[3:] = w + w_ff
        twist[2] += self._standoff_hold(n, p, s, twist, w_ff, obs)
        self.last_feedforward = w_ff
        speed = float(np.linalg.norm(twist[:3]))
        v_max = self.inner.config.v_max_mps
        return twist * (v_max / speed) if speed > v_max else twist

    def _tracking_tilt(self, n: F, s: float) -> F:
        """The tracking twist: ``w_fb = k e`` (capped) about the surface point at range ``s``
        on the axis, ``e`` the error of the normal ``n`` (the law's input this step)."""
        w_fb = self.cfg.tracking_gain_per_s * alignment_error(n)
        w_fb[2] = 0.0
        rate = float(np.linalg.norm(w_fb))
        if rate > self.cfg.max_tracking_radps:
            w_fb *= self.cfg.max_tracking_radps / rate
        return np.concatenate([cross3(np.array([0.0, 0.0, s]), w_fb), w_fb])

    def _standoff_hold(self, n: F, p: F, s: float, twist: F, w_ff: F, obs: Observation) -> float:
        """``v_z`` to add so that the range stays at its reference (the operator's own
        motion along the axis sets the reference instead)."""
        if abs(float(np.asarray(obs["operator_cmd"])[2])) > 1e-6 or not math.isfinite(
            self._standoff_ref_m
        ):
            self._standoff_ref_m = s
            return 0.0
        rate = standoff_rate(n, p, twist[:3], twist[3:], w_ff)
        return rate + self.cfg.standoff_gain_per_s * (s - self._standoff_ref_m)


def tracking_policy(
    config: AdmittanceConfig | None = None, ctrl_dt_s: float = 1.0 / 30.0
) -> CurvatureFeedforwardPolicy:
    """``--policy admittance-curvature-track``: the curvature feed-forward with the tracking
    gain on (``TRACKING_GAIN_PER_S``, ``TRACKING_CAP_RADPS``)."""
    cfg = CurvatureConfig(
        tracking_gain_per_s=TRACKING_GAIN_PER_S, max_tracking_radps=TRACKING_CAP_RADPS
    )
    return CurvatureFeedforwardPolicy(config, ctrl_dt_s, cfg)
