"""Coverage of a scan: which part of a mesh a camera path inspected in spec (pure functions).

A face of the mesh is **inspected in spec** by a scan when, at one or more of the scan's
camera poses, its centroid is

1. inside the image (projects within the stream's ``width x height``),
2. inside the depth range (planar z in the camera frame, as the D405 reports depth),
3. seen from its front (the ray from the camera reaches the side its normal points to),
4. not occluded (the ray from the camera centre to the centroid reaches this face first),
5. at an incidence angle under the limit, where incidence is the angle between the face's
   outward normal ``n`` and the reversed optical axis ``-z_cam``: the angle the controller
   drives to zero (``error_deg`` of the design), and the slant that stereo matching sees.

``coverage_in_spec`` is the area fraction of the eligible faces (by default all; usually the
camera-facing skin, ``camera_facing_faces``) inspected in spec; ``coverage_per_min`` divides it
by the scan's duration. The per-face best incidence (the smallest over the poses that passed
1-4) is kept for the picture (``coverage_picture``). Faces are judged at their centroids, so
the map's resolution is the mesh's: triangles should be smaller than the camera's footprint.

Default limit 30 deg: a rectified stereo pair matches a fronto-parallel surface best (constant
disparity across the matching window); a slant theta stretches the disparity gradient and the
surface footprint of each pixel by 1 / cos(theta) (1.15 at 30 deg, 1.41 at 45 deg, 2 at 60
deg), so depth error and lateral sampling degrade steadily with it; 30 deg keeps both within
about 15 % of head-on, a usual bound in inspection view planning. Change it per call.

Occlusion rays go through Open3D's ``RaycastingScene`` (a BVH; Open3D is already the
perception dependency). Only faces whose incidence would beat their best so far are cast, and
``CoverageSpec.pose_stride`` uses every N-th pose; both keep a 1000-pose scan of a 35k-face part
to seconds (figures: docs/coverage.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from inspect_env.core.constants import D405_IDEAL_RANGE_M
from inspect_env.core.errors import ConfigError
from inspect_env.core.intrinsics import Intrinsics
from inspect_env.core.task import TASK

F64 = NDArray[np.float64]
DEFAULT_INCIDENCE_LIMIT_DEG = 30.0
_HIT_TOLERANCE_M = 1e-5  # a hit this close to the centroid's distance counts as the face


@dataclass(frozen=True)
class CoverageSpec:
    """What counts as inspected: incidence limit [deg], depth range [m], pose subsampling."""

    incidence_limit_deg: float = DEFAULT_INCIDENCE_LIMIT_DEG
    depth_range_m: tuple[float, float] = D405_IDEAL_RANGE_M
    pose_stride: int = 1  # use every N-th pose (the duration still counts every pose)

    def __post_init__(self) -> None:
        if not 0.0 < float(self.incidence_limit_deg) <= 90.0:
            raise ConfigError(
                f"incidence_limit_deg must be in (0, 90], got {self.incidence_limit_deg}"
            )
        lo, hi = (float(v) for v in self.depth_range_m)
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo < hi):
            raise ConfigError(f"depth_range_m must be 0 <= near < far, got {self.depth_range_m}")
        stride = self.pose_stride
        if isinstance(stride, bool) or not isinstance(stride, int | np.integer) or stride < 1:
            raise ConfigError(f"pose_stride must be an int >= 1, got {stride!r}")


@dataclass(frozen=True)
class ScanCoverage:
    """Coverage of one scan. Per-face arrays have the mesh's face count ``F``."""

    best_incidence_deg: F64  # (F,) smallest incidence seen in view/range/unoccluded; NaN: never
    eligible: NDArray[np.bool_]  # (F,) faces that count (the denominator)
    face_area_m2: F64  # (F,)
    incidence_limit_deg: float
    duration_s: float  # poses x dt_s
    poses_used: int

    @property
    def in_spec(self) -> NDArray[np.bool_]:
        """Eligible faces inspected under the incidence limit."""
        with np.errstate(invalid="ignore"):
            return self.eligible & (self.best_incidence_deg <= self.incidence_limit_deg)

    @property
    def coverage_in_spec(self) -> float:
        """Area fraction of the eligible faces inspected in spec, in [0, 1]."""
        return self._fraction(self.in_spec)

    @property
    def coverage_seen(self) -> float:
        """Area fraction of the eligible faces seen at all (any incidence), in [0, 1]."""
        return self._fraction(self.eligible & np.isfinite(self.best_incidence_deg))

    @property
    def inspected_area_m2(self) -> float:
        return float(self.face_area_m2[self.in_spec].sum())

    @property
    def coverage_per_min(self) -> float:
        """``coverage_in_spec`` per minute of scan [1/min]."""
        return self.coverage_in_spec / (self.duration_s / 60.0) if self.duration_s > 0 else 0.0

    def summary(self) -> dict[str, float | int]:
        """The scalars a results file records."""
        return {
            "coverage_in_spec": self.coverage_in_spec,
            "coverage_seen": self.coverage_seen,
            "coverage_per_min": self.coverage_per_min,
            "inspected_area_m2": self.inspected_area_m2,
            "eligible_area_m2": float(self.face_area_m2[self.eligible].sum()),
            "incidence_limit_deg": self.incidence_limit_deg,
            "duration_s": self.duration_s,
            "poses_used": self.poses_used,
        }

    def _fraction(self, mask: NDArray[np.bool_]) -> float:
        total = float(self.face_area_m2[self.eligible].sum())
        return float(self.face_area_m2[mask].sum()) / total if total > 0 else 0.0


