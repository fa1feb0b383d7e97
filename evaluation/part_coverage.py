"""Coverage of a scan over a part, per episode and per scenario (``inspect_env.scene.coverage``).

Per episode (``part-scan``, a scenario with ``coverage_incidence_deg``): the recorded true
camera poses (``EpisodeTrace.pose_world_cam``) are taken into the part's frame
(``T_world_part`` of the reset), and the part's faces judged as ``scene.coverage`` does: in the
D405's full frame, within its depth range, front-facing, unoccluded, at an incidence under the
limit (30 deg by default: stereo matching and lateral sampling within about 15 % of head-on,
see ``scene.coverage``). The eligible faces are the camera-facing skin
(``camera_facing_faces`` with the world's up in the part's frame: the start sampler's facing
rule, clear along the normal for the standoff), faces split to 1 cm edges
first (``subdivide``: a coarse CAD facet would count whole or not at all). The record gains
``coverage_in_spec`` (area fraction), ``coverage_seen`` and ``coverage_per_min``.

Per scenario: ``coverage.png`` in its folder, the part coloured by the best incidence each face
got over all the run's episodes on it (one panel per part), from the same poses.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from inspect_env.core.frames import invert_T, make_T, quat_to_matrix
from inspect_env.core.intrinsics import Intrinsics
from inspect_env.scene.coverage import (
    CoverageSpec,
    ScanCoverage,
    camera_facing_faces,
    coverage_picture,
    scan_coverage,
    subdivide,
)
from inspect_env.scene.part import Part, load_part

F = NDArray[np.float64]


COVERAGE_EDGE_M = 0.01  # faces are split to this edge length for the map (a 1 cm resolution)


@lru_cache(maxsize=8)
def _part(path: str, units: str, scale: float, normals: str) -> Part:
    return load_part(path, units, scale, normals)


@lru_cache(maxsize=8)
def _mesh(part: Part) -> tuple[F, NDArray[np.int64]]:
    """The part's mesh for coverage: coarse faces split to ``COVERAGE_EDGE_M`` (coverage judges
    a face whole, at its centroid)."""
    v, f, _ = subdivide(part.vertices, part.faces, COVERAGE_EDGE_M)
    return v, f


def part_of(record: dict[str, Any]) -> Part:
    """The part of a results.json ``part`` entry (loaded once per process)."""
    return _part(record["path"], record["units"], float(record["scale"]), record["normals"])


def _T_world_part(pose: dict[str, Any]) -> F:
    return make_T(quat_to_matrix(pose["q_wxyz"]), pose["p_m"])


def poses_in_part(pose_world_cam: F, T_world_part: F) -> F:
    """Camera poses (K, 4, 4) in the part's frame from rows (K, 7) of p [m] and q (w, x, y, z)."""
    T_part_world = invert_T(T_world_part)
    rows = np.asarray(pose_world_cam, dtype=float)
    rows = rows[np.isfinite(rows).all(axis=1)]
    return np.stack([T_part_world @ make_T(quat_to_matrix(r[3:]), r[:3]) for r in rows])


def episode_scan(
    part: Part, T_world_part: F, pose_world_cam: F, intrinsics: Intrinsics, dt_s: float,
    incidence_deg: float,
) -> ScanCoverage:  # fmt: skip
    """The coverage of one episode's camera path over ``part`` (module docstring)."""
    v, f = _mesh(part)
    up_part = T_world_part[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    eligible = camera_facing_faces(v, f, up=tuple(up_part))
    poses = poses_in_part(pose_world_cam, T_world_part)
    spec = CoverageSpec(incidence_limit_deg=incidence_deg)
    return scan_coverage(v, f, poses, intrinsics, dt_s, spec, eligible)


def episode_coverage(
    trace: Any, first_info: dict[str, Any], intrinsics: Intrinsics, dt_s: float,
    incidence_deg: float,
) -> dict[str, float]:  # fmt: skip
    """The record's coverage entries of one part episode."""
    part = part_of(first_info["part"])
    scan = episode_scan(
        part, _T_world_part(first_info["T_world_part"]), trace.pose_world_cam, intrinsics, dt_s,
        incidence_deg,
    )  # fmt: skip
    return {
        "coverage_in_spec": scan.coverage_in_spec,
        "coverage_seen": scan.coverage_seen,
        "coverage_per_min": scan.coverage_per_min,
        "coverage_incidence_limit_deg": float(incidence_deg),
    }


def scenario_picture(
    folder: Path, records: list[dict], traces: list[Any], intrinsics: Intrinsics, dt_s: float,
    incidence_deg: float,
) -> list[Path]:  # fmt: skip
    """``folder/coverage.png`` (``coverage_<part>.png`` each when the run drew several parts):
    the part coloured by the best incidence over its episodes; [] when none ran on a part."""
    by_part: dict[str, list[ScanCoverage]] = {}
    parts: dict[str, Part] = {}
    for rec, trace in zip(records, traces, strict=True):
        if "part" not in rec or len(trace.pose_world_cam) == 0:
            continue
        part = part_of(rec["part"])
        key = Path(part.path).name
        parts[key] = part
        by_part.setdefault(key, []).append(
            episode_scan(
                part,
                _T_world_part(rec["T_world_part"]),
                trace.pose_world_cam,
                intrinsics,
                dt_s,
                incidence_deg,
            )  # fmt: skip
        )
    if not by_part:
        return []
    panels = {}
    for key, scans in by_part.items():
        best = np.fmin.reduce([s.best_incidence_deg for s in scans])
        eligible = np.logical_or.reduce([s.eligible for s in scans])
        panels[f"{key}: {len(scans)} scans"] = ScanCoverage(
            best, eligible, scans[0].face_area_m2, float(incidence_deg),
            sum(s.duration_s for s in scans), sum(s.poses_used for s in scans),
        )  # fmt: skip
    first = _mesh(parts[next(iter(by_part))])
    if len(panels) > 1:  # one picture per part: their meshes differ
        paths = [
            coverage_picture(
                *_mesh(parts[k]), {label: scan}, folder / f"coverage_{Path(k).stem}.png"
            )  # fmt: skip
            for (k, (label, scan)) in zip(by_part, panels.items(), strict=True)
        ]
        return paths
    ((label, scan),) = panels.items()
    title = f"best incidence per face (in spec: <= {incidence_deg:g} deg)"
    return [coverage_picture(*first, {label: scan}, folder / "coverage.png", title=title)]
