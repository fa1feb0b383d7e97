"""Start poses on a part: where the part stands, where on it the camera starts, and why a draw
was refused.

One draw (an explicit function of the config and the env's generator, in this order):

1. the part ~ uniform over the env's parts, once per episode (refused draws stay on it);
2. its pose: yaw about the world vertical ~ U(``part_yaw_deg``), then a tilt ~
   U(``part_tilt_deg``) about a horizontal axis of azimuth ~ U(0, 2 pi); the centre of its
   bounds at ``P_NOMINAL_WORLD`` (x, y) + U(-j, j)^2 with j = ``part_jitter_m``, raised so the
   part clears the table top (z = max(P_NOMINAL z, table + half its height));
3. the anchor: a triangle ~ area-weighted, a point in it ~ uniform; its truth normal n
   (outward: the winding's side, as for every part; ``scene.part``);
4. the start angles as every scene's (``episode.start_angles``): the camera at ``standoff_m``
   from the anchor on an axis tilted from -n by the initial error, rolled;
5. the sensor and servo draws (``episode.sensor_and_servo_draws``).

Refused, counted by reason (:class:`Rejection`), checked cheapest first:
``facing`` the normal points more than 30 deg below the horizon (the camera would have to look
up from under the part); ``workspace`` the camera, at the start or aligned at the standoff,
leaves the task's workspace box (shrunk by 5 cm) or comes within 5 cm of the table;
``occluded`` the part hides the anchor from the start camera; ``edge`` one of a 5 x 5 grid of
the perception ROI's rays misses the part (at the start pose or aligned), or, with
``part_scan_margin_m`` > 0, the optical axis misses the part at one of 8 points that far from
the anchor (room for a scanning operator); ``feature`` the aligned ROI holds a feature sharper
than the estimator can follow: a ray's hit normal turns from the anchor's by more than a
sphere of the perception's ``min_radius_m`` (4 cm) would at that distance, + 2 deg (a weld
toe, a machined edge: there the normal at the axis is not what a ROI of 5 cm measures);
``unmeasurable`` the estimator itself cannot measure the start: on the noise-free ROI
ray-cast from the aligned pose it finds no surface or misses the truth normal by more than
``UNMEASURABLE_DEG`` (0.5 deg, half the 1 deg success band, the other half left to the depth
noise, the systematic depth error and the 0.3 deg mount error: a coarse tessellation whose
facets the ROI averages sets the final error there, seen within 0.2 deg on the duck, a
curvature the local fit refuses); on the noise-free ROI from the tilted start pose it finds
no surface (the law has nothing to act on: a tilted view whose larger footprint takes in a
tooth flank); or, with the episode's own depth error model (drawn in 5, its per-episode
systematic term left out), it finds the surface in fewer than ``NOISY_VALID_MIN`` of
``NOISY_FRAMES`` frames at the start or at the aligned pose (a patch so curved that the
D405's noise leaves the fit's normal too uncertain: the law would stall there); then in
the env ``ik`` no joint solution at the start or at the aligned pose (:func:`aligned_pose`:
where the law takes the camera), ``singular`` the start or the aligned pose where the servo
already slows down (a part's far side that the arm reaches only stretched out: the law would
stop at the singularity short of aligned), ``contact`` the arm touches the part.
"""

from __future__ import annotations

import enum
import math
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from inspect_env.core.frames import rotvec_to_matrix
from inspect_env.core.intrinsics import Intrinsics
from inspect_env.perception.estimator import PerceptionConfig, default_roi, estimate_normal
from inspect_env.scene.builder import TABLE_TOP_Z_M
from inspect_env.scene.coverage import FACING_MIN_UP
from inspect_env.scene.episode import (
    P_NOMINAL_WORLD,
    Episode,
    camera_start,
    sensor_and_servo_draws,
    start_angles,
)
from inspect_env.scene.part_surface import PartKind
from inspect_env.scene.surfaces import Surface
from inspect_env.sensing.depth_noise import DepthNoiseConfig, apply_depth_noise
from inspect_env.sensing.raycast import RoiRaycaster

