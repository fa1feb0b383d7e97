"""The eval report's and plots' small honesty rules: no ratio of sds from too few episodes,
histogram bars with edges, learning curves that claim no mean or band for one seed."""

from __future__ import annotations

import json

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from inspect_env.envs import metrics as M  # noqa: E402
from inspect_env.evaluation import plots  # noqa: E402
from inspect_env.evaluation import report as R  # noqa: E402
from inspect_env.training.curves import curves_figure  # noqa: E402


def _human(times_s: list[float]) -> dict:
    return {"policy": "admittance", "episodes": [{"convergence_time_s": t} for t in times_s]}


@pytest.mark.parametrize("n", [1, 2, R.MIN_N_SD_RATIO - 1])
def test_no_ratio_of_sds_from_too_few_converged_episodes(n):
    line = R.human_section(_human([5.0 + 0.1 * k for k in range(n)]))[0]
    assert "(sd)." not in line and "identical episodes" not in line
    assert f"no ratio of the sds ({n} converged episode" in line and "too few" in line


def test_the_ratio_of_sds_is_given_from_enough_episodes():
    times = [5.0 + 0.1 * k for k in range(R.MIN_N_SD_RATIO)]
    line = R.human_section(_human(times))[0]
    human_sd = float(R.load_human_trials().std(ddof=1))
    assert f"{human_sd / np.std(times, ddof=1):.1f} (sd)." in line


def test_distribution_bars_have_edges(tmp_path, monkeypatch):
    figs = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: figs.append(fig) or path)
    eps = [{"final_error_deg": 0.1 * k, "convergence_time_s": 5.0 + 0.2 * k} for k in range(8)]
    plots.distributions("randomised", {"episodes": eps}, tmp_path / "d.png")
    for ax in figs[0].axes:
        bars = [p for p in ax.patches if p.get_height() > 0]
        assert bars and all(p.get_linewidth() > 0 and p.get_edgecolor()[3] > 0 for p in bars)
        assert all(p.get_edgecolor()[:3] != p.get_facecolor()[:3] for p in bars)


def _table(runs: int) -> dict[str, np.ndarray]:
    evals = np.arange(4, dtype=float)
    rows = np.stack([evals + k for k in range(runs)])
    return {"timesteps": rows * 0 + evals * 1000, "wall_s": rows * 0 + evals * 60,
            "success_rate": rows / 10, "median_convergence_s": 15 - rows}  # fmt: skip


@pytest.mark.parametrize("runs", [1, 3])
def test_curve_legend_and_band_say_what_the_seeds_support(runs):
    fig = curves_figure(_table(runs))
    labels = fig.axes[0].get_legend_handles_labels()[1]
    bands = [c for ax in fig.axes for c in ax.collections]
    if runs == 1:
        assert labels == ["1 seed (no spread to show)"] and not bands
    else:
        assert labels == ["mean of 3 seeds", "min-max"] and len(bands) == 4


def _header(name: str) -> dict:
    from types import SimpleNamespace

    from inspect_env.controllers.admittance import derived, scenario_controller
    from inspect_env.envs.config import make_config
    from inspect_env.scene.scenarios import get_scenario

    sc = get_scenario(name)
    env = SimpleNamespace(cfg=make_config(**sc.env_kwargs("d405", False)), calibration=None)
    controller = derived(scenario_controller(sc))
    return R.results_header(sc, "admittance", controller, env, 2, 0, sc.duration_s, False)


def test_scan_results_record_the_judge_version_and_the_following_bar():
    scan, static = _header("scan"), _header("randomised")
    assert scan["judge_version"] == 2 and scan["min_follow_ratio"] == 0.5
    assert "follow ratio >= 0.5" in scan["success_rule"]
    # a static scene's header is as before the following condition
    assert not {"judge_version", "min_follow_ratio", "success_error_deg"} & set(static)
    assert "follow" not in static["success_rule"]


def _scan_episode(seed: int, follow: float, err: float = 0.3, peak: float = 0.06) -> dict:
    return {
        "seed": seed, "surface_kind": "sphere", "initial_error_deg": 12.0,
        "termination_reason": "", "final_error_deg": err, "tracking_error_deg": err,
        "peak_linear_speed_mps": peak, "follow_ratio": follow,
        "success": follow >= 0.5 and err <= 2.0 and peak <= 0.105,
    }  # fmt: skip


def test_a_scan_failure_says_the_camera_did_not_follow_the_operator():
    r = {**_header("scan"), "episodes": [_scan_episode(1, 0.01), _scan_episode(2, 0.95, 3.1),
                                         _scan_episode(3, 0.97)]}  # fmt: skip
    lines = R.failures_section("scan", r)
    held = next(line for line in lines if "seed 1:" in line)
    assert "did not follow the operator (follow ratio under 0.5)" in held
    assert held.endswith("(follow ratio under 0.5); tracking error 0.30 deg, follow ratio 0.01")
    late = next(line for line in lines if "seed 2:" in line)
    assert "tracking error over 2 deg" in late and "did not follow" not in late
    assert not any("seed 3:" in line for line in lines)


