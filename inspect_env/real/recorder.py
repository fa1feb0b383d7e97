"""What ``bridge --record DIR`` adds to a run: the recorder of each cycle and the RTDE sampler.

The format, the writer and the reader are in ``inspect_env.real.recording``.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from inspect_env.real.recording import RecordingError, RecordingWriter, depth_to_raw


class StateSampler:
    """Polls ``arm.sample()`` (controller stamp, TCP twist in base) every ``period_s`` in a
    daemon thread, keeping each new controller stamp once; :meth:`drain` hands over the rows
    ``[mono_s, stamp_s, vx, vy, vz, wx, wy, wz]`` gathered since the last call. Denser than the
    cycles: what ``inspect-env calibrate servo`` fits the response to."""

    def __init__(self, arm: Any, period_s: float = 0.004) -> None:
        self.arm, self.period_s = arm, period_s
        self._rows: list[list[float]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._work, name="rtde-sampler", daemon=True)
        self._thread.start()

    def _work(self) -> None:
        last = None
        while not self._stop.wait(self.period_s):
            got = self.arm.sample()
            if got is None or got[0] == last:
                continue
            last = got[0]
            row = [round(time.monotonic(), 6), float(got[0]), *(round(float(v), 7) for v in got[1])]
            with self._lock:
                self._rows.append(row)

    def drain(self) -> list[list[float]]:
        with self._lock:
            rows, self._rows = self._rows, []
        return rows

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)


def _vec(x: Any) -> list[float]:
    return [round(float(v), 7) for v in np.asarray(x, dtype=float).reshape(-1)]


class BridgeRecorder:
    """What ``--record DIR`` adds to a bridge run: one record per cycle (module docstring)
    from the env's last observation and the cycle's log record, and the dense RTDE samples."""

    def __init__(self, directory: str | Path, env: Any, meta: dict[str, Any]) -> None:
        cam, intr = env.camera, env.camera.intrinsics
        self.intrinsics = {
            "fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy,
            "width": intr.width, "height": intr.height,
        }  # fmt: skip
        self.depth_scale = float(cam.depth_scale)
        camera = {"model": cam.model, **self.intrinsics, "depth_scale": self.depth_scale}
        full = {"camera": camera, "arm": {"model": env.arm.model}, "fps": cam.fps, **meta}
        self.writer = RecordingWriter(directory, full)
        self.sampler = StateSampler(env.arm) if env.arm.sample() is not None else None

    def cycle(self, log_record: dict[str, Any], obs: dict[str, Any], env: Any) -> None:
        """Record the cycle whose log record is ``log_record``, run on observation ``obs``."""
        frame, r = env.frame, env.reading
        if frame is None or r is None:
            return
        raw = frame.depth_raw
        if raw is None:
            raw = depth_to_raw(frame.depth_m, self.depth_scale)
        record = {
            **{k: log_record[k] for k in ("cycle", "t_s", "mono_s", "gap_s") if k in log_record},
            "frame": {"stamp_s": round(frame.stamp_s, 6)},
            "intrinsics": self.intrinsics,
            "rtde": {
                "stamp_s": r.stamp_s,
                "tcp_pose_base": _vec(r.tcp_pose_base),
                "tcp_twist_base": _vec(r.tcp_twist_base),
                "q": _vec(r.q),
                "safety_mode": r.safety_mode,
                "program_running": r.program_running,
                "link_ok": r.link_ok,
                "data_age_s": round(r.data_age_s, 5),
                "read_s": round(env.read_s, 6),
            },
            "samples": self.sampler.drain() if self.sampler is not None else [],
            "obs": {k: _vec(v) for k, v in obs.items() if np.size(v) <= 64},
            "command": {
                "commanded_twist_cam": log_record.get("commanded_twist_cam"),
                "sent": log_record.get("sent"),
            },
            "safety": log_record.get("safety"),
            "truth": log_record.get("truth", {}),
        }
        self.writer.write(record, raw)
        if self.writer.error:
            raise RecordingError(self.writer.error)

    def close(self, end: dict[str, Any]) -> dict[str, Any]:
        if self.sampler is not None:
            self.sampler.close()
        return self.writer.close(end)
