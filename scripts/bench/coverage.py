"""Time ``scan_coverage`` on a shipped part and draw two scans' coverage maps side by side.

Two synthetic scans of ``models/parts/PART`` (default the 35k-triangle weld plate), 1000
poses each at 30 Hz, aimed at the top of the part's bounding box: A, a raster ("lawnmower")
path of 4 lanes looking straight down from 0.15 m; B, one lane down the middle from 0.12 m
with the camera pitched 20 deg (a narrower footprint, and curved areas past the limit).
Prints the time of each at pose strides 1, 5 and 10 and the coverage they give, and writes
the picture to OUT (default docs/coverage_map.png).
Usage: python scripts/bench/coverage.py [PART] [OUT]
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

from inspect_env.core.frames import make_T, rotvec_to_matrix
from inspect_env.core.intrinsics import Intrinsics
from inspect_env.models import generate_parts
from inspect_env.scene.coverage import (
    CoverageSpec,
    camera_facing_faces,
    coverage_picture,
    scan_coverage,
)

N_POSES, DT_S = 1000, 1.0 / 30.0
R_LOOK_DOWN = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])


def raster(vertices: np.ndarray, standoff_m: float, pitch_deg: float, lanes: int) -> np.ndarray:
    """N_POSES camera poses aimed at the part's top along ``lanes`` passes along x."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    s = np.linspace(0.0, lanes, N_POSES, endpoint=False)
    lane, along = np.floor(s), s % 1.0
    x = lo[0] + (hi[0] - lo[0]) * np.where(lane % 2 == 0, along, 1.0 - along)
    y = lo[1] + (hi[1] - lo[1]) * (lane + 0.5) / lanes
    R = rotvec_to_matrix([math.radians(pitch_deg), 0.0, 0.0]) @ R_LOOK_DOWN
    back = -R[:, 2] * standoff_m  # the camera sits back along its axis from the aim point
    return np.stack([make_T(R, [xi + back[0], yi + back[1], hi[2] + back[2]])
                     for xi, yi in zip(x, y, strict=True)])  # fmt: skip


def main() -> None:
    name = sys.argv[1] if len(sys.argv) > 1 else "weld_plate.ply"
    out = Path(sys.argv[2]) if len(sys.argv) > 2 else Path("docs/coverage_map.png")
    part = next(p for p in generate_parts.PARTS if p.filename == name)
    vertices, faces = part.build()
    K = Intrinsics.d405(424, 240)
    t0 = time.perf_counter()
    eligible = camera_facing_faces(vertices, faces)
    print(f"{name}: {len(faces)} faces, camera_facing_faces {time.perf_counter() - t0:.2f} s")
    scans = {
        "A: 4 lanes, 0.15 m, head-on": raster(vertices, 0.15, 0.0, 4),
        "B: 1 lane, 0.12 m, pitched 20 deg": raster(vertices, 0.12, 20.0, 1),
    }
    results = {}
    for label, poses in scans.items():
        for stride in (1, 5, 10):
            t0 = time.perf_counter()
            cov = scan_coverage(vertices, faces, poses, K, DT_S, CoverageSpec(pose_stride=stride),
                                eligible)  # fmt: skip
            dt = time.perf_counter() - t0
            print(f"  {label:34s} stride {stride:2d}: {dt:6.2f} s, in spec "
                  f"{cov.coverage_in_spec:.3f}, seen {cov.coverage_seen:.3f}, "
                  f"{cov.coverage_per_min:.3f} /min")  # fmt: skip
            results.setdefault(label, cov)
    t0 = time.perf_counter()
    coverage_picture(vertices, faces, results, out, title=f"{name}: two synthetic scans")
    print(f"wrote {out} in {time.perf_counter() - t0:.2f} s")


if __name__ == "__main__":
    main()
