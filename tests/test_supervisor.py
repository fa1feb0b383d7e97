"""The safety supervisor: pure unit tests of every check (no robot, no twin)."""

from __future__ import annotations

import numpy as np
import pytest

from inspect_env.core.errors import ConfigError
from inspect_env.core.frames import pose_to_T
from inspect_env.real.supervisor import (
    CycleInputs,
    Reason,
    Supervisor,
    SupervisorConfig,
    scale_to_limits,
    twist_cam_to_base,
)

POSE = np.array([0.0, 0.5, 0.4, np.pi, 0.0, 0.0])  # camera looking down (z_cam = -z_base)
DT = 1.0 / 30.0


def _inputs(t_s: float = 0.0, **kw) -> CycleInputs:
    return CycleInputs(t_s=t_s, dt_s=DT, tcp_pose_base=kw.pop("pose", POSE), **kw)


def _warm(sup: Supervisor, twist, n: int = 60) -> None:
    """Ramp the supervisor's last sent twist up to ``twist`` (acceleration limit)."""
    for k in range(n):
        sup.check(twist, _inputs(k * DT))


def test_a_small_twist_passes_unchanged() -> None:
    tw = np.array([0.01, 0.0, 0.0, 0.0, 0.02, 0.0])
    d = Supervisor().check(tw, _inputs())
    assert not d.stop and d.state == "ok" and d.reasons == ()
    np.testing.assert_array_equal(d.twist_cam, tw)


def test_speed_limits_scale_the_whole_twist_and_keep_its_direction() -> None:
    cfg = SupervisorConfig(v_max_mps=0.1, w_max_radps=0.5, accel_max=100.0)
    tw = np.array([0.3, 0.0, 0.0, 0.0, 1.0, 0.0])  # an orbit: v = w x r with r = 0.3 m
    d = Supervisor(cfg).check(tw, _inputs())
    assert np.linalg.norm(d.twist_cam[:3]) == pytest.approx(0.1)
    assert np.linalg.norm(d.twist_cam[3:]) <= 0.5 + 1e-12
    np.testing.assert_allclose(d.twist_cam / np.linalg.norm(d.twist_cam), tw / np.linalg.norm(tw))
    assert Reason.SPEED_LIMIT in d.reasons and d.state == "limited"
    limited, changed = scale_to_limits(np.zeros(6), 0.1, 0.5)
    assert not changed and not limited.any()


def test_acceleration_limit_bounds_the_change_per_cycle() -> None:
    cfg = SupervisorConfig(accel_max=0.5)
    sup = Supervisor(cfg)
    target = np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.3])
    prev = np.zeros(6)
    for k in range(40):
        d = sup.check(target, _inputs(k * DT))
        step = d.twist_cam - prev
        assert np.linalg.norm(step[:3]) <= 0.5 * DT + 1e-12
        assert np.linalg.norm(step[3:]) <= 0.5 * DT + 1e-12
        prev = d.twist_cam
    np.testing.assert_allclose(prev, target)  # reached after 0.6 s (0.3 rad/s at 0.5 rad/s^2)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_or_inf_stops_fatally(bad: float) -> None:
    d = Supervisor().check([0, 0, bad, 0, 0, 0], _inputs())
    assert d.stop and d.fatal and not d.twist_cam.any()
    assert d.reasons[0] is Reason.NON_FINITE_TWIST and "finite" in d.message
    assert Supervisor().check([0.0, 0.0], _inputs()).fatal  # wrong shape too


@pytest.mark.parametrize(
    ("field", "reason", "word"),
    [
        ("link_ok", Reason.LINK_LOST, "link"),
        ("safety_normal", Reason.SAFETY_STOP, "safety"),
        ("program_running", Reason.PROGRAM_STOPPED, "program"),
    ],
)
def test_link_safety_and_program_faults_are_fatal(field: str, reason: Reason, word: str) -> None:
    d = Supervisor().check(np.zeros(6), _inputs(**{field: False}))
    assert d.stop and d.fatal and d.reasons == (reason,) and word in d.message


