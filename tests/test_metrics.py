"""Tests of inspect_env.envs.metrics, the scenarios and the shipped human
data."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from inspect_env.controllers.admittance import scenario_controller
from inspect_env.core.errors import ConfigError
from inspect_env.core.frames import rotvec_to_matrix
from inspect_env.envs import metrics as M
from inspect_env.envs.config import make_config
from inspect_env.evaluation.report import load_human_trials
from inspect_env.scene.scenarios import (
    DEFAULT_SCENARIOS,
    MIN_FOLLOW_RATIO,
    PART_SCAN_MIN_FOLLOW_RATIO,
    SCENARIOS,
    get_scenario,
)

DT = 1.0 / 30.0


def test_final_error_is_the_mean_of_the_last_ten_samples():
    e = np.arange(100, dtype=float)
    assert M.final_error_deg(e) == pytest.approx(np.mean(np.arange(90, 100)))
    assert M.final_error_deg([2.0, 4.0]) == 3.0  # shorter than 10: all of it
    assert math.isnan(M.final_error_deg([1.0] * 20 + [math.nan]))  # axis left the surface


def test_convergence_time_is_the_last_entry_into_the_band():
    t = DT * np.arange(10)
    e = np.array([5, 3, 0.5, 2, 0.9, 0.8, 1.0, 0.2, 0.1, 0.0])  # dips in at 2, leaves at 3
    assert M.convergence_time_s(t, e) == pytest.approx(t[4])
    assert M.convergence_time_s(t, np.zeros(10)) == 0.0
    assert M.convergence_time_s(t, np.r_[np.zeros(9), 1.5]) == math.inf  # never converged
    e_nan = np.r_[np.zeros(5), math.nan, np.zeros(4)]  # NaN counts as outside the band
    assert M.convergence_time_s(t, e_nan) == pytest.approx(t[6])
    with pytest.raises(ConfigError, match="differ in length"):
        M.convergence_time_s(t, e[:5])


def test_error_vector_base_is_the_rotation_vector_onto_minus_n():
    n = np.array([0.0, 0.0, 1.0])  # surface facing up; aligned camera looks down
    for angle_deg, axis in ((10.0, [1, 0, 0]), (35.0, [0.6, 0.8, 0])):
        R = rotvec_to_matrix(np.radians(angle_deg) * np.asarray(axis, float))
        z = R @ np.array([0.0, 0.0, -1.0])
        e = M.error_vector_base(z, n)[0]
        assert np.degrees(np.linalg.norm(e)) == pytest.approx(angle_deg)
        # Rotating z by e brings it onto -n, and e is perpendicular to the optical axis.
        assert rotvec_to_matrix(e) @ z == pytest.approx(-n, abs=1e-12)
        assert abs(e @ z) < 1e-12
    assert np.all(M.error_vector_base([0, 0, -1], n) == 0.0)
    assert np.all(np.isnan(M.error_vector_base([0, 0, -1], [np.nan] * 3)))


def test_error_vector_base_ignores_camera_roll():
    """Roll about the optical axis is the operator's freedom: z does not change, nor does e."""
    n = np.array([0.1, -0.2, 1.0])
    R = rotvec_to_matrix([0.3, 0.1, 0.0])
    rolled = R @ rotvec_to_matrix([0.0, 0.0, 1.2])
    assert M.error_vector_base(rolled[:, 2], n) == pytest.approx(M.error_vector_base(R[:, 2], n))


def _decay_along(axis, angles_deg):
    return np.radians(np.asarray(angles_deg))[:, None] * np.asarray(axis, float)[None, :]


def test_overshoot_is_the_largest_excursion_past_zero_along_the_initial_axis():
    axis = np.array([0.0, 1.0, 0.0])
    assert M.overshoot_deg(_decay_along(axis, [15, 8, 3, 1, 0.1, 0.0])) == 0.0
    assert M.overshoot_deg(_decay_along(axis, [15, 5, -2.0, -0.5, 0.0])) == pytest.approx(2.0)
    # A perpendicular error (say from a curved surface) is not overshoot.
    e = np.vstack([_decay_along(axis, [10, 0.0]), [[np.radians(3.0), 0.0, 0.0]]])
    assert M.overshoot_deg(e) == pytest.approx(0.0, abs=1e-12)
    assert M.overshoot_deg(np.zeros((5, 3))) == 0.0  # started aligned
    e_nan = np.vstack([_decay_along(axis, [10, -1.0]), [[np.nan] * 3]])
    assert M.overshoot_deg(e_nan) == pytest.approx(1.0)


