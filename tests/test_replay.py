"""``inspect-env replay``: a bridge run recorded (in-process bridge, a kinematic stand-in arm and
a camera of synthetic plane frames, no twin) and replayed offline.

The admittance policy replayed on its own recording rebuilds the recorded observations and
commands (the faithfulness check); another policy commands otherwise; bad input is refused
with one line and nothing written."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from synthetic_depth import normal_from_tilt, plane

from inspect_env.cli import main as cli_main
from inspect_env.controllers.policy import AdmittancePolicy
from inspect_env.core.intrinsics import Intrinsics
from inspect_env.evaluation.replay import read_recording, replay
from inspect_env.perception.estimator import PerceptionConfig, estimate_normal_from_realsense
from inspect_env.real.arm import ArmBackend, ArmReading
from inspect_env.real.bridge import Bridge
from inspect_env.real.camera import CameraBackend, DepthFrame
from inspect_env.real.env import RealInspectEnv
from inspect_env.real.recorder import BridgeRecorder
from inspect_env.real.recording import STREAM, depth_to_raw, iter_records
from inspect_env.real.supervisor import Supervisor, twist_cam_to_base

FPS = 30
POSE = np.array([0.3, 0.0, 0.4, np.pi, 0.0, 0.0])
# Twist tolerance [m/s, rad/s]: the recorded command is rounded to 1e-6 and the rebuilt
# observation to the recorder's 1e-7; the admittance law is smooth in both.
TOL = 1e-4


class StandInArm(ArmBackend):
    """A fixed camera pose whose reported twist is the last speedL (in base)."""

    def __init__(self) -> None:
        self.twist_base = np.zeros(6)
        self.t0 = time.monotonic()

    def read(self) -> ArmReading:
        t = time.monotonic() - self.t0
        return ArmReading(t, POSE.copy(), self.twist_base.copy(), np.zeros(6), 1, True, True)

    def speed_l_cam(self, twist_cam, tcp_pose_base) -> None:
        self.twist_base = twist_cam_to_base(twist_cam, tcp_pose_base)

    def kick(self) -> None:
        pass

    def speed_stop(self) -> bool:
        self.twist_base = np.zeros(6)
        return True

    def close(self) -> None:
        pass


class PlaneCamera(CameraBackend):
    """Frames of a plane 0.12 m ahead whose tilt sweeps 4-14 degrees, as raw z16, estimated
    by the RealSense path (as ``RealSenseCamera`` does)."""

    def __init__(self) -> None:
        self.fps = FPS
        self.intrinsics = Intrinsics.d405(212, 120)
        self.depth_scale = 1e-4
        self.k = 0
        self.next_s = time.monotonic()

    def start(self) -> PlaneCamera:
        return self

    def frame(self, timeout_s: float = 1.0) -> DepthFrame:
        self.next_s += 1.0 / self.fps
        time.sleep(max(self.next_s - time.monotonic(), 0.0))
        tilt = np.radians(9.0 + 5.0 * np.sin(0.2 * self.k))
        self.k += 1
        depth = plane(self.intrinsics, 0.12, normal_from_tilt(tilt, 0.3 * self.k)).depth_m
        raw = depth_to_raw(depth, self.depth_scale)
        est = estimate_normal_from_realsense(
            raw, self.depth_scale, self.intrinsics, PerceptionConfig()
        )
        depth_m = raw.astype(np.float32) * np.float32(self.depth_scale)
        return DepthFrame(depth_m, est, time.monotonic(), depth_raw=raw)

    def close(self) -> None:
        pass


class ThreeNumbers:
    """A policy for another env: three numbers, not a (6,) twist."""

    def reset(self) -> None:
        pass

    def act(self, obs) -> np.ndarray:
        return np.zeros(3, np.float32)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The admittance policy through the bridge, recorded, once per estimator."""
    out = {}
    for estimator in ("raw", "fused"):
        d = tmp_path_factory.mktemp(f"rec-{estimator}") / "rec"
        env = RealInspectEnv(
            StandInArm(), PlaneCamera(), supervisor=Supervisor(), estimator=estimator
        )
        sup = env.supervisor.config
        meta = {"policy": "admittance", "accel": sup.accel_max, "limits": sup.__dict__}
        recorder = BridgeRecorder(d, env, meta)
        result = Bridge(env, AdmittancePolicy(), None, 1.2, recorder).run()
        assert result.exit_code == 0, result.message
        out[estimator] = d
    return out