def test_an_emergency_stop_is_named_in_the_message() -> None:
    d = Supervisor().check(np.zeros(6), _inputs(safety_normal=False, safety_mode=7))
    assert d.reasons == (Reason.SAFETY_STOP,) and "ROBOT_EMERGENCY_STOP" in d.message


def test_one_late_answer_holds_a_stall_or_a_run_of_late_answers_stops() -> None:
    cfg = SupervisorConfig(policy_deadline_s=0.05, policy_late_max=3, accel_max=0.5)
    sup = Supervisor(cfg)
    moving = np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0])
    _warm(sup, moving)
    d = sup.check(moving, _inputs(policy_s=0.06, policy_late=1))  # the action is not used
    assert not d.stop and d.state == "hold" and d.reasons[0] is Reason.POLICY_LATE
    assert np.linalg.norm(d.twist_cam[:3]) == pytest.approx(0.05 - 0.5 * DT)  # decelerating
    d = sup.check(moving, _inputs(policy_s=0.06, policy_late=3))
    assert d.stop and d.fatal and d.reasons == (Reason.POLICY_TOO_SLOW,)
    d = Supervisor(cfg).check(np.zeros(6), _inputs(policy_s=float("inf")))
    assert d.stop and d.fatal and d.reasons == (Reason.POLICY_STALLED,) and "stalled" in d.message
    assert Reason.POLICY_LATE not in Supervisor(cfg).check(moving, _inputs(policy_s=0.05)).reasons


def test_robot_state_that_stands_still_holds_at_zero_twist() -> None:
    sup = Supervisor(SupervisorConfig(state_stale_s=0.1, accel_max=100.0))
    moving = np.array([0.05, 0.0, 0.0, 0.0, 0.1, 0.0])
    operator = np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
    stale = _inputs(state_age_s=0.15, perception_valid=False, operator_cmd_cam=operator)
    d = sup.check(moving, stale)
    assert not d.stop and d.state == "hold" and Reason.STATE_STALE in d.reasons
    assert not d.twist_cam.any()  # not even the operator's command
    d = sup.check(moving, _inputs(state_age_s=0.05))
    assert Reason.STATE_STALE not in d.reasons and d.twist_cam.any()


def test_a_stale_frame_stops_without_ending_the_run() -> None:
    d = Supervisor(SupervisorConfig(stale_frame_s=0.2)).check(np.zeros(6), _inputs(frame_age_s=0.3))
    assert d.stop and not d.fatal and d.reasons == (Reason.STALE_FRAME,) and "0.300" in d.message


def test_invalid_perception_holds_then_stops_after_the_timeout() -> None:
    sup = Supervisor(SupervisorConfig(perception_timeout_s=0.5, accel_max=100.0))
    policy_twist = np.array([0.05, 0.0, 0.0, 0.0, 0.2, 0.0])
    operator = np.array([0.0, 0.01, 0.0, 0.0, 0.0, 0.1])
    d = sup.check(policy_twist, _inputs(0.0, perception_valid=False, operator_cmd_cam=operator))
    assert d.state == "hold" and not d.stop
    np.testing.assert_array_equal(d.twist_cam, operator)  # no orientation correction
    d = sup.check(policy_twist, _inputs(0.4, perception_valid=False, operator_cmd_cam=operator))
    assert not d.stop
    d = sup.check(policy_twist, _inputs(0.6, perception_valid=False))
    assert d.stop and not d.fatal and d.reasons == (Reason.PERCEPTION_LOST,)
    d = sup.check(policy_twist, _inputs(0.7))  # valid again: the timer restarts
    assert not d.stop


