"""Tests of ``inspect-env sweep`` (inspect_env.evaluation.sweep, sweep_params): parameter specs
parsed and refused with the valid names and ranges before anything runs, the Pareto front, the
nominal setting, resuming an interrupted sweep with no episode lost or run twice, the same
records on 1 and 2 workers, and the env's ``noise_scale``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from inspect_env.core.errors import ConfigError
from inspect_env.envs.config import make_config
from inspect_env.evaluation import parallel as P
from inspect_env.evaluation import sweep as S
from inspect_env.evaluation import sweep_params as SP
from inspect_env.scene.episode import RANDOMISED_NOISE_SCALES, sample_episode

TINY = ["--episodes", "2", "--duration", "0.5", "--seed", "3", "--no-plots"]
GRID = ["--param", "theta_max_deg=10,30", "--param", "servo_latency_s=0.01"]


def test_grid_and_random_specs_parse():
    assert SP.parse_values("s=0.5:0.9:5", "grid") == ("s", "list", (0.5, 0.6, 0.7, 0.8, 0.9))
    assert SP.parse_values("theta_max_deg=20,40", "grid") == ("theta_max_deg", "list", (20, 40))
    assert SP.parse_values("s=0.9:0.5", "random") == ("s", "range", (0.5, 0.9))
    assert SP.parse_values("negative_k2=keep,clamp", "random")[2] == ("keep", "clamp")
    assert SP.parse_values("perception_latency_frames=0:2:3", "grid")[2] == (0, 1, 2)


@pytest.mark.parametrize(
    ("text", "mode", "says"),
    [
        ("theta_max=20", "grid", "unknown sweep parameter 'theta_max'; valid:\n  theta_max_deg"),
        ("s=1.2", "grid", "s='1.2' is out of range; valid: (0, 1]"),
        ("s=0:0.5:3", "grid", "s='0' is out of range; valid: (0, 1]"),
        ("negative_k2=drop", "grid", "valid: {keep, clamp}"),
        ("zeta=fast", "grid", "not a number; valid: (0, 3]"),
        ("s=0.5:0.9", "grid", "LO:HI:N"),
        ("s=0.5:0.9:3", "random", "LO:HI in a random sweep"),
        ("perception_latency_frames=1.5", "grid", "[0, 5] integer"),
        ("s", "grid", "expected NAME=SPEC"),
    ],
)
def test_bad_specs_are_refused_with_the_valid_names_and_ranges(text, mode, says):
    with pytest.raises(ConfigError) as exc:
        SP.parse_values(text, mode)
    assert says in str(exc.value)


def test_pareto_front_keeps_exactly_the_undominated_points():
    pts = np.array([[1, 5], [2, 2], [3, 1], [3, 3], [1, 6], [np.nan, 0.0], [2, 2]])
    assert S.pareto_front(pts).tolist() == [True, True, True, False, False, False, True]


@pytest.fixture
def no_episodes(monkeypatch):
    def boom(task):
        raise AssertionError("an episode ran although the input was bad")

    monkeypatch.setattr(P, "run_episode_task", boom)


@pytest.mark.parametrize(
    "argv",
    [
        ["--param", "gain=2"],
        ["--param", "s=2"],
        [],
        ["--param", "operator_speed_mps=0.01"],  # randomised has no operator
        ["--param", "s=0.5", "--param", "s=0.6"],
        ["--param", "s=0.5", "--scenario", "nope"],
    ],
)
def test_bad_sweeps_exit_2_before_anything_runs_or_is_written(tmp_path, argv, no_episodes, capsys):
    out = tmp_path / "o"
    assert S.main([*argv, *TINY, "--out", str(out)]) == S.EXIT_BAD_INPUT
    assert "inspect-env sweep: error:" in capsys.readouterr().err and not out.exists()


def _spec(params, **kw):
    base = dict(mode="grid", params=tuple(params), samples=0, sample_seed=0)
    base.update(scenario="randomised", episodes=2, seed=0, noise="d405", duration_s=0.5)
    base.update(policy="admittance", **kw)
    return S.SweepSpec(**base)


def test_the_nominal_setting_is_marked_or_added():
    within = S.plan(_spec(["theta_max_deg=10,20", "s=0.75"]))
    assert [s.get(S.NOMINAL, False) for s in within] == [False, True]
    added = S.plan(_spec(["theta_max_deg=10,30"]))
    assert added[0] == {S.NOMINAL: True} and len(added) == 3


def test_random_settings_are_reproducible_and_in_range():
    spec = _spec(["s=0.5:0.9", "negative_k2=keep,clamp"], mode="random", samples=6, sample_seed=4)
    a, b = S.settings_of(spec), S.settings_of(spec)
    assert a == b and len(a) == 6
    assert all(0.5 <= s["s"] <= 0.9 and s["negative_k2"] in ("keep", "clamp") for s in a)


def _rows(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]


def _by_key(rows: list[dict]) -> dict:
    return {(r["setting"], r["seed"]): r["record"] for r in rows}


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    out = tmp_path_factory.mktemp("whole")
    assert S.main([*GRID, *TINY, "--workers", "1", "--out", str(out)]) == 0
    return out


def test_a_sweep_writes_its_table_csv_and_one_row_per_episode(whole):
    rows = _rows(whole)
    assert sorted((r["setting"], r["seed"]) for r in rows) == [
        (i, s) for i in range(3) for s in (3, 4)
    ]
    table = (whole / "sweep.md").read_text()
    assert "20.0 (nominal)" in table and "| 10.0 | 0.01 |" in table
    csv_text = (whole / "sweep.csv").read_text().splitlines()
    assert csv_text[0].startswith("setting,nominal,theta_max_deg,servo_latency_s,episodes")
    # the nominal setting keeps the scenario's latency range, reported as such
    assert csv_text[1].split(",")[2:4] == ["20.0", "0-0.02"]


def test_a_sweep_records_its_provenance(whole):
    (run,) = json.loads((whole / "provenance.json").read_text())["runs"]
    assert run["command"].startswith("inspect-env sweep --param") and run["complete"] is True
    assert run["versions"]["mujoco"] and run["machine"]["gl"]["backend"] == "none"
    tail = (whole / "sweep.md").read_text().split("## Provenance")[1]
    assert "- command: `inspect-env sweep --param" in tail and "complete" in tail


def test_an_interrupted_sweep_resumes_with_no_episode_lost_or_run_twice(
    whole, tmp_path, monkeypatch
):
    real, calls = P.run_episode_task, {"n": 0}

    def interrupt_fourth(task):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return real(task)

    out = tmp_path / "resumed"
    argv = [*GRID, *TINY, "--workers", "1", "--out", str(out)]
    monkeypatch.setattr(P, "run_episode_task", interrupt_fourth)
    assert S.main(argv) == S.EXIT_INTERRUPTED
    assert len(_rows(out)) == 3
    with (out / "episodes.jsonl").open("a") as f:
        f.write('{"setting": 1, "seed": 4, "rec')  # a line cut short by a kill
    monkeypatch.setattr(P, "run_episode_task", real)
    assert S.main(argv) == 0
    rows = _rows(out)
    assert len(rows) == 6 and len(_by_key(rows)) == 6  # each episode exactly once
    assert _by_key(rows) == _by_key(_rows(whole))
    table = (out / "sweep.md").read_text().split("## Provenance")[0]
    assert table == (whole / "sweep.md").read_text().split("## Provenance")[0]
    runs = json.loads((out / "provenance.json").read_text())["runs"]
    assert [r["complete"] for r in runs] == [False, True]  # the interrupted run, the resume


def test_a_folder_with_another_sweep_is_refused(whole, capsys):
    argv = ["--param", "theta_max_deg=10,40", *TINY, "--out", str(whole)]
    assert S.main(argv) == S.EXIT_BAD_INPUT
    assert "holds a different sweep (differs in: params)" in capsys.readouterr().err


def test_two_workers_give_the_same_records(whole, tmp_path):
    out = tmp_path / "w2"
    assert S.main([*GRID, *TINY, "--workers", "2", "--out", str(out)]) == 0
    assert _by_key(_rows(out)) == _by_key(_rows(whole))


def test_noise_scale_multiplies_the_drawn_error_scales():
    draws = {}
    for k in (1.0, 2.5):
        cfg = make_config("randomised", noise_scale=k)
        draws[k] = sample_episode(cfg, np.random.default_rng(11)).noise
    for name in RANDOMISED_NOISE_SCALES:
        assert math.isclose(getattr(draws[2.5], name), 2.5 * getattr(draws[1.0], name))
    fixed = make_config("paper", noise_scale=0.5)  # no per-episode draw: the preset's, halved
    assert sample_episode(fixed, np.random.default_rng(0)).noise.axial_scale == 0.5
    with pytest.raises(ConfigError, match="noise_scale"):
        make_config("randomised", noise_scale=-1.0)


@pytest.mark.slow
def test_a_sweep_killed_by_sigkill_resumes_to_the_same_episodes(whole, tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    cli = [str(Path(sys.executable).parent / "inspect-env"), "sweep", *GRID, *TINY]
    out = tmp_path / "killed"
    env = {**os.environ, "MUJOCO_GL": "egl"}
    proc = subprocess.Popen([*cli, "--workers", "2", "--out", str(out)], env=env,
                            start_new_session=True)  # fmt: skip
    jsonl = out / "episodes.jsonl"
    while proc.poll() is None and not (
        jsonl.is_file() and len(jsonl.read_text().splitlines()) >= 2
    ):
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the parent and its workers, mid-run
    proc.wait()
    assert 2 <= len(_rows(out)) < 6
    assert subprocess.run([*cli, "--workers", "2", "--out", str(out)], env=env).returncode == 0
    rows = _rows(out)
    assert len(rows) == 6 and _by_key(rows) == _by_key(_rows(whole))


def test_a_sweep_written_before_a_field_existed_resumes_at_its_default(tmp_path):
    """sweep.json from before ``image``, ``policy_env`` (the env a policy records) and
    ``depth_obs`` (``--depth-obs``) were added: the same sweep where they are at their
    defaults, another one where they are not."""
    from dataclasses import replace

    from inspect_env.evaluation.sweep_store import open_store

    spec = S.SweepSpec("grid", ("s=0.6",), 0, 0, "randomised", 1, 0, "d405", 0.5, "admittance")
    settings = [{"s": 0.6}]
    open_store(tmp_path, spec, settings)
    meta = tmp_path / "sweep.json"
    old = json.loads(meta.read_text())
    for key in ("image", "policy_env", "depth_obs"):
        del old["spec"][key]
    meta.write_text(json.dumps(old))
    assert open_store(tmp_path, spec, settings) == {}
    pixels = replace(spec, image=True, policy_env=(("depth_obs_source", "raycast"),))
    with pytest.raises(ConfigError, match="differs in: image, policy_env"):
        open_store(tmp_path, pixels, settings)
    with pytest.raises(ConfigError, match="differs in: depth_obs"):
        open_store(tmp_path, replace(spec, depth_obs="render"), settings)
    with pytest.raises(ConfigError, match="differs in: params"):
        open_store(tmp_path, replace(spec, params=("s=0.7",)), settings)