def test_peak_saturated_time_and_tracking_error():
    assert M.peak([0.1, math.nan, 0.3]) == 0.3
    assert math.isnan(M.peak([math.nan]))
    assert M.saturated_time_s([True] * 12 + [False] * 5, DT) == pytest.approx(12 * DT)
    t = DT * np.arange(8)
    e = np.array([9.0, 4.0, 0.8, 1.5, 1.1, 0.9, math.nan, 0.7])
    assert M.tracking_error_deg(t, e) == pytest.approx(np.mean([0.8, 1.5, 1.1, 0.9, 0.7]))
    # never in the band: the second half
    assert M.tracking_error_deg(t, np.full(8, 3.0)) == pytest.approx(3.0)


@pytest.mark.parametrize(
    ("terminated", "error", "speed", "ok"),
    [
        (False, 0.5, 0.1, True),
        (True, 0.5, 0.05, False),
        (False, 1.01, 0.05, False),
        (False, math.nan, 0.05, False),
        (False, 0.5, 0.104, True),
        (False, 0.5, 0.106, False),
    ],
)
def test_success_rule(terminated, error, speed, ok):
    assert M.judgement(terminated, error, speed, v_max_mps=0.1).success is ok


def test_the_speed_limit_the_report_prints_is_the_one_the_rule_judges():
    limit = M.speed_limit_mps(0.1)
    assert limit == pytest.approx(0.105)
    assert M.judgement(False, 0.5, limit, 0.1).success
    assert M.judgement(False, 0.5, math.nextafter(limit, 1.0), 0.1).missed == ("speed",)


def test_summary_of_the_human_trials_matches_the_paper():
    human = load_human_trials()
    assert human.tolist() == [10.5, 6.5, 6.2, 8.4, 7.5, 8.2, 10.0, 8.2, 6.0, 8.5]
    s = M.summarise(human)
    assert round(s.mean, 1) == 8.0 and round(s.sd, 1) == 1.5  # sample sd, as the paper
    assert s.median == pytest.approx(8.2) and s.p90 == pytest.approx(10.05)
    assert (s.n, s.n_missing) == (10, 0)


def test_summary_counts_missing_values_and_handles_one_sample():
    s = M.summarise([1.0, math.inf, 3.0, math.nan])
    assert (s.mean, s.n, s.n_missing) == (2.0, 2, 2)
    one = M.summarise([4.0])
    assert one.mean == 4.0 and math.isnan(one.sd)
    assert M.summarise([]).n == 0


def test_summarise_episodes_success_rate():
    eps = [{"success": True, "final_error_deg": 0.2}, {"success": False, "final_error_deg": 2.0}]
    s = M.summarise_episodes(eps)
    assert s["success_rate"] == 0.5 and s["n_success"] == 1
    assert s["final_error_deg"]["mean"] == pytest.approx(1.1)
    assert "rms_vs_1dof_deg" not in s


def test_scenarios_match_the_paper_cases_and_build_valid_env_configs():
    assert scenario_controller(get_scenario("paper-15")).theta_max_deg == 90.0
    assert scenario_controller(get_scenario("paper-40")).theta_max_deg == 20.0
    assert get_scenario("randomised").default_episodes == 50
    assert set(DEFAULT_SCENARIOS) == {"paper-15", "paper-40", "human-30", "randomised"}
    for sc in SCENARIOS.values():
        kwargs = sc.env_kwargs("d405", include_depth=False)
        cfg = make_config(kwargs.pop("preset"), **kwargs)
        assert cfg.noise == "d405" and not cfg.include_depth
    assert make_config("paper", initial_error_deg=(30.0, 30.0)).surface_kinds == ("plane",)
    with pytest.raises(ConfigError, match="valid: paper-15"):
        get_scenario("paper-16")