def test_workspace_box_blocks_leaving_and_stops_outside() -> None:
    box = ((-0.5, 0.5), (0.0, 1.0), (0.35, 1.0))
    sup = Supervisor(SupervisorConfig(workspace_m=box, lookahead_s=1.0, accel_max=100.0))
    down_cam = np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.0])  # z_cam = -z_base: toward the floor
    d = sup.check(down_cam, _inputs())
    np.testing.assert_allclose(twist_cam_to_base(d.twist_cam, POSE)[2], 0.0, atol=1e-12)
    assert Reason.WORKSPACE_BOX in d.reasons
    up_cam = -down_cam
    d = sup.check(up_cam, _inputs())
    assert Reason.WORKSPACE_BOX not in d.reasons and d.twist_cam[2] < 0
    outside = POSE.copy()
    outside[2] = 0.3
    d = sup.check(up_cam, _inputs(pose=outside))
    assert d.stop and d.fatal and d.reasons == (Reason.OUTSIDE_WORKSPACE,)


def test_standoff_range_blocks_only_the_worsening_direction() -> None:
    sup = Supervisor(SupervisorConfig(standoff_range_m=(0.1, 0.4), accel_max=100.0))
    toward = np.array([0.0, 0.0, 0.05, 0.0, 0.0, 0.0])
    d = sup.check(toward, _inputs(standoff_m=0.08))
    assert d.twist_cam[2] == 0.0 and Reason.STANDOFF_RANGE in d.reasons
    d = sup.check(-toward, _inputs(standoff_m=0.08))
    assert d.twist_cam[2] < 0 and Reason.STANDOFF_RANGE not in d.reasons
    d = sup.check(-toward, _inputs(standoff_m=0.45))
    assert d.twist_cam[2] == 0.0
    d = sup.check(toward, _inputs(standoff_m=float("nan")))  # unknown: no opinion
    assert d.twist_cam[2] > 0


def test_camera_twist_turns_into_base_with_the_tcp_rotation() -> None:
    tw = np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.2])
    tb = twist_cam_to_base(tw, POSE)
    R = pose_to_T(POSE)[:3, :3]
    np.testing.assert_allclose(tb, np.concatenate([R @ tw[:3], R @ tw[3:]]))
    np.testing.assert_allclose(tb, [0.1, 0.0, 0.0, 0.0, 0.0, -0.2], atol=1e-12)


def test_a_stop_resets_the_acceleration_reference_to_rest() -> None:
    sup = Supervisor(SupervisorConfig(accel_max=1.0))
    _warm(sup, np.array([0.05, 0, 0, 0, 0, 0]))
    sup.check(np.zeros(6), _inputs(frame_age_s=1.0))  # stop
    d = sup.check(np.array([0.05, 0, 0, 0, 0, 0]), _inputs(3.0))
    assert np.linalg.norm(d.twist_cam[:3]) <= DT + 1e-12


def test_bad_limits_are_refused() -> None:
    with pytest.raises(ConfigError, match="v_max_mps"):
        SupervisorConfig(v_max_mps=0.0)
    with pytest.raises(ConfigError, match="workspace_m"):
        SupervisorConfig(workspace_m=((0.0, -1.0), (0, 1), (0, 1)))
    with pytest.raises(ConfigError, match="policy_stall_s"):
        SupervisorConfig(policy_deadline_s=0.05, policy_stall_s=0.04)


def test_the_default_speed_limit_is_the_tasks() -> None:
    from inspect_env.controllers.admittance import AdmittanceConfig

    assert SupervisorConfig().v_max_mps == AdmittanceConfig().v_max_mps == 0.1


# --- operator input (also pure: no robot) -------------------------------------------------------
def test_programmatic_operator_command_goes_stale_to_zero() -> None:
    from inspect_env.real.operator_input import ProgrammaticOperator

    op = ProgrammaticOperator(hold_s=0.5)
    op.set([0.01, 0, 0, 0, 0, 0.1], now_s=10.0)
    np.testing.assert_array_equal(op.command(10.4), [0.01, 0, 0, 0, 0, 0.1])
    assert not op.command(10.6).any()
    with pytest.raises(ValueError, match="finite"):
        op.set([np.nan] * 6)


