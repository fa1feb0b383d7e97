"""``inspect-env eval --stress``: one-axis sweeps per policy, same seeds per level, the table,
the figures, and the levels as the env runs them."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from inspect_env.evaluation import harness, stress
from inspect_env.evaluation import parallel as P
from inspect_env.evaluation import sweep as S

TINY = ["--stress-levels", "2", "--stress-episodes", "1", "--duration", "0.5",
        "--perception", "surrogate", "--workers", "1", "--seed", "7", "--no-plots"]  # fmt: skip


def test_tiny_stress_writes_the_table_and_figures_with_the_levels_applied(tmp_path, capsys):
    out = tmp_path / "stress"
    argv = ["--stress", "servo_gain", "noise_scale", "--policy", "admittance",
            "--policy", "admittance-curvature", *[a for a in TINY if a != "--no-plots"],
            "--out", str(out)]  # fmt: skip
    assert harness.main(argv) == 0
    rows = list(csv.DictReader((out / "stress.csv").open()))
    assert len(rows) == 2 * 2 * 2  # axes x levels x policies
    assert {(r["axis"], float(r["level"])) for r in rows} == {
        ("servo_gain", 0.8), ("servo_gain", 1.2), ("noise_scale", 0.5), ("noise_scale", 3.0)
    }  # fmt: skip
    assert {r["policy"] for r in rows} == {"admittance", "admittance-curvature"}
    assert all(r["episodes"] == "1" for r in rows)
    report = (out / "report.md").read_text()
    assert "| servo gain | admittance | admittance-curvature |" in report
    assert "| 0.8 | " in report and "| 3 | " in report
    for axis in ("servo_gain", "noise_scale"):
        png = out / f"stress_{axis}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"![stress_{axis}](stress_{axis}.png)" in report

    spec = json.loads((out / "stress.json").read_text())
    stress_spec = stress.StressSpec(**{k: tuple(v) if isinstance(v, list) else v
                                       for k, v in spec.items()})  # fmt: skip
    groups = stress.groups_of(stress_spec, out)
    assert len(groups) == 4
    for group in groups:
        name = group.spec.params[0].partition("=")[0]
        seen = []
        for setting in group.settings:
            level = setting[name]
            env = P.make_env(S.job_of(group.spec, setting))
            try:
                env.reset(seed=7)
                if name == "servo_gain":  # the drawn gain is the level, every episode
                    assert env.cfg.servo.gain == (level, level)
                    assert env.episode.servo_gain == level
                    assert env.sim.servo.config.velocity_gain == level
                else:
                    assert env.cfg.depth_noise.scale == level
            finally:
                env.close()
            seen.append(level)
        assert len(set(seen)) == 2
        # the same seeds at every level, for every policy
        lines = [json.loads(x) for x in (group.out / "episodes.jsonl").read_text().splitlines()]
        assert sorted((r["setting"], r["seed"]) for r in lines) == [(0, 7), (1, 7)]


def test_resume_runs_nothing_twice(tmp_path, capsys):
    out = tmp_path / "s"
    argv = ["--stress", "mount_error_deg", "--policy", "admittance", *TINY, "--out", str(out)]
    assert harness.main(argv) == 0
    before = (out / "admittance" / "mount_error_deg" / "episodes.jsonl").read_text()
    capsys.readouterr()
    assert harness.main(argv) == 0
    assert "2 done, 0 to run" in capsys.readouterr().out
    assert (out / "admittance" / "mount_error_deg" / "episodes.jsonl").read_text() == before
    runs = json.loads((out / "provenance.json").read_text())["runs"]
    assert len(runs) == 2 and all(r["complete"] for r in runs)


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--stress", "gravity"], "unknown axis gravity"),
        (["--stress", "--scenario", "scan"], "drop --scenario"),
        (["--stress", "--stress-levels", "1"], "--stress-levels must be >= 2"),
        (["--stress", "--calibration", "cal.json"], "drop --calibration"),
    ],
)
def test_bad_stress_input_is_one_line_before_anything_runs(tmp_path, capsys, extra, needle):
    out = tmp_path / "never"
    assert harness.main([*extra, "--out", str(out)]) == harness.EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]
    assert not out.exists()


def test_default_policies_are_the_two_laws_and_every_shipped_zip_that_loads():
    specs, skipped = stress.default_policies()
    assert specs[:2] == ["admittance", "admittance-curvature"]
    shipped = {p.name for p in stress.shipped_policies()}
    assert shipped, "models/policies/ ships policies"
    ran = {spec.rsplit("/", 1)[-1] for spec in specs[2:]}
    assert ran | {name for name, _ in skipped} == shipped
    assert "residual_ppo.zip" in ran


def test_axes_cover_the_issue_ranges():
    want = {"servo_latency_s": (0.0, 0.1), "servo_gain": (0.8, 1.2),
            "mount_error_deg": (0.0, 2.0), "noise_scale": (0.5, 3.0)}  # fmt: skip
    for name, (lo, hi) in want.items():
        assert (stress.AXES[name].low, stress.AXES[name].high) == (lo, hi)
    assert stress.AXES["operator_speed_mps"].scenario == "scan"


def test_every_axis_level_is_what_the_env_draws():
    """No episode run: each axis's lowest and highest level as the env's episode draw has it."""
    import numpy as np

    spec = stress.StressSpec(tuple(stress.AXES), 2, 1, 11, "d405", None, "surrogate",
                             ("admittance",))  # fmt: skip
    for group in stress.groups_of(spec, Path("unused")):
        name = group.spec.params[0].partition("=")[0]
        axis = stress.AXES[name]
        assert [s[name] for s in group.settings] == [axis.low, axis.high]
        for setting in group.settings:
            level = setting[name]
            env = P.make_env(S.job_of(group.spec, setting))
            try:
                env.reset(seed=11)
                ep = env.episode
                if name in ("servo_latency_s", "servo_gain"):
                    drawn = getattr(ep, name)
                elif name == "noise_scale":
                    drawn = env.cfg.depth_noise.scale
                elif name == "operator_speed_mps":
                    drawn = env.cfg.operator.speed_mps
                else:
                    drawn = env.cfg.mount_error_deg
                assert drawn == pytest.approx(level), (name, level)
                if name == "mount_error_deg":  # the camera is mounted off by a drawn rotation
                    assert (np.linalg.norm(ep.mount_rotvec) > 0) == (level > 0)
            finally:
                env.close()
