"""ur_rtde 1.6.5 against the UR twin on loopback, end to end (each test its own 127.0.0.(10+k)).

The twin runs in a child process (``TwinProcess``): ur_rtde's RTDEControlInterface constructor
keeps the GIL while it waits for the control script, so an in-process twin would deadlock.
Never call a blocking ur_rtde command (speedStop, stopScript) after ``kill``: it waits 300 s.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from inspect_env.core.constants import UR5E_HOME_Q
from inspect_env.core.frames import pose_to_T, rotvec_to_matrix
from inspect_env.twin import ControllerConfig, RuntimeState, TwinProcess

rtde_control = pytest.importorskip("rtde_control")
rtde_receive = pytest.importorskip("rtde_receive")
dashboard_client = pytest.importorskip("dashboard_client")

pytestmark = [pytest.mark.twin, pytest.mark.timeout(60)]

INITIAL_POSE = np.array([0.0, -0.5, 0.4, 0.0, np.pi, 0.0])  # KinematicTwinConfig's default


def _host(k: int) -> str:
    return f"127.0.0.{10 + k}"


def _threads() -> int:
    return len(os.listdir("/proc/self/task"))


def _wait(predicate: Callable[[], bool], timeout_s: float) -> float:
    """Poll every 1 ms; the seconds it took, or fail."""
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout_s:
            pytest.fail(f"condition not met within {timeout_s} s")
        time.sleep(0.001)
    return time.monotonic() - t0


@contextlib.contextmanager
def _session(k: int, **controller: Any) -> Iterator[tuple[TwinProcess, Any, Any]]:
    """A twin on 127.0.0.(10+k) with both ur_rtde interfaces connected (default flags)."""
    host = _host(k)
    with TwinProcess(host=host, controller_config=ControllerConfig(**controller)) as twin:
        rtde_c = rtde_control.RTDEControlInterface(host)
        rtde_r = rtde_receive.RTDEReceiveInterface(host)
        try:
            yield twin, rtde_c, rtde_r
        finally:  # about 0.5 s each: ur_rtde's own sleeps
            rtde_c.disconnect()
            rtde_r.disconnect()


def test_both_interfaces_connect_read_the_twin_and_share_one_clock() -> None:
    host = _host(0)
    with TwinProcess(host=host) as twin:
        t0 = time.monotonic()
        rtde_c = rtde_control.RTDEControlInterface(host)
        rtde_r = rtde_receive.RTDEReceiveInterface(host)
        assert time.monotonic() - t0 < 2.0  # measured about 20 ms
        try:
            np.testing.assert_allclose(rtde_r.getActualTCPPose(), INITIAL_POSE, atol=1e-12)
            np.testing.assert_allclose(rtde_r.getActualQ(), UR5E_HOME_Q, atol=1e-12)
            assert rtde_r.getSafetyMode() == 1 and rtde_r.getRuntimeState() == 2
            assert rtde_c.isProgramRunning() and rtde_c.isConnected() and rtde_r.isConnected()
            events = twin.events()
            assert sum(e.endswith("rtde I") for e in events) == 23
            assert sum("ok=True" in e for e in events) == 1
            wall0, stamp0 = time.monotonic(), rtde_r.getTimestamp()
            time.sleep(0.5)
            rate = (rtde_r.getTimestamp() - stamp0) / (time.monotonic() - wall0)
            assert 0.75 < rate < 1.1  # one 2 ms clock, not one per RTDE session
        finally:
            rtde_c.disconnect()
            rtde_r.disconnect()


def _pose_and_stamp(rtde_r: Any) -> tuple[np.ndarray, float]:
    return np.array(rtde_r.getActualTCPPose()), rtde_r.getTimestamp()


def test_speed_l_moves_the_tcp_with_the_twist_and_speed_stop_stops_it() -> None:
    twist = np.array([0.05, -0.02, 0.01, 0.0, 0.0, 0.2])
    with _session(1) as (_, rtde_c, rtde_r):
        assert rtde_c.speedL(twist.tolist(), 1.0, 0.0)
        time.sleep(0.3)  # ramp: 0.2 rad/s at 1 rad/s^2 takes 0.2 s
        np.testing.assert_allclose(rtde_r.getActualTCPSpeed(), twist, atol=1e-9)
        p0, t0 = _pose_and_stamp(rtde_r)
        time.sleep(0.2)
        p1, t1 = _pose_and_stamp(rtde_r)
        dt = t1 - t0  # controller time: pose and stamp may be one 2 ms package apart
        np.testing.assert_allclose(p1[:3] - p0[:3], twist[:3] * dt, atol=2e-4)
        R_expected = rotvec_to_matrix(twist[3:] * dt) @ pose_to_T(p0)[:3, :3]
        np.testing.assert_allclose(pose_to_T(p1)[:3, :3], R_expected, atol=1e-3)
        t_stop = time.monotonic()
        assert rtde_c.speedStop(1.0)  # blocks as stopl: about 0.2 s from 0.2 rad/s
        assert 0.1 < time.monotonic() - t_stop < 1.0
        _wait(lambda: max(map(abs, rtde_r.getActualTCPSpeed())) == 0.0, 0.5)
        still = rtde_r.getActualTCPPose()
        time.sleep(0.05)
        assert rtde_r.getActualTCPPose() == still


def test_speed_l_holds_the_last_twist_until_a_new_command_or_stop_script() -> None:
    with _session(2, program_stop_decel=2.0) as (twin, rtde_c, rtde_r):
        assert rtde_c.speedL([0.02, 0, 0, 0, 0, 0], 2.0, 0.0)
        time.sleep(0.3)
        np.testing.assert_allclose(rtde_r.getActualTCPSpeed()[0], 0.02)
        assert rtde_c.speedL([0, 0.03, 0, 0, 0, 0], 2.0, 0.0)
        _wait(lambda: abs(rtde_r.getActualTCPSpeed()[1] - 0.03) < 1e-12, 0.5)
        assert rtde_r.getActualTCPSpeed()[0] == 0.0
        rtde_c.stopScript()
        assert not rtde_c.isProgramRunning() and twin.stop_reason() == "stopScript"
        _wait(lambda: rtde_r.getRuntimeState() == RuntimeState.STOPPED, 0.5)
        _wait(lambda: twin.state().is_at_rest(), 0.5)  # 0.03 m/s at 2 m/s^2: 15 ms
        assert not rtde_c.speedL([0.02, 0, 0, 0, 0, 0], 2.0, 0.0)


def test_watchdog_stops_the_program_and_the_arm_when_kicks_stop() -> None:
    with _session(3, program_stop_decel=2.0) as (twin, rtde_c, rtde_r):
        assert rtde_c.setWatchdog(25.0)  # 40 ms
        assert rtde_c.speedL([0.05, 0, 0, 0, 0, 0], 1.0, 0.0)
        for _ in range(30):
            time.sleep(0.01)
            assert rtde_c.kickWatchdog()
        assert rtde_c.isProgramRunning()
        tripped_after = _wait(lambda: rtde_r.getRuntimeState() == RuntimeState.STOPPED, 0.5)
        assert 0.03 < tripped_after < 0.3 and "watchdog" in twin.stop_reason()
        _wait(lambda: max(map(abs, rtde_r.getActualTCPSpeed())) == 0.0, 0.5)
        assert not rtde_c.isProgramRunning() and not rtde_c.speedL([0.05, 0, 0, 0, 0, 0])


def test_protective_stop_is_visible_and_clears_through_the_dashboard() -> None:
    with _session(4, protective_stop_unlock_delay_s=0.3) as (twin, rtde_c, rtde_r):
        assert rtde_c.speedL([0.05, 0, 0, 0, 0, 0], 1.0, 0.0)
        time.sleep(0.1)
        twin.protective_stop()
        _wait(lambda: rtde_r.isProtectiveStopped(), 0.5)
        # The control interface reads the program's state from its own RTDE packets, which may
        # be one 2 ms controller cycle behind the receive interface's (a loaded machine failed
        # an immediate check once): wait for it too, as briefly.
        _wait(lambda: not rtde_c.isProgramRunning(), 0.5)
        assert rtde_r.getSafetyMode() == 3
        assert not rtde_c.speedL([0.05, 0, 0, 0, 0, 0], 1.0, 0.0)
        _wait(lambda: twin.state().is_at_rest(), 0.5)
        dash = dashboard_client.DashboardClient(_host(4))
        dash.connect()
        try:
            assert dash.safetystatus() == "Safetystatus: PROTECTIVE_STOP"
            with pytest.raises(RuntimeError, match="Cannot unlock"):
                dash.unlockProtectiveStop()  # PolyScope waits 5 s; this twin 0.3 s
            time.sleep(0.3)
            dash.unlockProtectiveStop()
            _wait(lambda: rtde_r.getSafetyMode() == 1 and not rtde_r.isProtectiveStopped(), 0.5)
            assert rtde_c.reuploadScript()
            _wait(lambda: rtde_c.isProgramRunning(), 0.5)
            assert rtde_c.speedL([0.01, 0, 0, 0, 0, 0], 1.0, 0.0)
            assert not rtde_c.triggerProtectiveStop()  # ur_rtde sees the stop, returns False
            _wait(lambda: rtde_r.isProtectiveStopped(), 0.5)
        finally:
            dash.disconnect()


def test_kill_reset_is_noticed_by_both_interfaces_at_once() -> None:
    with _session(5) as (twin, rtde_c, rtde_r):
        assert rtde_c.speedL([0.05, 0, 0, 0, 0, 0], 1.0, 0.0)
        time.sleep(0.05)
        twin.kill()
        noticed = _wait(lambda: not rtde_c.isConnected() and not rtde_r.isConnected(), 1.0)
        assert noticed < 0.25  # measured 3-5 ms
        assert not twin.running()
        stale = rtde_r.getActualTCPPose()
        time.sleep(0.02)
        assert rtde_r.getActualTCPPose() == stale  # ur_rtde keeps the last state


def test_kill_silent_is_noticed_only_through_ur_rtde_timeouts() -> None:
    with _session(6) as (twin, rtde_c, rtde_r):
        twin.kill("silent")
        noticed = _wait(lambda: not rtde_c.isConnected() and not rtde_r.isConnected(), 5.0)
        assert 1.0 < noticed < 5.0  # measured 2.5 s: ur_rtde's receive timeout


def test_set_tcp_moves_the_reported_tcp_not_the_arm() -> None:
    with _session(7) as (twin, rtde_c, rtde_r):
        assert rtde_c.setTcp([0.0, 0.0, 0.1, 0.0, 0.0, 0.0])
        np.testing.assert_allclose(rtde_c.getTCPOffset(), [0, 0, 0.1, 0, 0, 0])
        _wait(lambda: abs(rtde_r.getActualTCPPose()[2] - 0.3) < 1e-12, 0.5)  # tool points down
        np.testing.assert_allclose(twin.state().tcp_offset, [0, 0, 0.1, 0, 0, 0])


def test_disconnect_leaves_no_thread_and_the_script_running() -> None:
    before = _threads()
    with _session(8) as (twin, rtde_c, rtde_r):
        assert rtde_c.isProgramRunning()
        dash = dashboard_client.DashboardClient(_host(8))
        dash.connect()
        assert dash.polyscopeVersion() == "5.11.1.108318" and dash.isInRemoteControl()
        dash.disconnect()
    assert _threads() == before
    with TwinProcess(host=_host(9)) as twin:
        rtde_c = rtde_control.RTDEControlInterface(_host(9))
        rtde_c.disconnect()
        assert twin.runtime_state() == RuntimeState.PLAYING  # ur_rtde leaves it running
        assert twin.is_alive()
    assert not twin.is_alive()