F = NDArray[np.float64]
FACING_MIN_Z = FACING_MIN_UP  # 30 deg below the horizon; coverage's eligible skin uses it too
WORKSPACE_MARGIN_M = 0.05
TABLE_CLEARANCE_M = 0.05
ROI_GRID = 5
UNMEASURABLE_DEG = 0.5  # half the 1 deg success band: the rest is noise, systematic, mount error
SCAN_DIRECTIONS = 8
NOISY_FRAMES = 3  # noisy frames the estimator must mostly measure, at the start and aligned
NOISY_VALID_MIN = 2
TURN_STEP_M = 0.005  # how far turn_rate_along moves the axis either way
NOISY_SEED = 0  # the measurability test's own generator: the env's draws stay untouched


class Rejection(enum.StrEnum):
    """Why a start draw was refused (module docstring)."""

    FACING = "facing"
    WORKSPACE = "workspace"
    OCCLUDED = "occluded"
    EDGE = "edge"
    FEATURE = "feature"
    UNMEASURABLE = "unmeasurable"
    IK = "ik"
    SINGULAR = "singular"
    CONTACT = "contact"


def describe(counts: Counter) -> str:
    """``"ik 12, edge 3"``: the counts of a sampler's refusals, largest first."""
    items = sorted(counts.items(), key=lambda kv: -kv[1])
    return ", ".join(f"{Rejection(k).value} {n}" for k, n in items) or "none"


def _roi_rays_cam(intrinsics: Intrinsics, perception: PerceptionConfig) -> F:
    """Unit rays (ROI_GRID^2, 3) [cam frame] over the perception ROI's window."""
    roi = default_roi(intrinsics, perception)
    u = np.linspace(roi.u0, roi.u1 - 1, ROI_GRID)
    v = np.linspace(roi.v0, roi.v1 - 1, ROI_GRID)
    uu, vv = np.meshgrid(u, v)
    rays = np.stack(
        [(uu - intrinsics.cx) / intrinsics.fx, (vv - intrinsics.cy) / intrinsics.fy,
         np.ones_like(uu)], axis=-1,
    ).reshape(-1, 3)  # fmt: skip
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def aligned_pose(R_wc: F, normal: F, anchor: F, standoff: float) -> tuple[F, F]:
    """Where the law takes a start camera ``R_wc``: turned by the smallest rotation that puts
    its optical axis on ``-normal`` (so its roll about the axis is kept), at ``standoff``
    along ``normal`` from ``anchor`` [world frame]."""
    z, target = R_wc[:, 2], -np.asarray(normal, float)
    axis = np.cross(z, target)
    s, c = float(np.linalg.norm(axis)), float(np.dot(z, target))
    R = R_wc if s < 1e-12 else rotvec_to_matrix(axis / s * math.atan2(s, c)) @ R_wc
    return R, np.asarray(anchor, float) + standoff * np.asarray(normal, float)


