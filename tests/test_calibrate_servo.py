"""``inspect-env calibrate servo``: the fit recovers a servo injected into the twin's arm, and
refuses data that cannot identify it."""

from __future__ import annotations

import functools
import io
import json
from pathlib import Path

import numpy as np
import pytest

from inspect_env.calibration.servo import (
    ServoCalibrationError,
    ServoData,
    fit_servo,
    load_servo_data,
)
from inspect_env.cli.calibrate import main as calibrate_main
from inspect_env.core.frames import pose_to_T
from inspect_env.real.excitation import ExcitationConfig, ExcitationPolicy
from inspect_env.real.supervisor import twist_cam_to_base
from inspect_env.twin.mujoco_backend import MujocoTwinBackend, TwinSceneConfig

INJECTED = {"servo_latency_s": 0.04, "servo_gain": 0.9, "servo_time_constant_s": 0.03}


def _drive(scene: TwinSceneConfig, twists: np.ndarray, ctrl_dt_s: float) -> ServoData:
    """The twin's arm driven directly (no sockets: exact command times), sampled every 2 ms."""
    arm = MujocoTwinBackend(scene)
    q0 = arm.state().actual_q
    t, k, t_cmd, u, t_s, y = 0.0, 0, [], [], [], []
    while k < len(twists):
        if t >= k * ctrl_dt_s - 1e-9:
            arm.speed_l(twist_cam_to_base(twists[k], arm.state().actual_TCP_pose), 1.0)
            t_cmd.append(t)
            u.append(twists[k])
            k += 1
        arm.step(0.002)
        t += 0.002
        st = arm.state()
        R = pose_to_T(st.actual_TCP_pose)[:3, :3]
        t_s.append(t)
        y.append(np.concatenate([R.T @ st.actual_TCP_speed[:3], R.T @ st.actual_TCP_speed[3:]]))
    return ServoData(np.array(t_cmd), np.array(u), np.array(t_s), np.array(y), 1.0, "twin", q0)


@pytest.mark.timeout(240)
def test_the_fit_recovers_the_servo_injected_into_the_twins_arm() -> None:
    policy = ExcitationPolicy(1 / 30, ExcitationConfig(segment_s=1.5))
    data = _drive(TwinSceneConfig("human-30", 3, **INJECTED), policy.twists, 1 / 30)
    fit = fit_servo(data)
    print({k: fit[k] for k in ("latency_s", "gain", "time_constant_s", "residual_ratio")})
    assert not fit["not_identified"] and len(fit["per_axis"]) == 6
    assert abs(fit["latency_s"] - INJECTED["servo_latency_s"]) < 0.003
    assert abs(fit["gain"] / INJECTED["servo_gain"] - 1) < 0.02
    assert abs(fit["time_constant_s"] - INJECTED["servo_time_constant_s"]) < 0.005
    for axis in fit["per_axis"].values():
        assert abs(axis["latency_s"] - 0.04) < 0.003 and abs(axis["gain"] / 0.9 - 1) < 0.02


def test_a_run_without_excitation_is_refused_and_nothing_is_written(tmp_path: Path, capsys) -> None:
    rng = np.random.default_rng(1)
    lines = [{"event": "start", "limits": {"accel_max": 1.0}}]
    for k in range(300):  # a normal run: a smooth command on one axis only
        twist = [0.01 * np.sin(k / 30), 0, 0, 0, 0, 0]
        lines.append(
            {
                "cycle": k,
                "mono_s": 100 + k / 30 + 0.003,
                "obs": {
                    "stamp_s": k / 30,
                    "tcp_pose_base": [0.1, 0.5, 0.4, 3.14, 0, 0],
                    "tcp_twist_base": list(rng.normal(0, 1e-4, 6)),
                },
                "sent": {"kind": "speedL", "t_s": 100 + k / 30 + 0.002, "twist_cam": twist},
            }
        )
    log, out = tmp_path / "run.jsonl", tmp_path / "calib.yml"
    log.write_text("\n".join(json.dumps(x) for x in lines))
    with pytest.raises(ServoCalibrationError, match="axis vx: no excitation"):
        fit_servo(load_servo_data(log))
    assert calibrate_main(["servo", str(log), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no excitation" in err and "--policy excitation" in err and "nothing written" in err
    assert len(err.strip().splitlines()) == 1 and not out.exists()
    assert calibrate_main(["servo", str(tmp_path / "missing"), "--out", str(out)]) == 2
    assert not out.exists()


@pytest.mark.slow
@pytest.mark.twin
@pytest.mark.timeout(300)
def test_calibrate_servo_on_a_recorded_excitation_run_of_the_twin(tmp_path: Path) -> None:
    """End to end: the twin plays the injected servo, the bridge records an excitation run,
    the fit recovers it. On a loaded PC some axes are left out (their timing jitters)."""
    pytest.importorskip("rtde_control")
    from inspect_env.real.arm import RtdeArm, RtdeArmConfig
    from inspect_env.real.bridge import EXIT_OK, Bridge
    from inspect_env.real.env import RealInspectEnv
    from inspect_env.real.recorder import BridgeRecorder
    from inspect_env.twin import ControllerConfig, TwinProcess
    from inspect_env.twin.camera import TwinCamera
    from inspect_env.twin.mujoco_backend import twin_serial

    scene, host = TwinSceneConfig("human-30", 3, **INJECTED), "127.0.0.65"
    factory = functools.partial(MujocoTwinBackend, scene)
    controller = ControllerConfig(serial_number=twin_serial(scene))
    policy = ExcitationPolicy(1 / 30, ExcitationConfig(segment_s=3.0))
    with TwinProcess(host=host, backend_factory=factory, controller_config=controller):
        # The watchdog at 2 Hz: this test identifies the servo (test_bridge.py tests the
        # arm's 10 Hz); a CI host paused the loop 91 ms once, which at 10 Hz ended the run.
        arm = RtdeArm(host, RtdeArmConfig(watchdog_hz=2.0)).connect()
        camera = TwinCamera(scene, lambda: arm.read().q).start()
        env = RealInspectEnv(arm, camera)
        recorder = BridgeRecorder(tmp_path / "rec", env, {"accel": 1.0})
        result = Bridge(env, policy, io.StringIO(), policy.duration_s, recorder).run()
    assert result.exit_code == EXIT_OK, result.message
    fit = fit_servo(load_servo_data(tmp_path / "rec"))
    print({k: fit[k] for k in ("latency_s", "gain", "time_constant_s")}, fit["not_identified"])
    assert abs(fit["latency_s"] - 0.04) < 0.003 and abs(fit["gain"] / 0.9 - 1) < 0.02