def _scan_trace(error_deg, standoff_m, twist_cam, operator_cmd):
    n = len(error_deg)
    return M.EpisodeTrace(
        t_s=DT * np.arange(n),
        error_deg=np.asarray(error_deg, dtype=float),
        torque_nm=np.zeros(n),
        saturated=np.zeros(n, dtype=bool),
        linear_speed_mps=np.zeros(n),
        angular_speed_radps=np.zeros(n),
        perception_valid=np.ones(n, dtype=bool),
        error_base=np.zeros((n, 3)),
        standoff_m=np.asarray(standoff_m, dtype=float),
        twist_cam=np.asarray(twist_cam, dtype=float),
        operator_cmd=np.asarray(operator_cmd, dtype=float),
    )


def test_tracking_metrics_from_the_convergence_on():
    e = [9.0, 4.0, 0.8, 1.5, 2.5, 0.9, math.nan]
    s = [0.3, 0.31, 0.302, 0.299, 0.301, math.nan, 0.3]
    u = np.zeros((7, 6))
    u[:, 0] = 0.02  # the operator scans along x and rolls at 0.1 rad/s
    u[:, 5] = 0.1
    tw = u.copy()
    tw[4, 0] = 0.025  # executed: 5 mm/s faster on one step, the roll 0.05 rad/s short on another
    tw[6, 5] = 0.05
    m = M.tracking_metrics(_scan_trace(e, s, tw, u))
    window = np.array([0.8, 1.5, 2.5, 0.9, M.MISSING_ERROR_DEG])  # from the first sample <= 1 deg
    assert m["tracking_p95_error_deg"] == pytest.approx(np.percentile(window, 95))
    assert m["within_1deg_share"] == pytest.approx(2 / 5)
    assert m["within_2deg_share"] == pytest.approx(3 / 5)
    assert m["standoff_error_mm"] == pytest.approx(1e3 * np.mean([0.002, 0.001, 0.001, 0.0]))
    # command k against the twist at k + 1: steps 2..5 -> twists 3..6
    assert m["operator_tracking_mps"] == pytest.approx((0.005 + 0.05 * 0.3) / 4)


def test_tracking_metrics_without_standoff_or_twists_are_nan():
    n = 5
    empty = M.EpisodeTrace(
        DT * np.arange(n), np.full(n, 0.5), np.zeros(n), np.zeros(n, bool), np.zeros(n),
        np.zeros(n), np.ones(n, bool), np.zeros((n, 3)),
    )  # fmt: skip
    m = M.tracking_metrics(empty)
    assert m["within_1deg_share"] == 1.0
    assert math.isnan(m["standoff_error_mm"]) and math.isnan(m["operator_tracking_mps"])


def test_scan_sweep_scenarios():
    assert get_scenario("scan").default_episodes >= 30
    speeds = {n: dict(get_scenario(n).env_options)["operator"]["speed_mps"] for n in
              ("scan-slow", "scan", "scan-fast")}  # fmt: skip
    assert speeds == {"scan-slow": 0.01, "scan": 0.02, "scan-fast": 0.05}
    for r in (0.05, 0.1, 0.2, 0.5):
        sc = get_scenario(f"scan-r{r:g}")
        assert sc.judge == "tracking" and dict(sc.env_options)["radius_m"] == (r, r)


