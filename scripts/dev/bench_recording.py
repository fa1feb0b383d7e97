"""Disk use and write cost per cycle of a bridge recording (docs/deploy.md).

A D405 frame (424x240, the model's noise on a tilted plane at 0.25 m, holes included) and a
typical cycle record, written N times with ``RecordingWriter``: bytes per cycle, the writer
thread's compress + write time, and the control loop's enqueue time.

    .venv/bin/python scripts/dev/bench_recording.py [--cycles 300]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from inspect_env.core.intrinsics import Intrinsics
from inspect_env.real.recording import RecordingWriter, depth_to_raw, read_recording
from inspect_env.sensing.depth_noise import NOISE_PRESETS, apply_depth_noise


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cycles", type=int, default=300)
    n = p.parse_args().cycles
    intr = Intrinsics.d405(424, 240)
    v, u = np.mgrid[0 : intr.height, 0 : intr.width]
    plane = (0.25 + 0.0004 * (u - intr.cx) + 0.0002 * (v - intr.cy)).astype(np.float32)
    rng = np.random.default_rng(0)
    frames = [depth_to_raw(apply_depth_noise(plane, intr, NOISE_PRESETS["d405"], rng), 1e-4)
              for _ in range(30)]  # fmt: skip
    record = {"cycle": 0, "rtde": {"q": [0.1] * 6, "tcp_pose_base": [0.2] * 6},
              "samples": [[0.0] * 8] * 8, "obs": {"normal_cam": [0.0, 0.0, 1.0]}}  # fmt: skip
    with tempfile.TemporaryDirectory() as d:
        w = RecordingWriter(Path(d) / "rec", {"camera": {}})
        t0 = time.perf_counter()
        for k in range(n):
            w.write({**record, "cycle": k}, frames[k % len(frames)])
            time.sleep(1 / 30)
        summary = w.close()
        wall = time.perf_counter() - t0
        t1 = time.perf_counter()
        meta = json.loads((Path(d) / "rec" / "meta.json").read_text())
        meta["camera"] = {"model": "D405", **intr.__dict__, "depth_scale": 1e-4}
        (Path(d) / "rec" / "meta.json").write_text(json.dumps(meta))
        rec = read_recording(Path(d) / "rec")
        read_s = time.perf_counter() - t1
    raw = intr.width * intr.height * 2
    print(f"{n} cycles of a {intr.width}x{intr.height} D405 frame at 30 Hz ({wall:.1f} s):")
    size = summary["bytes_per_cycle"]
    print(f"  {size} bytes per cycle ({size / raw:.0%} of the raw frame's {raw}), "
          f"{size * 30 * 3600 / 1e9:.2f} GB/h")  # fmt: skip
    print(f"  writer thread (compress + write): median {summary['write_ms_median']} ms, "
          f"p99 {summary['write_ms_p99']} ms per cycle")  # fmt: skip
    print(f"  control loop (enqueue, frame copy): median {summary['enqueue_ms_median']} ms, "
          f"p99 {summary['enqueue_ms_p99']} ms; dropped {summary['dropped']}")  # fmt: skip
    print(f"  read back: {len(rec)} cycles in {read_s:.2f} s")


if __name__ == "__main__":
    main()
