"""Surface normal and pivot from one depth frame: ROI -> RANSAC -> PCA -> local fit at the axis.

Frames and units: the depth frame is ``(H, W)`` planar z [m] (0, NaN or inf = no data);
every point, normal and pivot is in the ``cam`` optical frame (x right, y down, z forward)
[m]. The normal points out of the surface toward the camera (``n . p < 0``; ``z < 0`` in view).

Pipeline (:func:`estimate_normal`):
1. deproject a square ROI centred on the principal point (stride so that <= ``max_points``);
2. RANSAC plane (open3d ``segment_plane``, seeded, one thread: reproducible) with a distance
   threshold of 3 sigma of the D405 axial noise at the ROI's median depth (>= 0.5 mm);
3. PCA on the RANSAC inliers (eigenvector of the smallest eigenvalue): the first normal, and
   the first pivot where that plane meets the optical axis;
4. local fit about the pivot, twice: the ROI points in the largest ball around the pivot
   that the ROI's view holds (and, on a curved surface, of radius <= 0.4 x the fitted radius
   of curvature), as heights over the tangent plane; a quadric, trimmed (3 MAD, then the
   threshold), or a plane if the F-test finds no significant curvature. The normal is the
   fit's normal where the optical axis meets it, and that point is the pivot. A plane fit
   over an image-square ROI would be biased on curved surfaces by curvature x the patch's
   asymmetry under tilt (several degrees on 5-10 cm radii); the quadric at the axis is not;
5. validity checks (points, inlier ratio, rms against the threshold, curvature, the fit's
   own normal uncertainty, a one-sided patch, PCA vs fit): a failed check gives
   ``valid=False`` with the reason, never NaN.

ROI size: a larger ROI averages more points, a smaller one holds less curvature bias; the
default ``roi_frac`` 0.15 was chosen on wavy surfaces. The measurements behind it are in
``docs/perception.md`` (ROI trade-off).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import open3d as o3d
from numpy.typing import NDArray

from inspect_env.core.config import require
from inspect_env.core.constants import D405_BASELINE_M, D405_FX_848_PX, D405_SUBPIXEL_PX
from inspect_env.core.errors import PerceptionError
from inspect_env.core.intrinsics import Intrinsics
from inspect_env.perception.surface_fit import (
    QuadricFit,
    axis_pivot,
    fit_trimmed,
    footprint_radius,
    height_field,
    inlier_ratio,
    patch_candidates,
    pca_plane,
)

# One thread for open3d (process-wide): its parallel RANSAC is not reproducible run to run
# (workers share the random stream; normals differ by ~1e-9) and the target is one core.
o3d.utility.set_max_threads(1)

F = NDArray[np.float64]
_SIGMA_K = D405_SUBPIXEL_PX / (D405_FX_848_PX * D405_BASELINE_M)  # axial sigma / Z^2 [1/m]


@dataclass(frozen=True)
class PerceptionConfig:
    """ROI, RANSAC and validity settings of :func:`estimate_normal` (SI units, px)."""

    roi_frac: float = 0.15  # ROI side as a fraction of the image height (square; see above)
    roi_px: int | None = None  # ROI side in px; overrides roi_frac when set
    stride: int | None = None  # pixel stride; None: smallest that keeps <= max_points
    max_points: int = 2600  # RANSAC points (sets the ROI stride)
    patch_points: int = 2000  # local-fit points (sets the patch stride)
    ransac_threshold_m: float = 0.0005  # floor of the inlier distance
    ransac_threshold_sigmas: float = 3.0  # x the D405 axial sigma at the median depth
    ransac_iterations: int = 200
    ransac_probability: float = 0.9999
    seed: int = 0  # open3d RANSAC seed
    min_points: int = 40
    min_inlier_ratio: float = 0.5
    max_rms_ratio: float = 0.5  # rms / threshold; residuals filling the band: wrong model
    max_disagreement_deg: float = 5.0  # PCA normal of the final inliers vs the fitted normal
    max_normal_sigma_deg: float = 0.4  # the fit's own 1-sigma normal uncertainty
    min_radius_m: float = 0.04  # smallest radius of curvature the local fit accepts
    curvature_radius_frac: float = 0.4  # patch radius <= this x the fitted radius
    curvature_f_crit: float = 10.0  # F-test: quadric instead of plane above this
    axis_min_cos: float = 0.1  # |n . z| below which the pivot is the centroid

    def __post_init__(self) -> None:
        require(0.0 < self.roi_frac <= 1.0, "roi_frac must be in (0, 1]")
        require(self.roi_px is None or self.roi_px >= 3, "roi_px must be >= 3 or None")
        require(self.stride is None or self.stride >= 1, "stride must be >= 1 or None")
        require(self.max_points >= 10 and self.min_points >= 10, "point counts must be >= 10")
        require(self.ransac_threshold_m > 0, "ransac_threshold_m must be > 0")
        require(self.ransac_threshold_sigmas >= 0, "ransac_threshold_sigmas must be >= 0")
        require(self.ransac_iterations >= 1, "ransac_iterations must be >= 1")
        require(0.0 < self.ransac_probability <= 1.0, "ransac_probability must be in (0, 1]")
        require(0.0 <= self.min_inlier_ratio <= 1.0, "min_inlier_ratio must be in [0, 1]")
        require(self.max_rms_ratio > 0, "max_rms_ratio must be > 0")
        require(0 < self.max_disagreement_deg <= 90, "max_disagreement_deg must be in (0, 90]")
        require(self.max_normal_sigma_deg > 0, "max_normal_sigma_deg must be > 0")
        require(self.min_radius_m > 0, "min_radius_m must be > 0")
        require(self.curvature_f_crit > 0, "curvature_f_crit must be > 0")
        require(0 < self.curvature_radius_frac <= 1, "curvature_radius_frac must be in (0, 1]")
        require(0.0 <= self.axis_min_cos < 1.0, "axis_min_cos must be in [0, 1)")


@dataclass(frozen=True)
class Roi:
    """Pixel window ``[u0, u1) x [v0, v1)`` sampled every ``stride`` px."""

    u0: int
    v0: int
    u1: int
    v1: int
    stride: int = 1


@dataclass(frozen=True)
class NormalEstimate:
    """A surface estimate in the cam frame.

    ``normal``: unit (3,), out of the surface toward the camera, at ``point``. ``point`` [m]:
    the pivot, where the optical axis meets the fitted plane (or quadric), ``point_kind ==
    "axis"``; when the axis is within ~6 deg of the surface (or misses the fit) the fitted
    surface point at the inlier centroid, ``"centroid"``; ``"none"`` when invalid.
    ``inlier_ratio``: inliers among the pixels looking at the fitted patch; ``rms_m``: inlier
    distance to the fit; ``n_points``: ROI points with data. Invalid estimates hold finite
    placeholders (normal ``-z``, point 0) and say why in ``reason``.
    """

    normal: F
    point: F
    inlier_ratio: float
    rms_m: float
    n_points: int
    valid: bool
    reason: str = ""
    point_kind: str = "axis"

    def __post_init__(self) -> None:
        for name in ("normal", "point"):
            value = np.array(getattr(self, name), dtype=np.float64)
            value.flags.writeable = False
            object.__setattr__(self, name, value)

    @classmethod
    def invalid(cls, reason: str, n_points: int = 0, inlier_ratio: float = 0.0) -> NormalEstimate:
        """A not-valid estimate with finite placeholder values."""
        return cls(
            np.array([0.0, 0.0, -1.0]),
            np.zeros(3),
            float(inlier_ratio),
            0.0,
            int(n_points),
            False,
            reason,
            "none",
        )


def _check_frame(depth: Any, intr: Intrinsics) -> None:
    if not isinstance(intr, Intrinsics):
        raise PerceptionError(f"intrinsics must be an Intrinsics, got {type(intr).__name__}")
    if not isinstance(depth, np.ndarray):
        raise PerceptionError(f"depth must be a numpy array, got {type(depth).__name__}")
    if depth.ndim != 2:
        raise PerceptionError(f"depth must be 2-D (H, W), got shape {depth.shape}")
    if np.issubdtype(depth.dtype, np.integer):
        raise PerceptionError(
            f"depth must be float metres, got {depth.dtype}; for raw z16 frames use "
            "estimate_normal_from_realsense(raw, depth_scale, intrinsics)"
        )
    if not np.issubdtype(depth.dtype, np.floating):
        raise PerceptionError(f"depth must be float metres, got dtype {depth.dtype}")
    if depth.shape != intr.shape:
        raise PerceptionError(f"depth shape {depth.shape} != intrinsics (H, W) {intr.shape}")


def default_roi(intr: Intrinsics, config: PerceptionConfig) -> Roi:
    """The square ROI of ``config`` around the principal point, clipped to the image."""
    side = config.roi_px if config.roi_px is not None else round(config.roi_frac * intr.height)
    side = max(3, min(int(side), intr.width, intr.height))
    u0 = min(max(0, round(intr.cx - (side - 1) / 2)), intr.width - side)
    v0 = min(max(0, round(intr.cy - (side - 1) / 2)), intr.height - side)
    stride = config.stride or max(1, math.ceil(side / math.sqrt(config.max_points)))
    return Roi(u0, v0, u0 + side, v0 + side, stride)


def deproject(depth: NDArray[np.floating], intrinsics: Intrinsics, roi: Roi) -> F:
    """Points ``(N, 3)`` [m, cam frame] of the ROI pixels with data (finite depth > 0)."""
    _check_frame(depth, intrinsics)
    return _deproject(depth, intrinsics, roi)


def _deproject(depth: NDArray[np.floating], intrinsics: Intrinsics, roi: Roi) -> F:
    s = roi.stride
    z = np.asarray(depth[roi.v0 : roi.v1 : s, roi.u0 : roi.u1 : s], dtype=np.float64)
    x = (np.arange(roi.u0, roi.u1, s) - intrinsics.cx) / intrinsics.fx
    y = (np.arange(roi.v0, roi.v1, s) - intrinsics.cy) / intrinsics.fy
    with np.errstate(invalid="ignore"):
        ok = z > 0  # NaN compares False
    ok &= np.isfinite(z)
    rows, cols = np.nonzero(ok)
    zz = z[rows, cols]
    return np.column_stack((x[cols] * zz, y[rows] * zz, zz))


def _toward_camera(n: F, p: F) -> F:
    return -n if float(n @ p) > 0 else n


def _roi_edges(intr: Intrinsics, roi: Roi) -> tuple[tuple[float, float], tuple[float, float]]:
    xs = ((roi.u0 - intr.cx) / intr.fx, (roi.u1 - 1 - intr.cx) / intr.fx)
    ys = ((roi.v0 - intr.cy) / intr.fy, (roi.v1 - 1 - intr.cy) / intr.fy)
    return xs, ys


def estimate_normal(
    depth: NDArray[np.floating], intrinsics: Intrinsics, config: PerceptionConfig | None = None
) -> NormalEstimate:
    """Surface normal and pivot [cam frame, m] from a planar-z depth frame ``(H, W)`` [m].

    Raises ``PerceptionError`` for programmer errors (not an array, not 2-D, not float,
    size not matching ``intrinsics``); frames a real camera can produce (empty ROI, all
    zero / NaN, too few points, not a smooth surface) give ``valid=False`` with a reason.
    """
    cfg = config or PerceptionConfig()
    _check_frame(depth, intrinsics)
    roi = default_roi(intrinsics, cfg)
    p = _deproject(depth, intrinsics, roi)
    if len(p) < cfg.min_points:
        return NormalEstimate.invalid(
            f"too few points in the ROI ({len(p)} < {cfg.min_points})", len(p)
        )
    _, _, evals = pca_plane(p)
    if evals[1] < 1e-12:  # every point on one line or spot: no surface
        return NormalEstimate.invalid("degenerate ROI points (collinear)", len(p))
    z_med = float(np.median(p[:, 2]))
    thr = max(cfg.ransac_threshold_m, cfg.ransac_threshold_sigmas * _SIGMA_K * z_med**2)
    o3d.utility.random.seed(cfg.seed)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    plane, idx = cloud.segment_plane(thr, 3, cfg.ransac_iterations, cfg.ransac_probability)
    plane = np.asarray(plane, dtype=np.float64)
    n_norm = float(np.linalg.norm(plane[:3]))
    if len(idx) < 3 or not n_norm > 0 or not np.all(np.isfinite(plane)):
        return NormalEstimate.invalid("RANSAC found no plane", len(p))
    inl = p[np.asarray(idx, dtype=np.int64)]
    n0, c0, _ = pca_plane(inl)  # PCA refinement of the RANSAC inliers
    n0 = _toward_camera(n0, c0)
    frame = (depth, intrinsics, roi)
    return _local_fit(frame, len(p), n0, c0, thr, cfg)


def _patch_points(frame, o: F, r: float, cfg: PerceptionConfig) -> F:
    """Deprojected ROI pixels that can see the ball (o, r), at the stride that gives about
    ``patch_points`` of them (a small patch on a curved surface gets every pixel)."""
    depth, intr, roi = frame
    oz = max(float(o[2]) - r, 1e-3)
    lo = [(o[i] - r) / (oz if o[i] - r < 0 else o[2] + r) for i in (0, 1)]
    hi = [(o[i] + r) / (oz if o[i] + r > 0 else o[2] + r) for i in (0, 1)]
    u0 = max(roi.u0, math.floor(intr.cx + intr.fx * lo[0]))
    u1 = min(roi.u1, math.ceil(intr.cx + intr.fx * hi[0]) + 1)
    v0 = max(roi.v0, math.floor(intr.cy + intr.fy * lo[1]))
    v1 = min(roi.v1, math.ceil(intr.cy + intr.fy * hi[1]) + 1)
    if u1 <= u0 or v1 <= v0:
        return np.empty((0, 3))
    stride = max(1, math.ceil(math.sqrt((u1 - u0) * (v1 - v0) / cfg.patch_points)))
    return _deproject(depth, intr, Roi(u0, v0, u1, v1, stride))


def _local_fit(frame, n_roi: int, n0: F, c0: F, thr: float, cfg) -> NormalEstimate:
    """Quadric fit about the axis pivot, twice (the second about the first's axis hit, on a
    ball limited to ``curvature_radius_frac / kappa``), then the validity checks."""
    n, (o, kind) = n0, axis_pivot(n0, c0, cfg.axis_min_cos)
    edges = _roi_edges(frame[1], frame[2])
    r_max = math.inf
    for _ in range(2):
        r = min(footprint_radius(n, o, *edges), r_max)
        p = _patch_points(frame, o, r, cfg)
        idx = patch_candidates(p, n, o, r, thr, cfg.min_radius_m)
        field = height_field(p[idx], o, n, r)
        out = fit_trimmed(field, thr, cfg.curvature_f_crit) if len(idx) >= 24 else None
        if out is None:
            return NormalEstimate.invalid(f"too little data about the axis ({len(idx)} pts)", n_roi)
        fit, sel = out
        o, n, kind = _pivot_on_fit(fit, cfg)
        radius = max(1.0 / max(fit.kappa_max, 1e-12), cfg.min_radius_m)  # inf for a plane
        r_max = cfg.curvature_radius_frac * radius
    inlier = np.zeros(len(p), dtype=bool)
    inlier[idx[sel]] = True
    rms = float(np.sqrt(np.mean(fit.residuals[sel] ** 2)))  # sel holds >= 12 points
    return _assess(p, inlier, fit, n, o, kind, r, thr, rms, n_roi, cfg)


def _pivot_on_fit(fit: QuadricFit, cfg: PerceptionConfig) -> tuple[F, F, str]:
    """(pivot, normal, kind): the fitted surface on the optical axis and its normal there,
    or the surface point below the inlier centroid when the axis grazes the surface."""
    hit = fit.hit(np.array([0.0, 0.0, 1.0]))
    if hit is not None and abs(hit[1][2]) >= cfg.axis_min_cos and hit[0][2] > 0:
        return hit[0], _toward_camera(hit[1], hit[0]), "axis"
    x_m, y_m = _inlier_centroid_xy(fit)
    point, normal = fit.point_normal(x_m, y_m)
    return point, _toward_camera(normal, point), "centroid"


def _inlier_centroid_xy(fit: QuadricFit) -> tuple[float, float]:
    keep = np.abs(fit.residuals) < 3.0 * max(float(np.std(fit.residuals)), 1e-12)
    xy = fit.field.design[keep][:, 1:3] if keep.any() else fit.field.design[:, 1:3]
    x, y = xy.mean(axis=0) * fit.field.scale_m
    return float(x), float(y)


def _assess(p, inlier, fit: QuadricFit, n, o, kind, r, thr, rms, n_roi, cfg) -> NormalEstimate:
    """Decide whether the fit can be trusted; valid=False with the failing check otherwise."""
    q = p[inlier]
    n_in = len(q)
    ratio = inlier_ratio(p, inlier, n, o, r)
    sigma_deg = math.degrees(fit.grad_sigma)
    checks = [
        (n_in >= cfg.min_points, f"too few inliers in the patch ({n_in} < {cfg.min_points})"),
        (ratio >= cfg.min_inlier_ratio, f"inlier ratio {ratio:.2f} < {cfg.min_inlier_ratio}"),
        (rms <= cfg.max_rms_ratio * thr, f"not a smooth surface: rms {rms * 1e3:.2f} mm"),
        (
            fit.kappa_max * cfg.min_radius_m <= 1.25,
            f"too curved: radius {1e3 / max(fit.kappa_max, 1e-9):.0f} mm",
        ),
        (sigma_deg <= cfg.max_normal_sigma_deg, f"normal too uncertain ({sigma_deg:.2f} deg)"),
    ]
    if n_in >= 3:
        n_pca, c_pca, _ = pca_plane(q)
        d = c_pca - o
        off = float(np.sqrt(max(d @ d - (d @ n) ** 2, 0.0)))
        disagree = math.degrees(math.acos(min(1.0, abs(float(n_pca @ n)))))
        checks += [
            # The normal at the pivot must be interpolated, not extrapolated: a plane fitted
            # beside the axis on a gently curved surface (R 0.5 m) was 2.4 deg off (measured).
            (off <= 0.5 * r, f"no data about the axis: inliers {off * 1e3:.1f} mm off to one side"),
            (disagree <= cfg.max_disagreement_deg, f"PCA and fit differ by {disagree:.1f} deg"),
        ]
    for ok, reason in checks:
        if not ok:
            return NormalEstimate.invalid(reason, n_roi, ratio)
    return NormalEstimate(n, o, ratio, rms, n_roi, True, "", kind)


def estimate_normal_from_realsense(
    raw: NDArray[np.integer],
    depth_scale: float,
    intrinsics: Intrinsics,
    config: PerceptionConfig | None = None,
) -> NormalEstimate:
    """:func:`estimate_normal` on a RealSense z16 frame: ``raw`` (H, W) uint16 and the depth
    sensor's ``depth_scale`` [m per unit] (``get_depth_scale()``, 1e-4 on a D405)."""
    if not isinstance(raw, np.ndarray) or not np.issubdtype(raw.dtype, np.unsignedinteger):
        raise PerceptionError("raw must be a numpy array of unsigned ints (z16 is uint16)")
    scale = float(depth_scale)
    if not (math.isfinite(scale) and scale > 0):
        raise PerceptionError(f"depth_scale must be a finite value > 0 m, got {depth_scale!r}")
    return estimate_normal(raw.astype(np.float32) * np.float32(scale), intrinsics, config)