def _operator_scan(n: int = 90, share: float = 1.0, speed: float = 0.02) -> M.EpisodeTrace:
    """An aligned scan (error 0.5 deg throughout) of ``n`` steps: the operator commands
    ``speed`` along camera x, then along y (a raster turn), and rolls; the camera's lateral
    velocity is ``share`` of the command, one step later (the servo), with its own 3 mm/s orbit
    across the command."""
    u = np.zeros((n, 6))
    u[: n // 2, 0] = speed
    u[n // 2 :, 1] = -speed
    u[:, 5] = 0.1
    tw = np.zeros((n, 6))
    tw[1:] = share * u[:-1]
    tw[1:, 1] += np.where(u[:-1, 0] != 0.0, 0.003, 0.0)  # across x while the command is x
    tw[1:, 0] += np.where(u[:-1, 1] != 0.0, 0.003, 0.0)
    tw[:, 5] = 0.1
    return _scan_trace(np.full(n, 0.5), np.full(n, 0.3), tw, u)


def test_follow_ratio_is_the_share_of_the_commanded_path_travelled_along_it():
    assert M.follow_ratio(_operator_scan(share=1.0), DT) == pytest.approx(1.0)
    assert M.follow_ratio(_operator_scan(share=0.4), DT) == pytest.approx(0.4)
    # held still: its orbit across the command is no travel along it
    assert M.follow_ratio(_operator_scan(share=0.0), DT) == pytest.approx(0.0)
    assert M.follow_ratio(_operator_scan(share=-1.0), DT) == pytest.approx(-1.0)


def test_follow_ratio_counts_from_the_convergence_on():
    trace = _operator_scan(share=1.0)
    e = trace.error_deg.copy()
    e[:45] = 5.0  # the first half converging: not judged
    tw = trace.twist_cam.copy()
    tw[:46, :2] = 0.0  # the camera still while converging, then it follows
    late = dataclasses.replace(trace, error_deg=e, twist_cam=tw)
    assert M.follow_ratio(late, DT) == pytest.approx(1.0)


def test_follow_ratio_is_nan_with_nothing_to_follow():
    # 0.02 m/s for 14 steps is 9.3 mm of commanded path: under FOLLOW_MIN_PATH_M
    assert math.isnan(M.follow_ratio(_operator_scan(n=15, share=0.0), DT))
    assert M.follow_ratio(_operator_scan(n=17, share=0.0), DT) == pytest.approx(0.0)
    still = _operator_scan(speed=0.0)
    assert math.isnan(M.follow_ratio(still, DT))
    no_twists = dataclasses.replace(still, twist_cam=np.empty((0, 6)))
    assert math.isnan(M.follow_ratio(no_twists, DT))


def _scan_metrics(trace: M.EpisodeTrace, scenario: str = "scan") -> dict:
    sc = get_scenario(scenario)
    v_max = scenario_controller(sc).v_max_mps
    return M.episode_metrics(trace, DT, v_max, sc.judge, sc.success_error_deg, sc.min_follow_ratio)


@pytest.mark.parametrize("scenario", ["scan", "scan-fast", "scan-r0.05", "part-scan"])
def test_a_scan_held_still_under_a_moving_operator_fails(scenario):
    """The camera aligned at 0.5 deg but not going with the operator: judged version 1 (error,
    speed, termination only), this succeeded."""
    bar = get_scenario(scenario).min_follow_ratio
    assert bar == (PART_SCAN_MIN_FOLLOW_RATIO if scenario == "part-scan" else MIN_FOLLOW_RATIO)
    still = _scan_metrics(_operator_scan(share=0.0), scenario)
    assert still["tracking_error_deg"] == pytest.approx(0.5) and not still["success"]
    assert still["follow_ratio"] == pytest.approx(0.0)
    followed = _scan_metrics(_operator_scan(share=1.0), scenario)
    assert followed["success"] and followed["follow_ratio"] == pytest.approx(1.0)


@pytest.mark.parametrize("scenario", ["scan", "part-scan"])
def test_the_following_bar_edge(scenario):
    bar = get_scenario(scenario).min_follow_ratio
    assert _scan_metrics(_operator_scan(share=bar + 0.01), scenario)["success"]
    assert not _scan_metrics(_operator_scan(share=bar - 0.01), scenario)["success"]
    assert M.judgement(False, 0.5, 0.05, 0.1, 2.0, follow=0.5, min_follow=0.5).success
    assert not M.judgement(False, 0.5, 0.05, 0.1, 2.0, follow=0.4999, min_follow=0.5).success
    # not judged: no bar, or nothing to follow (NaN)
    assert M.judgement(False, 0.5, 0.05, 0.1, 2.0, follow=0.0, min_follow=None).success
    assert M.judgement(False, 0.5, 0.05, 0.1, 2.0, follow=math.nan, min_follow=0.5).success


def test_static_scenes_have_no_following_condition_and_no_follow_record():
    for name in ("paper-15", "paper-40", "human-30", "randomised", "part"):
        assert get_scenario(name).min_follow_ratio is None
    m = M.episode_metrics(_operator_scan(share=0.0), DT, 0.1, "final", 1.0)
    assert m["success"] and "follow_ratio" not in m


def test_the_following_bar_is_a_checked_option():
    with pytest.raises(ConfigError, match="min_follow_ratio must lie in"):
        dataclasses.replace(get_scenario("scan"), min_follow_ratio=1.5)