@pytest.mark.parametrize("estimator", ["raw", "fused"])
def test_the_recorded_policy_replayed_rebuilds_its_observations_and_commands(
    recordings: dict[str, Path], estimator: str
) -> None:
    rec = read_recording(recordings[estimator])
    assert rec.complete and len(rec) >= 20
    result = replay(rec, AdmittancePolicy(ctrl_dt_s=1.0 / FPS), estimator)
    rows = [r for r in result.rows if r.compared]
    assert len(rows) >= 0.9 * len(result.rows) and all(r.perception_valid for r in rows)
    assert max(result.obs_diff.values()) < 1e-5, result.obs_diff
    recorded = np.array([r.recorded for r in rows])
    replayed = np.array([r.replayed for r in rows])
    assert np.max(np.abs(recorded)) > 0.01  # the commands move: the check is not of zeros
    assert np.max(np.abs(replayed - recorded)) < TOL
    # after the supervisor too (its rate limit runs on the recorded clock, rounded to 0.1 ms)
    sent = np.array([r.sent for r in rows])
    assert np.max(np.abs(np.array([r.replayed_sent for r in rows]) - sent)) < 1e-3


def test_another_policy_commands_otherwise(recordings: dict[str, Path]) -> None:
    class Slow(AdmittancePolicy):
        def act(self, obs):
            return 0.5 * super().act(obs)

    rec = read_recording(recordings["raw"])
    result = replay(rec, Slow(ctrl_dt_s=1.0 / FPS))
    recorded = np.array([r.recorded for r in result.rows])
    replayed = np.array([r.replayed for r in result.rows])
    assert np.max(np.abs(replayed - recorded)) > 0.005
    # the observation path does not depend on the policy, except for its own previous action
    assert max(v for k, v in result.obs_diff.items() if k != "prev_action") < 1e-5


def test_the_command_writes_its_csv_summary_and_plot(
    recordings: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    args = ["replay", str(recordings["raw"]), "--policy", "admittance", "--out", str(out)]
    assert cli_main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["cycles"] >= 20 and summary["perception_failed"] == 0
    assert all(s["rms"] < TOL for s in summary["replayed_vs_recorded"].values())
    assert summary["recording"]["policy"] == "admittance" and summary["policy"]["spec"]
    lines = (out / "replay.csv").read_text().splitlines()
    assert len(lines) == summary["cycles"] + 1 and lines[0].startswith("t_s,sent_vx")
    assert (out / "replay.png").stat().st_size > 10_000
    assert "rms" in capsys.readouterr().out


def test_a_cut_recording_replays_to_its_last_complete_cycle(
    recordings: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil

    d = tmp_path / "cut"
    shutil.copytree(recordings["raw"], d)
    (d / "end.json").unlink()
    stream = d / STREAM
    ends = [end for _, _, end in iter_records(stream)]
    stream.write_bytes(stream.read_bytes()[: ends[9] + 30])
    out = tmp_path / "out"
    assert cli_main(["replay", str(d), "--policy", "admittance", "--out", str(out)]) == 0
    assert "cut short (30 bytes of a cycle cut short): replayed its 10 complete cycles" in (
        capsys.readouterr().err
    )
    assert json.loads((out / "summary.json").read_text())["cycles"] == 10


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str], out: Path) -> str:
    assert cli_main([*argv, "--out", str(out)]) == 2
    assert not out.exists()
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("inspect-env replay: ")
    return err


