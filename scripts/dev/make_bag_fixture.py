"""Make tests/data/flat_target_ros1.bag: a ROS1 RealSense .bag of synthetic depth frames, for
the test that ``inspect-env calibrate depth FILE.bag`` reads such a file.

librealsense >= 2.56 records only ROS2 .db3 (tests/test_calibrate_depth.py records one of
those itself); a ROS1 .bag needs a pyrealsense2 before 2.56, so this runs once, in a venv of
its own, and the file is committed (64 x 36 px, 20 frames, about 70 kB)::

    python3 -m venv /tmp/rs255 && /tmp/rs255/bin/pip install "pyrealsense2<2.56" numpy
    /tmp/rs255/bin/python scripts/dev/make_bag_fixture.py tests/data/flat_target_ros1.bag

Frames: a fronto-parallel plane at 0.20 m and at 0.30 m (10 frames each), depth unit 0.1 mm,
Gaussian noise of 0.3 mm and 0.6 mm, 1 % holes; the D405's intrinsics at 64 x 36 (fx = fy =
426.6 * 64 / 848 px, the centre as principal point). It prints the SHA-256 of the frames array
(C order, uint16), which the test checks the loaded frames against.
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))
from realsense_recording import recorder_suffix, write_realsense_recording  # noqa: E402

W, H, SCALE_M = 64, 36, 1e-4
FX = 426.6 * W / 848


def frames(rng: np.random.Generator) -> np.ndarray:
    stages = []
    for z_m, sigma_m in ((0.20, 0.0003), (0.30, 0.0006)):
        z = z_m + rng.normal(0.0, sigma_m, (10, H, W))
        raw = np.round(z / SCALE_M).astype(np.uint16)
        raw[rng.random(raw.shape) < 0.01] = 0
        stages.append(raw)
    return np.concatenate(stages)


def main() -> int:
    out = Path(sys.argv[1])
    if recorder_suffix() != ".bag":
        print("this pyrealsense2 records .db3 only: use one before 2.56", file=sys.stderr)
        return 2
    depth = frames(np.random.default_rng(25))
    write_realsense_recording(out, depth, SCALE_M, FX, FX, W / 2, H / 2)
    print(f"{out}: {out.stat().st_size} bytes, {len(depth)} frames {W}x{H}, frames sha256 "
          f"{hashlib.sha256(np.ascontiguousarray(depth).tobytes()).hexdigest()}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
