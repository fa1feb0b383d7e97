"""Tests of inspect_env.evaluation.harness (the ``inspect-env eval`` harness): output files and
keys, bad
input rejected before any episode, reproducibility, interrupted runs, saved SB3 models, and
the MuJoCo run against the 1-DOF reference model in the paper's two cases (about 2 s each)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from inspect_env.evaluation import harness as ev
from inspect_env.evaluation.report import CSV_COLUMNS, POSE_COLUMNS, load_human_trials

CONTROLLER_KEYS = {
    "m",
    "mu",
    "R",
    "d",
    "v_max",
    "theta_max_deg",
    "s",
    "zeta",
    "I_A",
    "b",
    "tau_max",
    "wn",
    "k1",
    "k2",
}
EPISODE_KEYS = {
    "seed",
    "initial_error_deg",
    "final_error_deg",
    "convergence_time_s",
    "overshoot_deg",
    "peak_linear_speed_mps",
    "peak_angular_speed_radps",
    "saturated_time_s",
    "success",
}


def _results(out: Path, scenario: str) -> dict:
    return json.loads((out / scenario / "results.json").read_text())


@pytest.fixture
def no_episodes(monkeypatch):
    """Fail the test if any episode starts (bad input must be caught before long work)."""

    def boom(*args, **kwargs):
        raise AssertionError("an episode ran although the input was bad")

    monkeypatch.setattr(ev, "rollout", boom)


def test_short_paper_15_run_writes_every_file(tmp_path, capsys):
    out = tmp_path / "run"
    argv = [
        "--scenario",
        "paper-15",
        "--episodes",
        "1",
        "--noise",
        "ideal",
        "--duration",
        "3",
        "--out",
        str(out),
    ]
    assert ev.main(argv) == 0
    r = _results(out, "paper-15")
    assert {"scenario", "policy", "controller", "episodes", "summary"} <= set(r)
    assert r["scenario"] == "paper-15" and r["policy"] == "admittance" and r["complete"]
    assert CONTROLLER_KEYS <= set(r["controller"]) and r["controller"]["theta_max_deg"] == 90.0
    (ep,) = r["episodes"]
    assert EPISODE_KEYS <= set(ep) and ep["seed"] == 0
    assert ep["initial_error_deg"] == pytest.approx(15.0, abs=1e-3)
    for key in ("mean", "sd", "median", "p90"):
        assert key in r["summary"]["final_error_deg"]
    with (out / "paper-15" / "episodes" / "0.csv").open() as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == CSV_COLUMNS + POSE_COLUMNS and len(rows) == 1 + 90  # 3 s at 30 Hz
    assert float(rows[1][1]) == pytest.approx(15.0, abs=1e-3)
    for png in ("error_torque.png", "velocity.png"):
        assert (out / "paper-15" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = (out / "report.md").read_text()
    assert "1-DOF" in report and "0.4 deg" in report
    assert "| paper-15 |" in capsys.readouterr().out  # the summary table is printed


def test_unknown_scenario_exits_with_a_message(tmp_path, capsys, no_episodes):
    out = tmp_path / "never"
    assert ev.main(["--scenario", "paper-16", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "unknown scenario 'paper-16'" in err and "paper-15" in err
    assert not out.exists()


@pytest.mark.parametrize("content", [None, b"not a zip at all", b"PK\x03\x04broken"])
def test_missing_or_corrupt_policy_exits_with_a_message(tmp_path, capsys, no_episodes, content):
    path = tmp_path / "model.zip"
    if content is not None:
        path.write_bytes(content)
    assert ev.main(["--policy", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "policy file" in err and str(path) in err
    assert ("not found" if content is None else "stable-baselines3") in err


def test_unwritable_output_folder_exits_with_a_message(tmp_path, capsys, no_episodes):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")  # a folder cannot be made under a file, whoever runs the test
    assert ev.main(["--scenario", "paper-15", "--out", str(blocker / "out")]) == 2
    assert "not writable" in capsys.readouterr().err


def test_bad_episode_count_exits(tmp_path, no_episodes):
    assert ev.main(["--episodes", "0", "--out", str(tmp_path)]) == 2
    assert ev.main(["--noise", "loud", "--out", str(tmp_path)]) == 2  # argparse's own check


def test_same_command_gives_the_same_numbers(tmp_path):
    runs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        argv = [
            "--scenario",
            "randomised",
            "--episodes",
            "2",
            "--duration",
            "1.5",
            "--seed",
            "7",
            "--no-plots",
            "--out",
            str(out),
        ]
        assert ev.main(argv) == 0
        runs.append(_results(out, "randomised"))
        assert (out / "randomised" / "episodes" / "8.csv").is_file()
    assert runs[0]["episodes"] == runs[1]["episodes"]
    assert runs[0]["summary"] == runs[1]["summary"]
    assert [e["seed"] for e in runs[0]["episodes"]] == [7, 8]


def test_interrupted_run_keeps_the_finished_episodes_valid(tmp_path, monkeypatch):
    real = ev.rollout
    calls = {"n": 0}

    def interrupt_second(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(ev, "rollout", interrupt_second)
    out = tmp_path / "run"
    argv = [
        "--workers",
        "1",  # in this process, where the patch applies
        "--scenario",
        "paper-15",
        "--episodes",
        "3",
        "--duration",
        "1",
        "--no-plots",
        "--out",
        str(out),
    ]
    assert ev.main(argv) == 130
    r = _results(out, "paper-15")  # strict JSON, parses
    assert len(r["episodes"]) == 1 and r["complete"] is False and r["episodes_planned"] == 3
    assert sorted(p.name for p in (out / "paper-15" / "episodes").iterdir()) == ["0.csv"]
    assert not list(out.rglob("*.tmp")) and (out / "report.md").is_file()
    report = (out / "report.md").read_text()
    assert "PARTIAL" in report and "paper-15 1 of 3 episodes" in report
    assert r["provenance"]["complete"] is False


def _tiny_model(tmp_path: Path) -> Path:
    """An untrained plain PPO over two observation keys of the env, saved as a .zip."""
    gym = pytest.importorskip("gymnasium")
    sb3 = pytest.importorskip("stable_baselines3")

    class Stub(gym.Env):
        observation_space = gym.spaces.Dict(
            {
                "error_cam": gym.spaces.Box(-np.pi, np.pi, (3,), np.float32),
                "perception_valid": gym.spaces.Box(0.0, 1.0, (1,), np.float32),
            }
        )
        action_space = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)

    path = tmp_path / "tiny.zip"
    sb3.PPO("MultiInputPolicy", Stub(), n_steps=16, batch_size=16, device="cpu").save(path)
    return path


def test_saved_sb3_model_runs_through_the_harness(tmp_path):
    path = _tiny_model(tmp_path)
    out = tmp_path / "run"
    argv = ["--scenario", "paper-15", "--episodes", "1", "--duration", "0.5", "--no-plots"]
    assert ev.main([*argv, "--policy", str(path), "--out", str(out)]) == 0
    r = _results(out, "paper-15")
    assert r["policy"]["algorithm"] == "PPO" and r["policy"]["residual"] is False
    report = (out / "report.md").read_text()  # the 1-DOF check is the paper's controller's
    assert f"Policy: PPO model ({path})" in report and "1-DOF" not in report
    assert "rms_vs_1dof_deg" not in r["episodes"][0]
    ep = r["episodes"][0]
    assert math.isfinite(ep["final_error_deg"]) and ep["saturated_time_s"] is None  # no torque


def test_image_flag_uses_the_rendered_depth_env(tmp_path):
    out = tmp_path / "run"
    argv = ["--scenario", "paper-15", "--episodes", "1", "--duration", "0.3", "--no-plots"]
    assert ev.main([*argv, "--image", "--out", str(out)]) == 0
    r = _results(out, "paper-15")
    assert r["env"]["image"] is True and r["env"]["options"]["include_depth"] is True


def test_perception_flag_runs_the_surrogate_and_refuses_it_with_an_image(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["--scenario", "paper-15", "--episodes", "1", "--duration", "0.5", "--no-plots"]
    assert ev.main([*argv, "--perception", "surrogate", "--out", str(out)]) == 0
    r = _results(out, "paper-15")
    assert r["env"]["error_model"]["perception_model"] == "surrogate"
    never = tmp_path / "never"
    assert ev.main([*argv, "--perception", "surrogate", "--image", "--out", str(never)]) == 2
    assert "drop --image" in capsys.readouterr().err and not never.exists()


@pytest.mark.parametrize("scenario", ["paper-15", "paper-40"])
def test_mujoco_run_agrees_with_the_1dof_reference(tmp_path, scenario):
    """Issue 6's check: with the camera error model off, RMS <= 1 deg over the run and the
    convergence times within 15 %."""
    out = tmp_path / scenario
    argv = [
        "--scenario",
        scenario,
        "--episodes",
        "1",
        "--noise",
        "ideal",
        "--no-plots",
        "--out",
        str(out),
    ]
    assert ev.main(argv) == 0
    (ep,) = _results(out, scenario)["episodes"]
    assert ep["rms_vs_1dof_deg"] <= 1.0
    assert ep["convergence_rel_diff_1dof"] <= 0.15
    assert ep["success"] and ep["convergence_time_s"] is not None
    assert load_human_trials().size == 10


def test_the_range_calibrated_controller_runs_through_the_harness(tmp_path):
    out = tmp_path / "run"
    argv = ["--scenario", "paper-15", "--episodes", "1", "--duration", "0.5", "--no-plots"]
    assert ev.main([*argv, "--policy", "admittance-rangecal", "--out", str(out)]) == 0
    assert _results(out, "paper-15")["policy"] == "admittance-rangecal"


@pytest.mark.parametrize("seed", ["-5", str(2**32 - 2)])
def test_seed_out_of_range_is_refused_and_leaves_no_folder(tmp_path, capsys, no_episodes, seed):
    out = tmp_path / "never"
    assert ev.main(["--seed", seed, "--scenario", "paper-15", "--out", str(out)]) == 2
    assert f"0..{2**32 - 1}" in capsys.readouterr().err and not out.exists()


def test_results_and_report_say_what_made_them(tmp_path):
    from inspect_env.core.provenance import git_state

    out = tmp_path / "run"
    argv = ["--scenario", "scan", "--episodes", "1", "--duration", "1", "--out", str(out)]
    assert ev.main([*argv, "--no-plots"]) == 0
    prov = _results(out, "scan")["provenance"]
    assert prov["command"] == "inspect-env eval " + " ".join(argv) + " --no-plots"
    assert prov["code"] == git_state() and prov["complete"] is True and prov["wall_s"] > 0
    assert {"mujoco", "gymnasium", "stable-baselines3", "torch", "open3d", "numpy"} <= set(
        prov["versions"]
    )
    assert prov["machine"]["cores_usable"] >= 1 and prov["machine"]["gl"]["renderer"]
    report = (out / "report.md").read_text()
    assert "## Provenance" in report and "Status: complete." in report
    # scan is judged while tracking: no paper comparison, no nan in its row
    (row,) = [line for line in report.splitlines() if line.startswith("| scan |")]
    assert "nan" not in row and "(while tracking)" in row
    assert "scan: judged on the error while tracking" in report
    # judged by version 2: the following condition, recorded so old results are told apart
    scan = _results(out, "scan")
    assert scan["judge_version"] == 2 and scan["min_follow_ratio"] == 0.5
    assert "following it (follow ratio >= 0.5, judge version 2; median follow ratio here" in report
    assert "follow_ratio" in scan["episodes"][0]
