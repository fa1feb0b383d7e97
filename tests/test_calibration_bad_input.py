"""Bad input to ``inspect-env calibrate`` (issue 25): a run from another arm or camera model, a
truncated or empty recording or log, mismatched intrinsics. Each is one line on stderr, exit 2,
and no calibration file written (an existing one left as it was). The refusals of a run without
excitation and of frames without a flat target are in test_calibrate_servo.py and
test_calibrate_depth.py."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from inspect_env.calibration.servo import load_servo_data
from inspect_env.cli.calibrate import main as calibrate_main
from inspect_env.envs.calibration_file import write_block
from inspect_env.real.recording import RecordingWriter

CAMERA = {"model": "D405", "fx": 213.3, "fy": 213.3, "cx": 212.0, "cy": 120.0, "width": 424,
          "height": 240, "depth_scale": 1e-4}  # fmt: skip


def _refused(capsys, tmp_path: Path, what: str, source: Path, words: str) -> None:
    """``calibrate WHAT SOURCE --out calib.yml`` exits 2 with one line naming ``words``, and the
    calibration file that was there (a servo block) is left byte for byte."""
    out = tmp_path / "calib.yml"
    write_block(out, "servo", {"latency_s": 0.03, "gain": 0.95, "time_constant_s": 0.02})
    before = out.read_bytes()
    assert calibrate_main([what, str(source), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "(nothing written)" in err, err
    assert len(err.splitlines()) == 1, err
    assert out.read_bytes() == before
    fresh = tmp_path / "new.yml"
    assert calibrate_main([what, str(source), "--out", str(fresh)]) == 2
    assert not fresh.exists()
    capsys.readouterr()


def _log(path: Path, n: int = 60, arm: str | None = None) -> Path:
    """A bridge log (JSON lines) of ``n`` cycles."""
    start: dict = {"event": "start", "limits": {"accel_max": 1.0}}
    if arm is not None:
        start["arm"] = arm
    lines = [start]
    for k in range(n):
        lines.append({
            "cycle": k,
            "mono_s": 100 + k / 30 + 0.003,
            "obs": {"stamp_s": k / 30, "tcp_pose_base": [0.1, 0.5, 0.4, 3.14, 0, 0],
                    "tcp_twist_base": [0.0] * 6},
            "sent": {"kind": "speedL", "t_s": 100 + k / 30 + 0.002,
                     "twist_cam": [0.015 * (-1) ** (k // 4), 0, 0, 0, 0, 0]},
        })  # fmt: skip
    path.write_text("".join(json.dumps(x) + "\n" for x in lines))
    return path


def _recording(path: Path, camera: dict, arm: str = "UR e-Series", n: int = 3, **cycle) -> Path:
    w = RecordingWriter(path, {"camera": camera, "arm": {"model": arm}})
    intr = {k: camera[k] for k in ("fx", "fy", "cx", "cy")}
    for k in range(n):
        record = {"cycle": k, "intrinsics": intr, "samples": [], "rtde": {"q": [0.0] * 6}}
        w.write({**record, **cycle}, np.full((camera["height"], camera["width"]), 2500, "u2"))
    w.close({"exit_code": 0})
    return path


# --- another arm -------------------------------------------------------------------------------
@pytest.mark.parametrize("arm", ["UR10", "UR3e", "UR16"])
def test_a_servo_run_from_another_arm_is_refused(tmp_path: Path, capsys, arm: str) -> None:
    _refused(capsys, tmp_path, "servo", _log(tmp_path / "run.jsonl", arm=arm),
             f"recorded on a {arm}, and the sim is a UR5e")  # fmt: skip
    rec = _recording(tmp_path / "rec", CAMERA, arm=arm)
    _refused(capsys, tmp_path, "servo", rec, f"recorded on a {arm}, and the sim is a UR5e")


def test_a_ur5_or_an_unnamed_arm_is_taken_as_the_sims(tmp_path: Path) -> None:
    for arm in ("UR5", "UR e-Series", None):
        data = load_servo_data(_log(tmp_path / f"{arm}.jsonl", arm=arm))
        assert len(data.y) == 60


def test_the_arm_is_named_from_the_dashboard() -> None:
    from inspect_env.real.arm import robot_model

    assert robot_model("UR5") == "UR5" and robot_model("UR10e") == "UR10e"
    assert robot_model("could not understand: 'get robot model'") is None
    assert robot_model("") is None


# --- another camera, mismatched intrinsics -----------------------------------------------------
def test_depth_frames_from_another_camera_are_refused(tmp_path: Path, capsys) -> None:
    rec = _recording(tmp_path / "rec", {**CAMERA, "model": "D435"})
    _refused(capsys, tmp_path, "depth", rec, "recorded with camera 'D435', not a D405")


def test_depth_frames_whose_intrinsics_differ_from_the_recordings_are_refused(
    tmp_path: Path, capsys
) -> None:
    other = {"fx": 426.6, "fy": 426.6, "cx": 424.0, "cy": 240.0}  # the 848x480 stream's
    rec = _recording(tmp_path / "rec", CAMERA, intrinsics=other)
    _refused(capsys, tmp_path, "depth", rec, "cycle 0's intrinsics differ from meta.json")
    wide = _recording(tmp_path / "wide", {**CAMERA, "cx": 424.0, "cy": 240.0, "fx": 426.6})
    _refused(capsys, tmp_path, "depth", wide, "the intrinsics do not fit the 424x240 frames")


# --- truncated or empty --------------------------------------------------------------------------
def test_empty_or_truncated_recordings_and_logs_are_refused(tmp_path: Path, capsys) -> None:
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    _refused(capsys, tmp_path, "servo", empty, "no cycle records")
    rec = _recording(tmp_path / "rec", CAMERA)
    (rec / "cycles.rec").write_bytes((rec / "cycles.rec").read_bytes()[:10])  # cut in cycle 0
    for what in ("servo", "depth"):
        _refused(capsys, tmp_path, what, rec, "holds no complete cycle (empty or cut before")
    (rec / "meta.json").unlink()
    _refused(capsys, tmp_path, "depth", rec, "is not a recording")
    broken = _log(tmp_path / "broken.jsonl")
    lines = broken.read_text().splitlines()
    broken.write_text("\n".join([*lines[:20], lines[20][:30], *lines[21:]]) + "\n")
    _refused(capsys, tmp_path, "servo", broken, "not a bridge log (JSON lines)")


def test_a_log_cut_in_its_last_line_reads_to_its_last_complete_cycle(tmp_path: Path) -> None:
    full = _log(tmp_path / "full.jsonl")
    cut = tmp_path / "cut.jsonl"
    cut.write_text(full.read_text()[:-40])  # the bridge killed while writing the last line
    a, b = load_servo_data(full), load_servo_data(cut)
    assert len(b.y) == len(a.y) - 1 == 59
    assert np.array_equal(b.t_cmd_s, a.t_cmd_s[:-1]) and np.array_equal(b.y, a.y[:-1])