class PartStartSampler:
    """Draws part episodes (module docstring); the env adds the checks that need the arm."""

    def __init__(
        self,
        kinds: Sequence[PartKind],
        config: Any,
        intrinsics: Intrinsics,
        perception: PerceptionConfig,
        T_base_world: F,
    ) -> None:
        self.kinds, self.cfg = list(kinds), config
        self._rays_cam = _roi_rays_cam(intrinsics, perception)
        self._min_radius_m = perception.min_radius_m
        self._roi = RoiRaycaster(None, intrinsics, perception)  # its rays only: cast here
        self._T_base_world = np.asarray(T_base_world, float)
        box = np.asarray(config.workspace_m, float)
        self._box = box + np.array([WORKSPACE_MARGIN_M, -WORKSPACE_MARGIN_M])
        self._cdf = [np.cumsum(k.part.face_areas) / k.part.face_areas.sum() for k in self.kinds]

    def choose_part(self, rng: np.random.Generator) -> int:
        """Draw 1, once per episode: the refused draws that follow stay on this part (so a
        part with little valid surface is not drawn less often)."""
        return int(rng.integers(len(self.kinds)))

    def draw(self, rng: np.random.Generator, i: int, rejections: Counter) -> Episode | None:
        """One draw of draws 2-5 on part ``i``; ``None`` (and one more count in
        ``rejections``) when refused."""
        kind = self.kinds[i]
        R_wp, p_wp = self._pose(kind, rng)
        a_local, n_local = self._anchor(i, rng)
        anchor, normal = R_wp @ a_local + p_wp, R_wp @ n_local
        error_deg, azimuth, roll = start_angles(self.cfg, rng)
        R_wc, p_wc = camera_start(
            normal, anchor, math.radians(error_deg), azimuth, roll, self.cfg.standoff_m
        )
        rest = sensor_and_servo_draws(self.cfg, rng)
        reason = self._refusal(kind, R_wp, p_wp, anchor, normal, R_wc, p_wc, rest[0])
        if reason is not None:
            rejections[reason] += 1
            return None
        return Episode(Surface(kind.name), R_wp, p_wp, anchor, normal, R_wc, p_wc, error_deg, *rest)

    def _pose(self, kind: PartKind, rng: np.random.Generator) -> tuple[F, F]:
        """``R_world_part``, ``p_world_part`` (draw 2)."""
        yaw = math.radians(rng.uniform(*self.cfg.part_yaw_deg))
        tilt = math.radians(rng.uniform(*self.cfg.part_tilt_deg))
        az = rng.uniform(0.0, 2 * math.pi)
        R = rotvec_to_matrix([math.cos(az) * tilt, math.sin(az) * tilt, 0.0]) @ rotvec_to_matrix(
            [0.0, 0.0, yaw]
        )
        lo, hi = kind.part.bounds_m
        centre_local = 0.5 * (lo + hi)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])]) - centre_local  # fmt: skip
        half_height = float(np.max(np.abs(corners @ R.T)[:, 2]))
        jitter = rng.uniform(-1.0, 1.0, 2) * self.cfg.part_jitter_m
        centre = np.array([
            P_NOMINAL_WORLD[0] + jitter[0],
            P_NOMINAL_WORLD[1] + jitter[1],
            max(P_NOMINAL_WORLD[2], TABLE_TOP_Z_M + half_height),
        ])  # fmt: skip
        return R, centre - R @ centre_local

    def _anchor(self, i: int, rng: np.random.Generator) -> tuple[F, F]:
        """A point on part ``i`` (area-weighted) and its truth normal [part frame] (draw 3)."""
        kind = self.kinds[i]
        tri = min(int(np.searchsorted(self._cdf[i], rng.random())), len(self._cdf[i]) - 1)
        r1, r2 = rng.random(2)
        s = math.sqrt(r1)
        bary = np.array([1.0 - s, s * (1.0 - r2), s * r2])
        p = bary @ kind.part.vertices[kind.part.faces[tri]]
        n = kind.geometry.normal_at(np.array([tri]), bary[None])[0]
        return p, n

    def _in_box(self, p_world: F) -> bool:
        p_base = self._T_base_world[:3, :3] @ p_world + self._T_base_world[:3, 3]
        inside = bool(((p_base >= self._box[:, 0]) & (p_base <= self._box[:, 1])).all())
        return inside and p_world[2] >= TABLE_TOP_Z_M + TABLE_CLEARANCE_M

    def _refusal(
        self,
        kind: PartKind,
        R_wp: F,
        p_wp: F,
        anchor: F,
        normal: F,
        R_wc: F,
        p_wc: F,
        noise: DepthNoiseConfig,
    ) -> Rejection | None:
        if normal[2] < FACING_MIN_Z:
            return Rejection.FACING
        R_al, p_al = aligned_pose(R_wc, normal, anchor, self.cfg.standoff_m)
        if not (self._in_box(p_wc) and self._in_box(p_al)):
            return Rejection.WORKSPACE
        to_local = lambda v: v @ R_wp  # noqa: E731  (row vectors: R_wp.T @ v)
        d = (anchor - p_wc) / np.linalg.norm(anchor - p_wc)
        t, _, _ = kind.geometry.cast(to_local(p_wc - p_wp)[None], to_local(d)[None])
        if not t[0] > self.cfg.standoff_m - 2e-3:
            return Rejection.OCCLUDED
        for R, p in ((R_wc, p_wc), (R_al, p_al)):
            dirs = to_local(self._rays_cam @ R.T)
            origins = np.repeat(to_local(p - p_wp)[None], len(dirs), axis=0)
            t, tri, bary = kind.geometry.cast(origins, dirs)
            if not np.isfinite(t).all():
                return Rejection.EDGE
        hits = origins + t[:, None] * dirs  # the aligned ROI's footprint [part frame]
        if self._sharp(kind.geometry.normal_at(tri, bary), hits, to_local(anchor - p_wp),
                       to_local(normal)):  # fmt: skip
            return Rejection.FEATURE
        if self.cfg.part_scan_margin_m > 0 and not self._scan_room(kind, R_wp, p_wp, R_al, p_al):
            return Rejection.EDGE
        if self._unmeasurable(kind, R_wp, p_wp, (R_wc, p_wc), (R_al, p_al), normal, noise):
            return Rejection.UNMEASURABLE
        return None

    def _roi_depth(self, kind: PartKind, R_wp: F, p_wp: F, R: F, p: F) -> NDArray[np.float32]:
        """The noise-free ROI depth crop [m] of a camera at ``(R, p)`` [world] seeing the part."""
        dirs = (self._roi.rays_cam @ R.T) @ R_wp
        origins = np.broadcast_to((p - p_wp) @ R_wp, dirs.shape)
        t, _, _ = kind.geometry.cast(origins, dirs)
        return self._roi.depth_from_distances(t)

    def _estimate(self, depth: NDArray[np.float32]) -> Any:
        return estimate_normal(depth, self._roi.intrinsics, self._roi.perception_config)

    def _unmeasurable(
        self,
        kind: PartKind,
        R_wp: F,
        p_wp: F,
        start: tuple[F, F],
        aligned: tuple[F, F],
        normal: F,
        noise: DepthNoiseConfig,
    ) -> bool:
        """The estimator cannot measure this start (module docstring, ``unmeasurable``):
        aligned and noise-free it misses the truth at the axis by more than
        ``UNMEASURABLE_DEG`` or finds no surface; tilted at the start and noise-free it finds
        none; with the episode's depth noise it finds the surface in fewer than
        ``NOISY_VALID_MIN`` of ``NOISY_FRAMES`` frames at either pose."""
        depth_start = self._roi_depth(kind, R_wp, p_wp, *start)
        depth_al = self._roi_depth(kind, R_wp, p_wp, *aligned)
        est = self._estimate(depth_al)
        if not est.valid:
            return True
        n_cam = aligned[0].T @ normal
        cos = float(np.clip(np.dot(est.normal, n_cam), -1.0, 1.0))
        if math.degrees(math.acos(cos)) > UNMEASURABLE_DEG:
            return True
        if not self._estimate(depth_start).valid:
            return True
        rng = np.random.default_rng(NOISY_SEED)
        intr = self._roi.intrinsics
        for depth in (depth_start, depth_al):
            valid = 0
            for k in range(NOISY_FRAMES):
                valid += self._estimate(apply_depth_noise(depth, intr, noise, rng)).valid
                if valid >= NOISY_VALID_MIN or valid + NOISY_FRAMES - 1 - k < NOISY_VALID_MIN:
                    break
            if valid < NOISY_VALID_MIN:
                return True
        return False

    def _sharp(self, normals: F, hits: F, anchor: F, n_anchor: F) -> bool:
        """A ROI hit whose normal turns from the anchor's more than a sphere of the estimator's
        smallest radius would at that distance (+ 2 deg): a feature sharper than the local
        fit can follow (a weld toe, a machined edge), where the normal at the axis is not
        what the ROI measures."""
        rho = np.linalg.norm(hits - anchor, axis=1)
        limit = np.arcsin(np.clip(rho / self._min_radius_m, 0.0, 1.0)) + math.radians(2.0)
        cos = np.abs(normals @ n_anchor)  # turned to the viewer: the sign is the winding's
        return bool((np.arccos(np.clip(cos, -1.0, 1.0)) > limit).any())

    def turn_rate_along(
        self, kind: PartKind, R_wp: F, p_wp: F, origin: F, axis: F, travel: F
    ) -> float:
        """How fast the truth normal turns per metre [rad/m] under an optical axis ``axis``
        from ``origin`` [world] carried along ``travel`` (a world direction across the axis)
        or back: the larger angle between the normal at the axis and at the axis moved by
        ``TURN_STEP_M`` either way, over the distance of the hits. 0 when the axis misses."""
        offsets = np.array([0.0, TURN_STEP_M, -TURN_STEP_M])[:, None] * np.asarray(travel)
        origins = (origin + offsets - p_wp) @ R_wp
        dirs = np.repeat((np.asarray(axis) @ R_wp)[None], 3, axis=0)
        t, tri, bary = kind.geometry.cast(origins, dirs)
        hit = np.isfinite(t)
        if not hit[0] or not hit[1:].any():
            return 0.0
        normals = kind.geometry.normal_at(tri[hit], bary[hit])
        points = origins[hit] + t[hit, None] * dirs[hit]
        cos = np.abs(normals[1:] @ normals[0])  # seen from one side
        dist = np.linalg.norm(points[1:] - points[0], axis=1)
        return float(np.max(np.arccos(np.clip(cos, -1.0, 1.0)) / np.maximum(dist, 1e-9)))

    def inspectable(self, kind: PartKind, R_wp: F, p_wp: F, R_wc: F, p_wc: F) -> bool:
        """Whether a camera at ``p_wc`` [world] looking along ``R_wc``'s optical axis sees the
        part's inspectable surface there, by the start sampler's own rules for a start's
        aligned pose (module docstring): the axis meets the part; its truth normal n there
        faces the camera side (``facing``); the camera aligned on n at the standoff stays in
        the workspace (``workspace``); every ray of the aligned ROI grid meets the part
        (``edge``) and none sees a feature sharper than the estimator follows (``feature``).
        Not checked (too costly per step): IK, singularity, the estimator itself. What a
        scanning operator on a part asks of the point ahead (``part_scan_lookahead_m``)."""
        to_local = lambda v: v @ R_wp  # noqa: E731  (row vectors: R_wp.T @ v)
        o, d = to_local(np.asarray(p_wc, float) - p_wp), to_local(np.asarray(R_wc)[:, 2])
        t, tri, bary = kind.geometry.cast(o[None], d[None])
        if not np.isfinite(t[0]):
            return False
        n_local = kind.geometry.normal_at(tri, bary)[0]
        if float(n_local @ d) > 0.0:  # turned to the camera (an open sheet has two sides)
            n_local = -n_local
        normal = R_wp @ n_local
        if normal[2] < FACING_MIN_Z:
            return False
        anchor_local = o + t[0] * d
        R_al, p_al = aligned_pose(np.asarray(R_wc, float), normal, R_wp @ anchor_local + p_wp,
                                  self.cfg.standoff_m)  # fmt: skip
        if not self._in_box(p_al):
            return False
        dirs = to_local(self._rays_cam @ R_al.T)
        origins = np.repeat(to_local(p_al - p_wp)[None], len(dirs), axis=0)
        t, tri, bary = kind.geometry.cast(origins, dirs)
        if not np.isfinite(t).all():
            return False
        hits = origins + t[:, None] * dirs
        return not self._sharp(kind.geometry.normal_at(tri, bary), hits, anchor_local, n_local)

    def _scan_room(self, kind: PartKind, R_wp: F, p_wp: F, R_al: F, p_al: F) -> bool:
        """The aligned camera's axis meets the part at 8 offsets of ``part_scan_margin_m``."""
        ang = np.linspace(0.0, 2 * math.pi, SCAN_DIRECTIONS, endpoint=False)
        m = self.cfg.part_scan_margin_m
        offsets = (np.cos(ang)[:, None] * R_al[:, 0] + np.sin(ang)[:, None] * R_al[:, 1]) * m
        origins = (p_al + offsets - p_wp) @ R_wp
        dirs = np.repeat((R_al[:, 2] @ R_wp)[None], SCAN_DIRECTIONS, axis=0)
        t, _, _ = kind.geometry.cast(origins, dirs)
        return bool(np.isfinite(t).all())