def test_scanning_operator_gives_the_simulated_scan_on_the_wall_clock() -> None:
    from inspect_env.real.operator_input import ScanningOperator
    from inspect_env.scene.operators import Operator, OperatorConfig

    cfg = OperatorConfig(kind="scan", speed_mps=0.02, leg_s=1.0, roll_rate_hz=2.0)
    real, sim = ScanningOperator(cfg, seed=3), Operator(cfg)
    sim.reset(np.random.default_rng(3))
    dts = [1 / 30] * 45 + [1 / 25] * 30  # a bridge cycle that is late for a while
    t = 100.0
    expected = [sim.command(0.0)]
    got = [real.command(t)]
    for dt in dts:
        t += dt
        got.append(real.command(t))
        expected.append(sim.command(dt))
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
    speeds = np.linalg.norm(np.array(got)[:, :2], axis=1)
    assert np.allclose(speeds, 0.02) and np.any(np.array(got)[:, 5])  # it scans and rolls
    with pytest.raises(ValueError, match="scan"):
        ScanningOperator(OperatorConfig(kind="human"))


def _pivot_path(op, minutes: float) -> np.ndarray:
    """The pivot's distance from its start [m] under ``op`` at 30 Hz: a camera square to a flat
    part, translated by the command's (v_x, v_y) and turned by its roll."""
    p, psi, t, out = np.zeros(2), 0.0, 0.0, []
    cmd = op.command(t)
    for _ in range(int(minutes * 60 * 30)):
        c, s = np.cos(psi), np.sin(psi)
        p = p + np.array([c * cmd[0] - s * cmd[1], s * cmd[0] + c * cmd[1]]) / 30
        psi += cmd[5] / 30
        t += 1 / 30
        cmd = op.command(t)
        out.append(np.linalg.norm(p))
    return np.array(out)


def test_a_scanning_operator_with_an_area_stays_in_it_for_half_an_hour() -> None:
    """The soak's operator (0.02 m/s, seed 3): the rolls turn its back-and-forth line, so the
    pivot wanders 0.14 m in 30 minutes; with ``area_radius_m`` it turns back at the edge."""
    from inspect_env.real.operator_input import ScanningOperator
    from inspect_env.scene.operators import OperatorConfig

    cfg = OperatorConfig(kind="scan", speed_mps=0.02)
    free = _pivot_path(ScanningOperator(cfg, seed=3), 30)
    assert free.max() > 0.1
    bounded = ScanningOperator(cfg, seed=3, area_radius_m=0.05)
    path = _pivot_path(bounded, 30)
    assert path.max() <= 0.05 + 2 * 0.02 / 30  # one cycle past the edge, then back
    assert path.max() > 0.045  # it still scans out to the edge
    np.testing.assert_allclose(np.linalg.norm(bounded.offset_m), path[-1], atol=1e-9)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="area_radius_m"):
            ScanningOperator(cfg, area_radius_m=bad)


def test_keyboard_operator_reads_keys_without_blocking() -> None:
    import os

    from inspect_env.real.operator_input import KeyboardOperator

    r, w = os.pipe()
    with os.fdopen(r, "rb", buffering=0) as stream:
        op = KeyboardOperator(speed_mps=0.02, roll_radps=0.2, hold_s=0.3, stream=stream)
        assert not op.command(0.0).any()  # nothing typed: returns at once
        os.write(w, b"d")
        np.testing.assert_allclose(op.command(1.0), [0.02, 0, 0, 0, 0, 0])
        os.write(w, b"q")
        np.testing.assert_allclose(op.command(1.1), [0, 0, 0, 0, 0, -0.2])
        assert not op.command(1.5).any()  # held 0.3 s, then stale
        op.close()
    os.close(w)
