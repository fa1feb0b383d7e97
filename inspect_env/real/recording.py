"""Recordings of bridge runs (``inspect-env bridge --record DIR``): format, writer and reader.

A recording is a directory:

- ``meta.json`` (written once, before the first cycle, atomically: temporary file + rename):
  ``format`` (``"inspect-env-recording"``), ``version`` (1), ``camera`` (``model``, ``width``,
  ``height``, ``fx``, ``fy``, ``cx``, ``cy`` [px], ``depth_scale`` [m per depth unit]), ``arm``
  (``model``), ``fps``, ``accel`` (the speedL acceleration [m/s^2]), ``limits`` (the
  supervisor's), ``policy``, ``scene`` (twin camera: scenario and seed), ``started_utc``.
- ``cycles.rec``: one record per control cycle, appended as the run goes (a streaming format:
  nothing is rewritten). A record is ``b"IEC1"`` | payload length (uint32 LE) | CRC-32 of the
  payload (uint32 LE) | payload, the payload being zlib (level 1) of: JSON length (uint32 LE) |
  the JSON text (UTF-8) | the raw depth frame (``height x width`` uint16 LE, row-major,
  ``depth_scale`` metres per unit, 0 = no data: as the D405 gives it).
- ``end.json`` (atomically, when the run ends normally): ``cycles`` written, ``dropped``
  (cycles not written because the disk fell behind), write cost and size figures.

The JSON of a cycle (written by ``recorder.BridgeRecorder``): ``cycle``, ``t_s`` (since the
start), ``mono_s`` (``time.monotonic``), ``frame`` (``stamp_s`` capture time, monotonic),
``intrinsics`` (as in ``meta.json``), ``rtde`` (the arm read after the frame: ``stamp_s``
controller clock, ``tcp_pose_base`` [m, rad], ``tcp_twist_base`` [m/s, rad/s], ``q`` [rad],
``safety_mode``, ``program_running``, ``link_ok``, ``data_age_s``, ``read_s`` monotonic),
``samples`` (the RTDE state polled between cycles: rows ``[mono_s, stamp_s, vx, vy, vz, wx, wy,
wz]``, the TCP twist in base), ``obs`` (the policy's observation, every key as a list),
``command`` (``commanded_twist_cam``, ``sent``: kind, ``twist_cam``, ``twist_base``, ``t_s``
monotonic time of the speedL call), ``safety`` (the supervisor's state, reasons, message),
``truth`` (twin camera only).

Why this survives a crash or ``kill -9``: every record is one ``write`` to a file opened
unbuffered in append mode, so what the process handed to the kernel stays even if the
process dies; a record cut short (the process died during its write, or a power loss lost
its tail) fails its length or CRC check and the reader stops before it: a cut recording reads
back to its last complete cycle. Records are compressed and written by a thread of their own
(zlib releases the GIL), so the control loop only copies the frame into a queue; the file is
``fsync``-ed about once a second.
"""

from __future__ import annotations

import json
import os
import queue
import struct
import threading
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from inspect_env.core.errors import InspectEnvError

FORMAT, VERSION = "inspect-env-recording", 1
MAGIC = b"IEC1"
_HEAD = struct.Struct("<4sII")  # magic, payload length, CRC-32 of the payload
_U32 = struct.Struct("<I")
META, STREAM, END = "meta.json", "cycles.rec", "end.json"
MAX_PAYLOAD = 64 << 20  # a larger length field is a corrupt record


class RecordingError(InspectEnvError):
    """A recording that cannot be written or read (missing, empty, cut before its first
    cycle, another format, another camera or arm than expected)."""