def test_bad_input_is_refused_in_one_line_with_nothing_written(
    recordings: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil

    out = tmp_path / "out"
    assert "not a recording" in _refused(["replay", str(tmp_path), "--policy", "admittance"],
                                         capsys, out)  # fmt: skip
    good = str(recordings["raw"])
    assert "policy 'nope'" in _refused(["replay", good, "--policy", "nope"], capsys, out)
    full = tmp_path / "full"
    full.mkdir()
    (full / "x").write_text("")
    assert cli_main(["replay", good, "--policy", "admittance", "--out", str(full)]) == 2
    assert "not an empty folder" in capsys.readouterr().err and len(list(full.iterdir())) == 1
    wrong = "test_replay:ThreeNumbers"
    assert "action space" in _refused(["replay", good, "--policy", wrong], capsys, out)
    d = tmp_path / "other"
    shutil.copytree(recordings["raw"], d)
    meta = json.loads((d / "meta.json").read_text())
    (d / "meta.json").write_text(json.dumps({**meta, "camera": {**meta["camera"], "fx": 300.0}}))
    err = _refused(["replay", str(d), "--policy", "admittance"], capsys, out)
    assert "mismatched intrinsics" in err
    (d / "meta.json").write_text(
        json.dumps({**meta, "camera": {**meta["camera"], "model": "L515"}})
    )
    assert "camera 'L515'" in _refused(["replay", str(d), "--policy", "admittance"], capsys, out)
    (d / STREAM).write_bytes(b"")
    assert "no complete cycle" in _refused(["replay", str(d), "--policy", "admittance"],
                                           capsys, out)  # fmt: skip


def test_the_estimator_chosen_on_the_command_line_is_the_one_replayed(
    recordings: dict[str, Path],
) -> None:
    """A fused recording replayed with per-frame estimates sees other normals (the plane's
    tilt sweeps; the fusion lags it), so the rebuilt observation departs from the recorded."""
    rec = read_recording(recordings["fused"])
    result = replay(rec, AdmittancePolicy(ctrl_dt_s=1.0 / FPS), "raw")
    assert result.obs_diff["normal_cam"] > 0.01
    assert result.obs_diff["tcp_pose_base"] < 1e-5


@pytest.mark.twin
@pytest.mark.timeout(90)
def test_a_twin_recording_replays_to_its_recorded_observations_and_commands(
    tmp_path: Path,
) -> None:
    """The strongest check: the bridge on the twin (a scanning operator, the fused estimate)
    recorded, then the same policy and estimator replayed offline."""
    pytest.importorskip("rtde_control")
    import functools

    from inspect_env.twin import ControllerConfig, TwinProcess
    from inspect_env.twin.mujoco_backend import MujocoTwinBackend, TwinSceneConfig, twin_serial

    scene, host, d = TwinSceneConfig("human-30", seed=3), "127.0.0.63", tmp_path / "rec"
    factory = functools.partial(MujocoTwinBackend, scene)
    controller = ControllerConfig(serial_number=twin_serial(scene))
    with TwinProcess(host=host, backend_factory=factory, controller_config=controller):
        # its own process: the bridge takes over SIGINT and SIGTERM of the process it runs in
        cmd = [sys.executable, "-m", "inspect_env.cli.real", "bridge", "--robot", host]
        cmd += ["--camera", "twin", "--seed", "3", "--duration", "3", "--scan-speed", "0.02"]
        cmd += ["--estimator", "fused", "--in-process", "--record", str(d)]
        subprocess.run(cmd, check=True, stderr=subprocess.DEVNULL, timeout=60)
    rec = read_recording(d)
    assert rec.meta["camera"]["perception"]["stride"] == 1  # the twin's ROI-crop estimator
    result = replay(rec, AdmittancePolicy(ctrl_dt_s=1.0 / FPS), "fused")
    rows = [r for r in result.rows if r.compared]
    assert len(rows) >= 60 and result.held == 0
    assert max(result.obs_diff.values()) < 1e-5, result.obs_diff
    recorded = np.array([r.recorded for r in rows])
    assert np.max(np.abs(recorded[:, :3])) > 0.01  # the operator's scan moves it
    assert np.max(np.abs(np.array([r.replayed for r in rows]) - recorded)) < TOL
    sent = np.array([r.sent for r in rows])
    assert np.max(np.abs(np.array([r.replayed_sent for r in rows]) - sent)) < 1e-3
