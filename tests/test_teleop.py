"""Teleoperation session logic, driven headlessly by scripted key events and a fake clock."""

import csv
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from inspect_env.core.errors import InspectEnvError
from inspect_env.evaluation import teleop_record as TR
from inspect_env.evaluation.teleop import main
from inspect_env.evaluation.teleop_session import (
    KEY_BACKSPACE,
    KEY_ENTER,
    KEY_LEFT_SHIFT,
    KEY_SPACE,
    Phase,
    TeleopConfig,
    TeleopSession,
    TrialEnd,
)
from inspect_env.evaluation.teleop_view import (
    _reversed_z_to_depth_m,
    depth_colour,
    gamepad_deflection,
)


class Clock:
    """A wall clock the test moves by hand [s]."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _session(**kw) -> tuple[TeleopSession, Clock, list]:
    clock, got = Clock(), []
    kw.setdefault("trials", 1)
    s = TeleopSession(
        kw.pop("assist", False),
        noise="ideal",
        clock=clock,
        on_record=lambda rec, rows: got.append((rec, list(rows))),
        **kw,
    )
    return s, clock, got


def _step(s: TeleopSession, clock: Clock, n: int = 1) -> dict:
    for _ in range(n):
        clock.t += s.dt_s
        info = s.step()
    return info


def _hold_toward_alignment(s: TeleopSession) -> None:
    """A scripted operator: hold the one tilt key that reduces the larger error component."""
    e = s.obs["error_cam"]
    if abs(e[0]) > abs(e[1]):
        key = ord("I") if e[0] > 0 else ord("K")
    else:
        key = ord("L") if e[1] > 0 else ord("J")
    for other in map(ord, "IKJL"):
        if other != key:
            s.release(other)
    s.press(key)


def test_manual_alignment_with_held_keys_is_timed_on_the_wall_clock():
    s, clock, got = _session()
    s.press(KEY_ENTER)
    for _ in range(600):
        info = _step(s, clock)
        if info["error_deg"] < 1.5:
            break
        _hold_toward_alignment(s)
    assert info["error_deg"] < 1.5  # the keys really turn the camera toward the normal
    s.held.clear()
    wall, sim = s.elapsed()
    clock.t += 0.4  # the operator takes a moment before SPACE: wall time, not sim time
    s.press(KEY_SPACE)
    rec, rows = got[0]
    assert rec.end is TrialEnd.DONE and rec.reason == "" and rec.trial == 1 and rec.seed == 0
    assert np.isclose(rec.time_s, wall + 0.4) and np.isclose(rec.sim_time_s, sim)
    assert 30.0 / np.degrees(0.15) * 0.8 < rec.sim_time_s < 20.0  # bounded by the tilt rate
    assert rec.final_error_deg == pytest.approx(info["error_deg"])
    assert rec.success == (rec.final_error_deg <= 1.0) and rec.mode == "manual"
    assert len(rows) == int(round(sim / s.dt_s)) + 1 and rows[0][1] == pytest.approx(30.0, abs=0.1)
    assert s.phase is Phase.FINISHED  # one trial asked for


def test_a_held_key_commands_a_steady_twist_until_released():
    s, clock, _ = _session()
    s.press(KEY_ENTER)
    s.press(ord("L"))
    _step(s, clock, 30)
    cmds = np.array([r[7:13] for r in s.rows[1:]])
    assert np.allclose(cmds, [0, 0, 0, 0, 0.15, 0])  # no pulses: the same command every step
    assert s.info["camera_angular_speed_radps"] == pytest.approx(0.15, rel=0.1)
    s.press(KEY_LEFT_SHIFT)
    assert s.operator_twist()[4] == pytest.approx(0.15 * TeleopConfig().fine_factor)
    s.release(ord("L"))
    assert not s.operator_twist().any()


def test_keys_before_the_start_and_early_space_are_ignored():
    s, clock, got = _session(trials=2)
    t_sim = s.env.sim.time_s
    s.press(ord("L"))
    _step(s, clock, 10)
    s.press(KEY_SPACE)
    assert s.env.sim.time_s == t_sim and not got and s.phase is Phase.READY
    s.press(KEY_ENTER)
    _step(s, clock, 3)
    s.press(KEY_SPACE)  # 0.1 s after the start: inside the dead time
    assert not got and s.phase is Phase.RUNNING and "ignored" in s.message
    clock.t += 1.0
    s.press(KEY_SPACE)
    s.press(KEY_SPACE)  # twice: the second finds no trial running
    assert len(got) == 1 and s.phase is Phase.ENDED


def test_losing_the_surface_is_a_failed_trial_and_the_next_waits_for_enter():
    s, clock, got = _session(trials=2)
    s.press(KEY_ENTER)
    s.press(ord("L"))
    for _ in range(900):
        _step(s, clock)
        if s.phase is not Phase.RUNNING:
            break
    rec, rows = got[0]
    assert rec.end is TrialEnd.TERMINATED and rec.reason == "surface lost from view"
    assert not rec.success and math.isnan(rec.final_error_deg) and math.isnan(rows[-1][1])
    assert s.phase is Phase.ENDED and not s.held  # never restarted by itself
    t_sim = s.env.sim.time_s
    _step(s, clock, 5)
    assert s.env.sim.time_s == t_sim
    s.press(KEY_ENTER)
    assert s.phase is Phase.RUNNING and s.trial == 2 and s.trial_seed == 1
    s.press(KEY_BACKSPACE)
    assert got[1][0].reason == TrialEnd.GAVE_UP.value and s.phase is Phase.FINISHED


def test_space_with_the_axis_off_the_plate_is_a_failed_trial_with_its_reason(tmp_path):
    s, clock, got = _session()
    log = TR.TrialLog(tmp_path / "lab.csv")
    s.on_record = log.append
    s.press(KEY_ENTER)
    s.press(ord("D"))  # slide sideways until the optical axis leaves the plate
    for _ in range(900):
        if math.isnan(_step(s, clock)["error_deg"]):
            break
    assert s.phase is Phase.RUNNING  # the depth ROI still sees the plate: not terminated
    s.press(KEY_SPACE)
    (rec,) = s.records
    assert rec.end is TrialEnd.AXIS_OFF_SURFACE and not rec.success
    with (tmp_path / "lab.csv").open() as f:
        (row,) = list(csv.DictReader(f))
    assert row["outcome"] == "failed" and row["reason"] == TrialEnd.AXIS_OFF_SURFACE.value
    assert row["final_error_deg"] == "" and row["success"] == "0"


def test_assisted_trial_aligns_without_tilt_keys():
    s, clock, got = _session(assist=True)
    s.press(KEY_ENTER)
    s.press(ord("D"))  # the operator only translates; the controller aligns
    s.press(ord("L"))  # tilt keys are ignored with --assist
    info = _step(s, clock, 300)
    assert info["error_deg"] < 1.0
    s.press(KEY_SPACE)
    rec, rows = got[0]
    assert rec.success and rec.mode == "assisted" and np.isfinite(rows[-1][2])  # torque logged


def test_falling_behind_the_wall_clock_is_measured_and_flagged():
    s, clock, got = _session()
    s.press(KEY_ENTER)
    for _ in range(10):  # frames of 0.5 s: more than max_catchup_steps control steps each
        clock.t += 0.5
        assert s.advance() == TeleopConfig().max_catchup_steps
    clock.t += 0.001
    s.press(KEY_SPACE)
    rec = got[0][0]
    assert rec.sim_time_s == pytest.approx(10 * 8 * s.dt_s, abs=s.dt_s)
    assert rec.realtime_factor == pytest.approx(rec.sim_time_s / rec.time_s)
    assert rec.behind_real_time


def test_trial_log_appends_keeps_numbering_and_uses_eval_columns(tmp_path):
    s, clock, got = _session(trials=2)
    path = tmp_path / "lab" / "trials.csv"
    log = TR.TrialLog(path)
    s.on_record, s.first_trial = log.append, log.next_trial
    for _ in range(2):
        s.press(KEY_ENTER)
        _step(s, clock, 30)
        clock.t += 0.5
        s.press(KEY_SPACE if s.trial == 1 else KEY_BACKSPACE)
    again = TR.TrialLog(path)
    assert again.next_trial == 3
    later = TeleopSession(False, noise="ideal", first_trial=again.next_trial)
    assert later.trial == 3 and later.trial_seed == 2  # a continued file gets new scenes
    rows = list(csv.DictReader(path.open()))
    assert [r["trial"] for r in rows] == ["1", "2"]
    assert list(rows[0])[:2] == ["trial", "time_s"]
    assert rows[0]["outcome"] == "done" and rows[1]["outcome"] == "failed"
    assert rows[1]["reason"] == "given up by the operator" and rows[1]["success"] == "0"
    traj = list(csv.reader((path.parent / "trials_episodes" / "1.csv").open()))
    assert tuple(traj[0][:6]) == TR.R.CSV_COLUMNS and len(traj) == 32
    assert traj[1][2] == "" and traj[1][5] == "1"  # no torque in manual mode: empty, as eval


def test_trial_log_refuses_a_file_with_other_columns(tmp_path):
    old = tmp_path / "old.csv"
    old.write_text("trial,time_s\n1,8.0\n")
    with pytest.raises(InspectEnvError, match="columns"):
        TR.TrialLog(old)


def test_gamepad_mapping_dead_zone_and_bad_input():
    assert not gamepad_deflection([0.1, -0.1, 0.05, 0.0, -1.0, -1.0]).any()  # at rest
    d = gamepad_deflection([0.5, -1.0, 1.0, -0.6, -1.0, 1.0])
    assert np.allclose(d, [0.5, -1.0, 0.0, 0.6, 1.0, 1.0])
    assert not gamepad_deflection([]).any() and not gamepad_deflection([np.nan] * 6).any()


def test_depth_inset_helpers():
    n, f = 0.005, 2.0
    z = np.array([[0.1, 0.3], [1.0, 2.0]])
    c, d = -(f + n) / (f - n), -2 * f * n / (f - n)
    buf = -0.5 * d / z - (-0.5 * c - 0.5)  # the reversed-Z value of each depth
    back = _reversed_z_to_depth_m(buf, n, f)
    assert np.allclose(back[0], [0.1, 0.3], rtol=1e-5) and back[1, 1] == 0.0  # far plane: none
    lut = np.full((256, 3), 200, dtype=np.uint8)
    rgb = depth_colour(np.array([[0.0, 0.2]]), lut)
    assert rgb.dtype == np.uint8 and not rgb[0, 0].any() and (rgb[0, 1] == 200).all()


def test_report_compares_trials_with_table_one_and_the_controller(tmp_path, capsys):
    trials = [
        {"trial": "1", "time_s": "9.0", "outcome": "done", "success": "1", "seed": "0",
         "final_error_deg": "0.8", "behind_real_time": "0"},
        {"trial": "2", "time_s": "7.0", "outcome": "done", "success": "0", "seed": "1",
         "final_error_deg": "2.5", "behind_real_time": "1"},
        {"trial": "3", "time_s": "3.0", "outcome": "failed", "success": "0", "seed": "2",
         "reason": "surface lost from view", "final_error_deg": "", "behind_real_time": "0"},
    ]  # fmt: skip
    text = TR.build_report(trials, np.array([5.0, 5.5, math.inf]), "lab.csv")
    assert "| paper Table I (human) | 10 | 8.00 | 1.51 | 6.00 / 10.50 | not reported |" in text
    assert "| lab.csv: done trials | 2 | 8.00 | 1.41 | 7.00 / 9.00 | 1/2 within 1 deg |" in text
    assert "| controller, same seeds | 2 | 5.25 | 0.35 | 5.00 / 5.50 | 2/3 converged |" in text
    assert "surface lost from view: 1" in text and "trials 2" in text
    assert "these trials (within 1 deg) / controller 1.71; paper human / controller 1.52" in text
    bad = tmp_path / "bad.csv"
    bad.write_text("not,a,trials,file\n")
    assert main(["--report", str(bad)]) == 2
    assert "not a trials file" in capsys.readouterr().err


def test_report_of_a_times_only_file_needs_no_display_and_claims_no_accuracy(tmp_path):
    """The paper's own format (``trial,time_s``) holds no accuracy: none is claimed; and the
    report opens no window, so it runs where there is no display, importing no viewer."""
    path = tmp_path / "paper_format.csv"
    path.write_text("trial,time_s\n1,8.5\n2,7.0\n")
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    code = (
        "import sys; from inspect_env.cli import main; "
        f"rc = main(['teleop', '--report', {str(path)!r}]); "
        "assert not {'inspect_env.evaluation.teleop_view', 'mujoco.viewer', 'glfw'} & "
        "set(sys.modules), 'a viewer module was imported'; raise SystemExit(rc)"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert "| paper_format.csv: trials | 2 | 7.75 |" in done.stdout
    assert "not recorded (times only)" in done.stdout and "within 1 deg" not in done.stdout
    assert "controller, seeds 0-1 |" in done.stdout and "these trials (times only)" in done.stdout


def test_without_a_display_it_says_so_and_leaves_no_log(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.chdir(tmp_path)
    assert main(["--out", "t.csv", "--trials", "1"]) == 2
    assert "needs a display" in capsys.readouterr().err
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists() and not (tmp_path / "t.csv").exists()
    assert main(["--size", "huge"]) == 2 and main(["--trials", "0"]) == 2


def test_report_figure_from_recorded_trajectories(tmp_path):
    from inspect_env.envs.metrics import EpisodeTrace
    from inspect_env.evaluation.teleop_plot import load_trajectory, write_plot

    s, clock, _ = _session()
    log = TR.TrialLog(tmp_path / "lab.csv")
    s.on_record = log.append
    s.press(KEY_ENTER)
    _step(s, clock, 20)
    clock.t += 0.5
    s.press(KEY_SPACE)
    t, e = load_trajectory(log.episodes / "1.csv")
    assert t.size == 21 and e[0] == pytest.approx(30.0, abs=0.1)
    (tmp_path / "junk.csv").write_text("nothing here\n")
    assert load_trajectory(tmp_path / "junk.csv") is None
    assert load_trajectory(tmp_path / "missing.csv") is None
    n = 5
    trace = EpisodeTrace(
        t_s=np.arange(n) / 30, error_deg=np.linspace(30, 0, n), torque_nm=np.zeros(n),
        saturated=np.zeros(n, bool), linear_speed_mps=np.zeros(n),
        angular_speed_radps=np.zeros(n), perception_valid=np.ones(n, bool),
        error_base=np.zeros((n, 3)), termination_reason="",
    )  # fmt: skip
    rows = TR.load_trials(log.path)
    png = write_plot(tmp_path / "fig.png", rows, log.episodes, [trace], np.array([0.1]))
    assert png.stat().st_size > 10_000