def test_a_static_failure_line_is_as_before():
    e = {"seed": 4, "surface_kind": "plane", "initial_error_deg": 30.0,
         "termination_reason": "", "final_error_deg": 1.4, "tracking_error_deg": 1.2,
         "success": False}  # fmt: skip
    lines = R.failures_section("randomised", {**_header("randomised"), "episodes": [e]})
    assert lines[-1] == (
        "  - seed 4: plane, start 30.0 deg, final error 1.40 deg, tracking error 1.20 deg"
    )


def _scan_run(
    error_deg: float, peak_mps: float, follows: bool, operator: bool = True, termination: str = ""
) -> M.EpisodeTrace:
    n = 60  # 2 s at 30 Hz: the operator commands 4 cm of path when it moves
    u = np.zeros((n, 6))
    u[:, 0] = 0.02 if operator else 0.0
    return M.EpisodeTrace(
        t_s=np.arange(n) / 30.0, error_deg=np.full(n, error_deg), torque_nm=np.zeros(n),
        saturated=np.zeros(n, bool), linear_speed_mps=np.full(n, peak_mps),
        angular_speed_radps=np.zeros(n), perception_valid=np.ones(n, bool),
        error_base=np.zeros((n, 3)), termination_reason=termination,
        twist_cam=u.copy() if follows else np.zeros((n, 6)), operator_cmd=u,
    )  # fmt: skip


def _read_back(metrics: dict, surface: str, start_deg: float, termination: str) -> dict:
    """Episode 1's results.json record of these metrics, as the report reads it back."""
    e = {"seed": 1, "surface_kind": surface, "initial_error_deg": start_deg,
         "termination_reason": termination, **metrics}  # fmt: skip
    return json.loads(json.dumps(R.jsonable(e)))


@pytest.mark.parametrize(
    ("trace", "missed"),
    [
        (_scan_run(0.4, 0.02, follows=True), []),
        (_scan_run(0.4, 0.02, follows=False, operator=False), []),  # nothing to follow
        (_scan_run(3.0, 0.02, follows=True), ["tracking error over 2 deg"]),
        (_scan_run(0.4, 0.02, follows=False), ["did not follow the operator"]),
        (_scan_run(0.4, 0.3, follows=True), ["peak speed 0.300 m/s > 0.105 m/s"]),
        (_scan_run(3.0, 0.3, follows=False, termination="collision"),
         ["terminated: collision", "tracking error over 2 deg", "peak speed 0.300 m/s",
          "did not follow the operator"]),
    ],
)  # fmt: skip
def test_the_report_says_why_exactly_where_the_metric_judged_a_scan_episode_failed(trace, missed):
    """The episode's success (``metrics.episode_metrics``) and the report's reason (from its
    results.json record) come from one judgement: a failure names each part it missed, a
    success has no failure line."""
    r = _header("scan")
    m = M.episode_metrics(trace, 1 / 30, r["controller"]["v_max"], "tracking",
                          r["success_error_deg"], r["min_follow_ratio"])  # fmt: skip
    e = _read_back(m, "sphere", 12.0, trace.termination_reason)
    lines = R.failures_section("scan", {**r, "episodes": [e]})
    assert e["success"] == (not missed)
    if not missed:
        assert lines == [f"- scan: every episode succeeded ({r['success_rule']})."]
        return
    (line,) = [x for x in lines if "seed 1:" in x]
    why = R._why(e, r)
    assert why in line and why.count(", ") == len(missed) - 1
    for part in missed:
        assert part in why


@pytest.mark.parametrize(
    ("error_deg", "peak_mps", "termination", "missed"),
    [
        (0.31, 0.02, "", []),
        (0.31, 0.112, "", ["peak speed 0.112 m/s > 0.105 m/s"]),
        (0.31, 0.10504, "", ["peak speed 0.10504 m/s > 0.10500 m/s"]),  # 3 decimals: alike
        (1.04, 0.02, "", ["final error 1.04 deg"]),
        (1.04, 0.112, "", ["final error 1.04 deg", "peak speed 0.112 m/s > 0.105 m/s"]),
        (np.nan, 0.02, "", ["optical axis off the surface at the end"]),
        (0.31, 0.02, "collision", ["terminated: collision"]),
        (1.04, 0.112, "joint_limit",
         ["terminated: joint_limit", "final error 1.04 deg", "peak speed 0.112 m/s > 0.105 m/s"]),
    ],
)  # fmt: skip
def test_a_static_failure_line_names_exactly_what_the_metric_judged_it_missed(
    error_deg, peak_mps, termination, missed
):
    """A static scene's episode (judged on the final error) fails on what ``judgement`` says,
    and its report line names just that: a speed-only failure is not worded by its error."""
    r = _header("randomised")
    trace = _scan_run(error_deg, peak_mps, follows=False, operator=False, termination=termination)
    m = M.episode_metrics(trace, 1 / 30, r["controller"]["v_max"])  # the static judge
    e = _read_back(m, "plane", 30.0, termination)
    lines = R.failures_section("randomised", {**r, "episodes": [e]})
    assert e["success"] == (not missed)
    if not missed:
        assert lines == [f"- randomised: every episode succeeded ({r['success_rule']})."]
        return
    tracking = R.fmt(R.num(e["tracking_error_deg"]))
    assert lines[-1] == (
        f"  - seed 1: plane, start 30.0 deg, {', '.join(missed)}, tracking error {tracking} deg"
    )