def check_mesh(vertices: F64, faces: NDArray[np.integer]) -> tuple[F64, NDArray[np.int64]]:
    """``vertices`` (V, 3) finite floats, ``faces`` (F, 3) indices into them; else ConfigError."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ConfigError(f"vertices must have shape (V, 3) with V >= 1, got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ConfigError("vertices contain NaN or inf")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or not np.issubdtype(f.dtype, np.integer):
        raise ConfigError(f"faces must be integer indices of shape (F, 3), got {f.shape} {f.dtype}")
    if f.min() < 0 or f.max() >= len(v):
        raise ConfigError(f"faces index vertices outside 0..{len(v) - 1}")
    return v, f.astype(np.int64)


def face_geometry(vertices: F64, faces: NDArray[np.integer]) -> tuple[F64, F64, F64]:
    """Centroids (F, 3) [m], unit normals (F, 3) from the winding, areas (F,) [m^2]."""
    v, f = check_mesh(vertices, faces)
    tri = v[f]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    normals = np.divide(cross, norm[:, None], out=np.zeros_like(cross), where=norm[:, None] > 0)
    return tri.mean(axis=1), normals, 0.5 * norm


def subdivide(
    vertices: F64, faces: NDArray[np.integer], max_edge_m: float
) -> tuple[F64, NDArray[np.int64], NDArray[np.int64]]:
    """Split faces 1 -> 4 at their edge midpoints until no edge exceeds ``max_edge_m`` [m].

    Coverage judges a face at its centroid; a coarse CAD export (large flat facets) gets a
    finer map this way. Children keep their parent's winding. Returns the new vertices, faces
    and, per new face, the index of the original face it came from. Split faces do not share
    their new midpoints with unsplit neighbours (T-junctions): harmless for coverage and the
    picture, not a mesh to simulate with.
    """
    v, f = check_mesh(vertices, faces)
    if not (math.isfinite(max_edge_m) and max_edge_m > 0):
        raise ConfigError(f"max_edge_m must be > 0 m, got {max_edge_m}")
    parent = np.arange(len(f))
    while True:
        tri = v[f]
        longest = np.linalg.norm(tri - np.roll(tri, -1, axis=1), axis=2).max(axis=1)
        split = longest > max_edge_m
        if not split.any():
            return v, f, parent
        a, b, c = (f[split, k] for k in range(3))
        mid = (tri[split] + np.roll(tri[split], -1, axis=1)) / 2  # ab, bc, ca
        base = len(v) + 3 * np.arange(split.sum())
        ab, bc, ca = base, base + 1, base + 2
        children = np.stack(
            [np.stack(t, -1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))], 1
        ).reshape(-1, 3)
        v = np.concatenate([v, mid.reshape(-1, 3)])
        f = np.concatenate([f[~split], children])
        parent = np.concatenate([parent[~split], np.repeat(parent[split], 4)])


class MeshRaycaster:
    """First hits of rays on a triangle mesh (Open3D ``RaycastingScene``, built once)."""

    def __init__(self, vertices: F64, faces: NDArray[np.integer]) -> None:
        import open3d as o3d  # the perception dependency; imported here to keep import light

        v, f = check_mesh(vertices, faces)
        self._o3d = o3d
        self._scene = o3d.t.geometry.RaycastingScene()
        # from_numpy shares memory: keep the arrays alive as long as the scene.
        self._v32, self._f32 = v.astype(np.float32), f.astype(np.uint32)
        self._scene.add_triangles(
            o3d.core.Tensor.from_numpy(self._v32), o3d.core.Tensor.from_numpy(self._f32)
        )

    def first_hit(self, origins: F64, directions: F64) -> tuple[F64, NDArray[np.int64]]:
        """Distance along each unit ``direction`` [m] (inf: none) and the face hit (-1: none)."""
        rays = np.concatenate([origins, directions], axis=1).astype(np.float32)
        out = self._scene.cast_rays(self._o3d.core.Tensor.from_numpy(rays))
        t = out["t_hit"].numpy().astype(np.float64)
        ids = out["primitive_ids"].numpy().astype(np.int64)
        ids[~np.isfinite(t)] = -1
        return t, ids


# The lowest a face's outward normal may point and still be inspected: 30 deg below the
# horizon, the same rule the start sampler applies (``part_start.FACING_MIN_Z`` is this).
FACING_MIN_UP = -math.sin(math.radians(30.0))


def camera_facing_faces(
    vertices: F64,
    faces: NDArray[np.integer],
    up: tuple[float, float, float] = (0.0, 0.0, 1.0),
    clearance_m: float = TASK.standoff_m,
) -> NDArray[np.bool_]:
    """Faces a camera can be aligned on, by the rules the start sampler draws starts with: the
    outward normal no lower than 30 deg below the horizon (``FACING_MIN_UP`` along ``up``), and
    nothing of the part along that normal within ``clearance_m`` (the task's standoff: where
    the aligned camera stands), so an underside, a face under an overhang and the inside of
    a pocket narrower than the standoff drop out, and a vertical wall the sampler starts on
    counts."""
    if not (math.isfinite(clearance_m) and clearance_m > 0):
        raise ConfigError(f"clearance_m must be > 0 m, got {clearance_m}")
    centroids, normals, _ = face_geometry(vertices, faces)
    up_dir = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    facing = normals @ up_dir >= FACING_MIN_UP
    idx = np.flatnonzero(facing)
    t, hit = MeshRaycaster(vertices, faces).first_hit(
        centroids[idx] + 1e-6 * normals[idx], normals[idx]
    )
    facing[idx[(hit >= 0) & (t <= clearance_m)]] = False
    return facing


def scan_coverage(
    vertices_world_m: F64,
    faces: NDArray[np.integer],
    T_world_cam: F64,
    intrinsics: Intrinsics,
    dt_s: float,
    spec: CoverageSpec = CoverageSpec(),
    eligible: NDArray[np.bool_] | None = None,
) -> ScanCoverage:
    """Coverage of a scan by camera poses ``T_world_cam`` (K, 4, 4), one per ``dt_s`` [s].

    Poses are the depth optical frame (x right, y down, z forward) in the mesh's world frame.
    ``eligible`` (F,) bool selects the faces that count (default: all).
    """
    centroids, normals, areas = face_geometry(vertices_world_m, faces)
    mask = _eligible_mask(eligible, len(areas))
    poses = _check_poses(T_world_cam)
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ConfigError(f"dt_s must be > 0 s, got {dt_s}")
    # Work on the eligible faces only, and compare cosines: a face is tested further only
    # where this pose's incidence beats its best so far (cos_inc > best_cos).
    faces_e = np.flatnonzero(mask)
    centroids_e, normals_e = centroids[faces_e], normals[faces_e]
    best_cos = np.full(len(faces_e), -np.inf)
    caster = MeshRaycaster(vertices_world_m, faces)
    used = poses[:: spec.pose_stride]
    for T in used:
        sel, cos_inc = _candidates(T, centroids_e, normals_e, intrinsics, spec, best_cos)
        if len(sel):
            visible = _unoccluded(caster, T[:3, 3], centroids_e[sel], faces_e[sel])
            best_cos[sel[visible]] = cos_inc[visible]
    best = np.full(len(areas), np.nan)
    seen = np.isfinite(best_cos)
    best[faces_e[seen]] = np.degrees(np.arccos(np.clip(best_cos[seen], -1.0, 1.0)))
    return ScanCoverage(
        best, mask, areas, float(spec.incidence_limit_deg), len(poses) * float(dt_s), len(used)
    )


def _candidates(T, centroids, normals, K: Intrinsics, spec: CoverageSpec, best_cos):
    """Faces whose incidence beats their best, facing the camera, in range and in view:
    their indices and the cosines of their incidence (cheapest tests first)."""
    R, c = T[:3, :3], T[:3, 3]
    cos_inc = normals @ -R[:, 2]
    idx = np.flatnonzero(cos_inc > best_cos)
    to_cam = c - centroids[idx]
    front = np.einsum("ij,ij->i", normals[idx], to_cam) > 0.0  # its front faces the camera
    idx, to_cam = idx[front], to_cam[front]
    p_cam = -to_cam @ R  # R^T (p - c) for every row
    z = p_cam[:, 2]
    near, far = spec.depth_range_m
    ok = (z >= near) & (z <= far)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K.fx * p_cam[:, 0] / z + K.cx
        v = K.fy * p_cam[:, 1] / z + K.cy
    ok &= (u >= -0.5) & (u <= K.width - 0.5) & (v >= -0.5) & (v <= K.height - 0.5)
    idx = idx[ok]
    return idx, cos_inc[idx]


def _unoccluded(caster: MeshRaycaster, c: F64, targets: F64, idx: NDArray[np.int64]):
    """Whether the ray from ``c`` to each target centroid reaches its own face first."""
    d = targets - c
    dist = np.linalg.norm(d, axis=1)
    t, hit = caster.first_hit(np.broadcast_to(c, d.shape), d / dist[:, None])
    return (hit == idx) | (t >= dist - _HIT_TOLERANCE_M - 1e-6 * dist)


def _eligible_mask(eligible: NDArray[np.bool_] | None, n_faces: int) -> NDArray[np.bool_]:
    if eligible is None:
        return np.ones(n_faces, dtype=bool)
    mask = np.asarray(eligible)
    if mask.shape != (n_faces,) or mask.dtype != np.bool_:
        raise ConfigError(f"eligible must be a bool array of shape ({n_faces},), got {mask.shape}")
    return mask.copy()


def _check_poses(T_world_cam: F64) -> F64:
    poses = np.asarray(T_world_cam, dtype=np.float64)
    if poses.ndim == 2:
        poses = poses[None]
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) == 0:
        raise ConfigError(f"T_world_cam must have shape (K, 4, 4), got {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise ConfigError("T_world_cam contains NaN or inf")
    R = poses[:, :3, :3]
    if np.abs(np.einsum("kji,kjl->kil", R, R) - np.eye(3)).max() > 1e-6:
        raise ConfigError("T_world_cam rotations are not orthonormal")
    return poses


# --- the picture -------------------------------------------------------------------------

PICTURE_VIEW_DEG = (35.0, -60.0)  # elevation, azimuth of the fixed oblique view
UNSEEN_RGB = (0.62, 0.62, 0.62)  # faces never seen in view, in range and unoccluded
INELIGIBLE_RGB = (0.85, 0.85, 0.85)


def coverage_picture(
    vertices_world_m: F64,
    faces: NDArray[np.integer],
    scans: ScanCoverage | dict[str, ScanCoverage],
    path: str | Path,
    title: str | None = None,
    view_deg: tuple[float, float] = PICTURE_VIEW_DEG,
) -> Path:
    """A PNG of the part coloured by each face's best incidence [deg], one panel per scan.

    ``scans`` is one ``ScanCoverage`` or ``{label: ScanCoverage}`` (two policies side by
    side). Every panel shares the fixed oblique view (``view_deg``: elevation, azimuth of an
    orthographic view) and the colour scale 0-90 deg with the limit marked on the colourbar,
    so two scans compare by looking. Grey: never seen; light grey: not eligible; faces turned
    away from the viewer are drawn dark. Returns the path written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    panels = scans if isinstance(scans, dict) else {"": scans}
    v, f = check_mesh(vertices_world_m, faces)
    xy, order, shade, toward = _oblique(v, f, view_deg)
    cmap, norm = plt.get_cmap("viridis_r"), matplotlib.colors.Normalize(0.0, 90.0)
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels) + 0.8, 4.4), squeeze=False)
    for ax, (label, scan) in zip(axes[0], panels.items(), strict=True):
        if len(scan.best_incidence_deg) != len(f):
            raise ConfigError(
                f"scan {label!r} has {len(scan.best_incidence_deg)} faces, mesh {len(f)}"
            )
        rgb = _face_colours(scan, cmap, norm) * shade[:, None]
        rgb[~toward] = 0.25
        ax.add_collection(
            PolyCollection(xy[order], facecolors=rgb[order], edgecolors=rgb[order], linewidths=0.2)
        )
        ax.set_xlim(xy[..., 0].min(), xy[..., 0].max())
        ax.set_ylim(xy[..., 1].min(), xy[..., 1].max())
        ax.set_aspect("equal")
        ax.set_axis_off()
        ax.set_title(f"{label}\nin spec {100 * scan.coverage_in_spec:.1f} %".strip(), fontsize=10)
    limit = next(iter(panels.values())).incidence_limit_deg
    bar = fig.colorbar(plt.cm.ScalarMappable(norm, cmap), ax=axes[0].tolist(), shrink=0.8)
    bar.set_label(f"best incidence [deg] (red: limit {limit:g})")
    bar.ax.axhline(limit, color="red", linewidth=2)
    fig.text(0.01, 0.02, "grey: never seen (in view, in range, unoccluded); light grey: not "
             "eligible; dark: back faces", fontsize=8)  # fmt: skip
    if title:
        fig.suptitle(title, fontsize=11)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def _face_colours(scan: ScanCoverage, cmap, norm) -> F64:
    seen = np.isfinite(scan.best_incidence_deg)
    rgb = np.tile(np.array(UNSEEN_RGB), (len(seen), 1))
    rgb[seen] = cmap(norm(scan.best_incidence_deg[seen]))[:, :3]
    rgb[~scan.eligible] = INELIGIBLE_RGB
    return rgb


def _oblique(v: F64, f: NDArray[np.int64], view_deg: tuple[float, float]):
    """Orthographic screen coordinates (F, 3, 2), far-to-near order, Lambert shade, front."""
    el, az = (math.radians(a) for a in view_deg)
    toward_viewer = np.array(
        [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
    )
    right = np.array([-math.sin(az), math.cos(az), 0.0])
    up = np.cross(toward_viewer, right)
    tri = v[f]
    xy = np.stack([tri @ right, tri @ up], axis=-1)
    _, normals, _ = face_geometry(v, f)
    facing = normals @ toward_viewer
    order = np.argsort(tri.mean(axis=1) @ toward_viewer)  # painter's algorithm: far first
    return xy, order, 0.55 + 0.45 * np.abs(facing), facing > 0