def write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` as JSON to ``path`` through a temporary file and a rename (all or
    nothing, also for a reader that looks while it is written)."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=1, default=str))
    os.replace(tmp, path)


def depth_to_raw(depth_m: NDArray[np.floating], depth_scale: float) -> NDArray[np.uint16]:
    """Metric depth [m] (0 / NaN = no data) as the camera's uint16 units of ``depth_scale``."""
    units = np.rint(np.nan_to_num(depth_m, nan=0.0, posinf=0.0) / depth_scale)
    return np.clip(units, 0, 65535).astype(np.uint16)


def encode_record(record: dict[str, Any], depth_raw: NDArray[np.uint16]) -> bytes:
    """One framed record (module docstring) of ``record`` (JSON-able) and the raw frame."""
    text = json.dumps(record, default=_jsonable).encode()
    planes = np.ascontiguousarray(depth_raw, "<u2").view(np.uint8).reshape(-1, 2).T
    body = b"".join((_U32.pack(len(text)), text, np.ascontiguousarray(planes).data))
    payload = zlib.compress(body, 1)
    return _HEAD.pack(MAGIC, len(payload), zlib.crc32(payload)) + payload


def _jsonable(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return str(x)


@dataclass
class WriteStats:
    """What writing cost: bytes on disk, seconds spent compressing and writing per cycle
    (in the writer thread) and queueing it (in the control loop)."""

    cycles: int = 0
    dropped: int = 0
    bytes: int = 0
    write_s: list[float] = field(default_factory=list)
    enqueue_s: list[float] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        def q(xs: list[float], p: float) -> float:
            return round(float(np.percentile(xs, p)) * 1e3, 3) if xs else float("nan")

        return {
            "cycles": self.cycles,
            "dropped": self.dropped,
            "bytes": self.bytes,
            "bytes_per_cycle": round(self.bytes / max(self.cycles, 1)),
            "write_ms_median": q(self.write_s, 50),
            "write_ms_p99": q(self.write_s, 99),
            "enqueue_ms_median": q(self.enqueue_s, 50),
            "enqueue_ms_p99": q(self.enqueue_s, 99),
        }


class RecordingWriter:
    """Appends cycles to a recording directory from a writer thread (module docstring).

    ``queue_cycles``: cycles that may wait for the disk; when it is full a cycle is dropped
    (counted in ``end.json``) rather than holding the control loop."""

    def __init__(self, directory: str | Path, meta: dict[str, Any], queue_cycles: int = 90):
        self.dir = Path(directory)
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            if (self.dir / STREAM).exists():
                raise RecordingError(f"{self.dir} already holds a recording: choose a new DIR")
            write_json_atomic(
                self.dir / META,
                {
                    "format": FORMAT,
                    "version": VERSION,
                    "started_utc": datetime.now(UTC).isoformat(timespec="seconds"),
                    **meta,
                },
            )
            self._fd = os.open(self.dir / STREAM, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        except OSError as exc:
            raise RecordingError(f"cannot write a recording in {self.dir}: {exc}") from exc
        self.stats = WriteStats()
        self.error = ""
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=queue_cycles)
        self._thread = threading.Thread(target=self._work, name="recorder", daemon=True)
        self._thread.start()
        self._closed = False

    def write(self, record: dict[str, Any], depth_raw: NDArray[np.uint16]) -> None:
        """Queue one cycle (the frame is copied); never blocks."""
        t0 = time.perf_counter()
        try:
            self._queue.put_nowait((record, np.array(depth_raw, dtype=np.uint16)))
        except queue.Full:
            self.stats.dropped += 1
        self.stats.enqueue_s.append(time.perf_counter() - t0)

    def _work(self) -> None:
        synced = time.monotonic()
        while (item := self._queue.get()) is not None:
            t0 = time.perf_counter()
            try:
                data = encode_record(*item)
                os.write(self._fd, data)
            except (OSError, ValueError, TypeError) as exc:
                self.error = self.error or f"the recording could not be written ({exc})"
                continue
            if time.monotonic() - synced > 1.0:
                os.fsync(self._fd)
                synced = time.monotonic()
            self.stats.write_s.append(time.perf_counter() - t0)
            self.stats.cycles += 1
            self.stats.bytes += len(data)

    def close(self, end: dict[str, Any] | None = None) -> dict[str, Any]:
        """Write what is queued, then ``end.json`` (``end`` and the write figures)."""
        if self._closed:
            return self.stats.summary()
        self._closed = True
        self._queue.put(None)
        self._thread.join()
        os.fsync(self._fd)
        os.close(self._fd)
        summary = self.stats.summary()
        write_json_atomic(self.dir / END, {**(end or {}), **summary, "error": self.error})
        return summary


@dataclass(frozen=True)
class Cycle:
    """One recorded cycle: its JSON ``record`` and the raw ``depth`` (H, W) uint16."""

    record: dict[str, Any]
    depth: NDArray[np.uint16]

    def __getitem__(self, key: str) -> Any:
        return self.record[key]

    def depth_m(self, depth_scale: float) -> NDArray[np.float32]:
        """The frame in metres (0 = no data)."""
        return self.depth.astype(np.float32) * np.float32(depth_scale)


@dataclass(frozen=True)
class Recording:
    """A recording read back: ``meta``, the complete ``cycles`` in order, ``end`` (None for a
    run cut short), ``cut`` (bytes after the last complete record: a record cut short)."""

    path: Path
    meta: dict[str, Any]
    cycles: list[Cycle]
    end: dict[str, Any] | None
    cut_bytes: int

    @property
    def complete(self) -> bool:
        """The run ended normally and every cycle it wrote is here."""
        return self.end is not None and self.cut_bytes == 0 and self.end["cycles"] == len(self)

    @property
    def depth_scale(self) -> float:
        return float(self.meta["camera"]["depth_scale"])

    def __len__(self) -> int:
        return len(self.cycles)

    def column(self, *keys: str) -> NDArray[np.float64]:
        """``record[k0][k1]...`` of every cycle stacked (e.g. ``column("rtde", "q")``)."""
        out = []
        for c in self.cycles:
            value: Any = c.record
            for k in keys:
                value = value[k]
            out.append(value)
        return np.asarray(out, dtype=float)


def iter_records(path: Path) -> Iterator[tuple[dict[str, Any], bytes, int]]:
    """``(record, depth bytes, end offset)`` of each complete record of a ``cycles.rec``; stops
    at the first record cut short or failing its CRC."""
    data = path.read_bytes()
    pos = 0
    while pos + _HEAD.size <= len(data):
        magic, n, crc = _HEAD.unpack_from(data, pos)
        start = pos + _HEAD.size
        if magic != MAGIC or n > MAX_PAYLOAD or start + n > len(data):
            return
        payload = data[start : start + n]
        if zlib.crc32(payload) != crc:
            return
        body = zlib.decompress(payload)
        (k,) = _U32.unpack_from(body, 0)
        yield json.loads(body[4 : 4 + k]), body[4 + k :], start + n
        pos = start + n


def read_recording(directory: str | Path, camera_model: str | None = None) -> Recording:
    """Read a recording (to its last complete cycle); ``RecordingError`` for a missing, empty
    or foreign one, or (``camera_model`` given) one from another camera."""
    d = Path(directory)
    meta_path, stream = d / META, d / STREAM
    if not meta_path.is_file() or not stream.is_file():
        raise RecordingError(f"{d} is not a recording (no {META} and {STREAM} in it)")
    try:
        meta = json.loads(meta_path.read_text())
    except ValueError as exc:
        raise RecordingError(f"{meta_path} is not valid JSON ({exc})") from exc
    if meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise RecordingError(
            f"{d}: format {meta.get('format')!r} version {meta.get('version')!r}, this reader "
            f"reads {FORMAT!r} version {VERSION}"
        )
    if camera_model is not None and meta["camera"]["model"] != camera_model:
        raise RecordingError(
            f"{d} was recorded with camera {meta['camera']['model']!r}, not {camera_model!r}"
        )
    cam = meta["camera"]
    shape = (int(cam["height"]), int(cam["width"]))
    cycles, end_offset = [], 0
    for record, raw, offset in iter_records(stream):
        end_offset = offset
        if len(raw) != 2 * shape[0] * shape[1]:
            raise RecordingError(
                f"{stream}: cycle {record.get('cycle')} holds {len(raw) // 2} depth pixels, "
                f"the camera's {shape[1]}x{shape[0]} frame has {shape[0] * shape[1]}"
            )
        planes = np.frombuffer(raw, dtype=np.uint8).reshape(2, -1)
        depth = np.ascontiguousarray(planes.T).view("<u2").reshape(-1)
        cycles.append(Cycle(record, depth.reshape(shape)))
    if not cycles:
        raise RecordingError(f"{d} holds no complete cycle (empty or cut before the first)")
    end = None
    if (d / END).is_file():
        end = json.loads((d / END).read_text())
    cut = stream.stat().st_size - end_offset
    return Recording(d, meta, cycles, end, cut)
