"""Bridge recordings (``inspect_env.real.recording``): the format read back, a cut or corrupt
tail, and a bridge on the twin killed by SIGKILL mid-run reading back to its last cycle."""

from __future__ import annotations

import functools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from inspect_env.real.recording import (
    END,
    STREAM,
    RecordingError,
    RecordingWriter,
    depth_to_raw,
    iter_records,
    read_recording,
)

META = {
    "camera": {
        "model": "D405",
        "fx": 213.3,
        "fy": 213.3,
        "cx": 3.5,
        "cy": 2.5,
        "width": 8,
        "height": 6,
        "depth_scale": 1e-4,
    },
    "arm": {"model": "UR e-Series"},
}


def _write(tmp_path: Path, n: int, close: bool = True) -> tuple[Path, list[np.ndarray]]:
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 5000, (6, 8)).astype(np.uint16) for _ in range(n)]
    w = RecordingWriter(tmp_path / "rec", META)
    for k, f in enumerate(frames):
        w.write({"cycle": k, "rtde": {"q": [0.1 * k] * 6}}, f)
    if close:
        w.close({"exit_code": 0})
    else:
        w._queue.put(None)  # let the thread finish, leave no end.json: a run cut short
        w._thread.join()
    return tmp_path / "rec", frames


def test_a_recording_reads_back_bit_exact_with_its_figures(tmp_path: Path) -> None:
    d, frames = _write(tmp_path, 20)
    rec = read_recording(d, camera_model="D405")
    assert rec.complete and len(rec) == 20 and rec.end is not None
    assert all(np.array_equal(c.depth, f) for c, f in zip(rec.cycles, frames, strict=True))
    assert rec.column("rtde", "q")[:, 0] == pytest.approx(0.1 * np.arange(20))
    assert rec.end["bytes"] == (d / STREAM).stat().st_size and rec.end["dropped"] == 0
    assert rec.cycles[3].depth_m(rec.depth_scale)[0, 0] == pytest.approx(frames[3][0, 0] * 1e-4)
    with pytest.raises(RecordingError, match="camera 'D405', not 'L515'"):
        read_recording(d, camera_model="L515")


def test_a_cut_or_corrupt_tail_reads_back_to_the_last_complete_cycle(tmp_path: Path) -> None:
    d, _ = _write(tmp_path, 10, close=False)
    stream = d / STREAM
    whole = stream.read_bytes()
    ends = [end for _, _, end in iter_records(stream)]
    stream.write_bytes(whole[: ends[6] + 17])  # cut in the middle of cycle 7's record
    rec = read_recording(d)
    assert len(rec) == 7 and not rec.complete and rec.cut_bytes == 17 and rec.end is None
    assert [c["cycle"] for c in rec.cycles] == list(range(7))
    bad = bytearray(whole)
    bad[ends[3] + 20] ^= 0xFF  # a flipped bit in cycle 4's payload: its CRC fails
    stream.write_bytes(bytes(bad))
    assert len(read_recording(d)) == 4


def test_empty_foreign_or_missing_recordings_are_refused(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="not a recording"):
        read_recording(tmp_path)
    d, _ = _write(tmp_path, 3)
    (d / STREAM).write_bytes(b"")
    with pytest.raises(RecordingError, match="no complete cycle"):
        read_recording(d)
    meta = json.loads((d / "meta.json").read_text())
    (d / "meta.json").write_text(json.dumps({**meta, "version": 99}))
    with pytest.raises(RecordingError, match="version 99"):
        read_recording(d)
    with pytest.raises(RecordingError, match="already holds a recording"):
        RecordingWriter(d, META)


def test_depth_to_raw_is_the_d405_unit_and_keeps_no_data_zero() -> None:
    raw = depth_to_raw(np.array([[0.25, np.nan, 0.0, 7.0]], dtype=np.float32), 1e-4)
    assert raw.dtype == np.uint16 and raw.tolist() == [[2500, 0, 0, 65535]]


@pytest.mark.twin
@pytest.mark.timeout(90)
def test_a_bridge_killed_mid_run_leaves_a_recording_complete_to_its_last_cycle(
    tmp_path: Path,
) -> None:
    pytest.importorskip("rtde_control")
    from inspect_env.twin import ControllerConfig, TwinProcess
    from inspect_env.twin.mujoco_backend import MujocoTwinBackend, TwinSceneConfig, twin_serial

    scene, host, d = TwinSceneConfig("human-30", seed=3), "127.0.0.62", tmp_path / "rec"
    factory = functools.partial(MujocoTwinBackend, scene)
    controller = ControllerConfig(serial_number=twin_serial(scene))
    with TwinProcess(host=host, backend_factory=factory, controller_config=controller) as twin:
        cmd = [sys.executable, "-m", "inspect_env.cli.real", "bridge", "--robot", host]
        cmd += ["--camera", "twin", "--seed", "3", "--duration", "30", "--in-process"]
        proc = subprocess.Popen([*cmd, "--record", str(d)], stderr=subprocess.DEVNULL)
        give_up = time.monotonic() + 60
        while time.monotonic() < give_up and proc.poll() is None:
            if (d / STREAM).is_file() and sum(1 for _ in iter_records(d / STREAM)) >= 60:
                break
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait() == -signal.SIGKILL
        time.sleep(0.3)
        assert "watchdog" in twin.stop_reason()  # the controller stopped the program
    rec = read_recording(d, camera_model="D405 (twin)")
    assert not (d / END).exists() and not rec.complete
    assert len(rec) >= 60 and [c["cycle"] for c in rec.cycles] == list(range(len(rec)))
    cam = rec.meta["camera"]
    assert rec.cycles[-1].depth.shape == (cam["height"], cam["width"])
    assert rec.meta["scene"] == {"scenario": "human-30", "seed": 3}
    last = rec.cycles[-1].record
    assert last["command"]["sent"]["kind"] == "speedL" and len(last["rtde"]["q"]) == 6
    samples = np.array([s for c in rec.cycles[1:] for s in c["samples"]])
    assert samples.shape[1] == 8 and np.all(np.diff(samples[:, 1]) > 0)  # controller clock
    assert np.median(np.diff(samples[:, 1])) <= 0.006  # denser than the cycles
    assert set(last["obs"]) >= {"normal_cam", "tcp_pose_base", "operator_cmd"}
