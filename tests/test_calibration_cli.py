"""``--calibration FILE`` on ``inspect-env eval``, ``sweep`` and ``train``: the file's fitted
servo and depth terms reach the env each command builds (the one path of ``gym.make(...,
calibration=FILE)``), the results record the file (path, SHA-256, what was played), and a
missing or malformed file is refused in one line before anything is written."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
import yaml

from inspect_env.envs.calibration_file import write_block
from inspect_env.evaluation import harness
from inspect_env.evaluation import parallel as P
from inspect_env.evaluation import sweep as S

SERVO = {"latency_s": 0.047, "gain": 0.87, "time_constant_s": 0.033, "gain_std": 0.004}
TERMS = {"subpixel_px": 0.093, "random_hole_fraction": 0.0071, "correlated_sigma_px": 0.011}
PLAYED = {"latency_s": 0.047, "gain": 0.87, "time_constant_s": 0.033}


@pytest.fixture()
def calib(tmp_path: Path) -> Path:
    f = tmp_path / "calib.yml"
    write_block(f, "servo", SERVO)
    write_block(f, "depth", {"terms": TERMS, "report": []})
    return f


def _sha(f: Path) -> str:
    return hashlib.sha256(f.read_bytes()).hexdigest()


def _assert_plays(env, calib: Path) -> None:
    """``env`` (an ``InspectSurfaceEnv``) plays the file's servo and depth terms."""
    _, info = env.reset(seed=4)
    servo = env.sim.servo.config
    assert (servo.latency_s, servo.velocity_gain, servo.time_constant_s) == (0.047, 0.87, 0.033)
    noise = env.episode.noise
    for name, value in TERMS.items():
        assert getattr(noise, name) == value, name
    assert env.cfg.calibration == str(calib.resolve())
    assert info["calibration"]["sha256"] == _sha(calib)


def _assert_record(record: dict, calib: Path) -> None:
    assert record == {
        "path": str(calib.resolve()),
        "sha256": _sha(calib),
        "servo": PLAYED,
        "depth": TERMS,
    }


def _refused(capsys, run, out: Path, f: Path, words: str) -> None:
    """``run()`` exits 2 with one line on stderr naming the file ``f`` and ``words``; ``out``
    is not made."""
    assert run() == 2
    err = capsys.readouterr().err.strip()
    assert f"calibration {f.resolve()}: " in err and words in err, err
    assert len(err.splitlines()) == 1, err
    assert not out.exists()


BAD = [
    ("missing.yml", None, "cannot read it"),
    ("foreign.yml", "servo: {gain: 0.9}\n", "not an inspect-env-calibration file"),
    ("cut.yml", "format: inspect-env-calibration\nversion: 1\nservo: {gain: 0.", "not valid YAML"),
    (
        "range.yml",
        "format: inspect-env-calibration\nversion: 1\nservo: {latency_s: -1}\n",
        "latency_s",
    ),
]


def _bad_file(tmp_path: Path, name: str, text: str | None) -> Path:
    f = tmp_path / name
    if text is not None:
        f.write_text(text)
    return f


# --- eval --------------------------------------------------------------------------------------
def test_eval_plays_the_calibration_and_results_record_it(calib, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(calib.parent)  # a relative path is made absolute for the workers
    out = tmp_path / "ev"
    argv = ["--scenario", "paper-15", "--episodes", "1", "--duration", "0.3", "--workers", "1",
            "--no-plots", "--calibration", calib.name, "--out", str(out)]  # fmt: skip
    args = harness.build_parser().parse_args(argv)
    scenarios, policies, _ = harness._validate(args)
    ((job, episodes),) = harness.episode_jobs(policies["admittance"], scenarios, args, False)
    assert episodes == 1 and dict(job.env)["calibration"] == str(calib.resolve())
    env = P.make_env(job)
    try:
        _assert_plays(env, calib)
    finally:
        env.close()
    assert harness.main(argv) == 0
    results = json.loads((out / "paper-15" / "results.json").read_text())
    _assert_record(results["calibration"], calib)
    assert results["complete"] and len(results["episodes"]) == 1
    assert f"sha256 {_sha(calib)[:12]}" in (out / "report.md").read_text()


def test_eval_without_a_calibration_records_none(tmp_path) -> None:
    out = tmp_path / "ev"
    argv = ["--scenario", "paper-15", "--episodes", "1", "--duration", "0.2", "--workers", "1",
            "--no-plots", "--out", str(out)]  # fmt: skip
    args = harness.build_parser().parse_args(argv)
    scenarios, policies, _ = harness._validate(args)
    ((job, _),) = harness.episode_jobs(policies["admittance"], scenarios, args, False)
    assert job.env == ()  # default jobs as they were
    assert harness.main([*argv, "--overwrite"]) == 0
    assert json.loads((out / "paper-15" / "results.json").read_text())["calibration"] is None


def test_eval_raycast_and_calibration_both_reach_the_job(calib) -> None:
    argv = ["--scenario", "paper-15", "--raycast", "analytic", "--calibration", str(calib)]
    from inspect_env.training.policies import resolve_policy

    args = harness.build_parser().parse_args(argv)
    args.calibration = str(calib)
    sc = [harness.get_scenario("paper-15")]
    ((job, _),) = harness.episode_jobs(resolve_policy("admittance"), sc, args, False)
    assert job.env == (("calibration", str(calib)), ("raycast_method", "analytic"))


@pytest.mark.parametrize(("name", "text", "words"), BAD, ids=[b[0] for b in BAD])
def test_eval_refuses_a_bad_calibration_file_in_one_line(tmp_path, capsys, name, text, words):
    f, out = _bad_file(tmp_path, name, text), tmp_path / "ev"
    argv = ["--scenario", "paper-15", "--episodes", "1", "--calibration", str(f), "--out",
            str(out), "--workers", "1"]  # fmt: skip
    _refused(capsys, lambda: harness.main(argv), out, f, words)


# --- sweep -------------------------------------------------------------------------------------
def test_sweep_plays_the_calibration_and_sweep_json_records_it(calib, tmp_path) -> None:
    out = tmp_path / "sw"
    argv = ["--param", "theta_max_deg=20", "--scenario", "paper-15", "--episodes", "1",
            "--duration", "0.3", "--workers", "1", "--no-plots", "--calibration", str(calib),
            "--out", str(out)]  # fmt: skip
    spec = S._spec(S.build_parser().parse_args(argv))
    assert (spec.calibration, spec.calibration_sha256) == (str(calib.resolve()), _sha(calib))
    env = P.make_env(S.job_of(spec, {"theta_max_deg": 20.0}))
    try:
        _assert_plays(env, calib)
    finally:
        env.close()
    assert S.main(argv) == 0
    stored = json.loads((out / "sweep.json").read_text())
    _assert_record(stored["calibration"], calib)
    assert stored["spec"]["calibration_sha256"] == _sha(calib)
    # the same folder with the file changed is another sweep: refused, not mixed
    write_block(calib, "servo", {**SERVO, "gain": 0.91})
    assert S.main(argv) == 2


@pytest.mark.parametrize(("name", "text", "words"), BAD, ids=[b[0] for b in BAD])
def test_sweep_refuses_a_bad_calibration_file_in_one_line(tmp_path, capsys, name, text, words):
    f, out = _bad_file(tmp_path, name, text), tmp_path / "sw"
    argv = ["--param", "theta_max_deg=20", "--episodes", "1", "--calibration", str(f), "--out",
            str(out), "--workers", "1"]  # fmt: skip
    _refused(capsys, lambda: S.main(argv), out, f, words)


# --- train -------------------------------------------------------------------------------------
pytest.importorskip("stable_baselines3")


def _unwrapped(env):
    while hasattr(env, "env"):
        env = env.env
    return env


def test_train_plays_the_calibration_and_the_run_json_records_it(calib, tmp_path) -> None:
    from inspect_env.training import train_zoo

    out = tmp_path / "tr"
    argv = ["--timesteps", "100", "--n-envs", "1", "--eval-every", "1000", "--eval-episodes",
            "1", "--eval-s", "0.2", "--out", str(out), "--name", "t", "--calibration",
            str(calib), "--hyperparams", "n_epochs:1",
            "policy_kwargs:dict(net_arch=[8])"]  # fmt: skip
    args, hp = train_zoo.parse_args(argv)
    assert hp["env_kwargs"]["calibration"] == str(calib.resolve())
    assert hp["env_kwargs"]["perception_model"] == "surrogate"  # the file's env_kwargs kept
    env = train_zoo.make_env_fn(args, hp, 0, 0)()
    try:
        _assert_plays(_unwrapped(env), calib)
    finally:
        env.close()
    assert train_zoo.main(argv) == 0
    cfg = json.loads((out / "seed0" / "t.json").read_text())
    _assert_record(cfg["calibration"], calib)
    assert cfg["env"]["calibration"] == str(calib.resolve())  # the evaluation env too


def test_train_takes_calibration_from_the_yaml_env_kwargs(calib, tmp_path, monkeypatch) -> None:
    from inspect_env.training import train_zoo

    shipped = yaml.safe_load((train_zoo.HYPERPARAMS / "ppo_residual.yml").read_text())
    entry = shipped["InspectSurfaceLite-v1"]
    entry["env_kwargs"] = {**entry["env_kwargs"], "calibration": calib.name}
    f = tmp_path / "ppo_cal.yml"
    f.write_text(yaml.safe_dump(shipped))
    monkeypatch.chdir(calib.parent)  # as gym.make would read it: from the working folder
    args, hp = train_zoo.parse_args(["--config", str(f)])
    assert args.calibration == hp["env_kwargs"]["calibration"] == str(calib.resolve())
    env = train_zoo.make_env_fn(args, hp, 0, 0)()
    try:
        _assert_plays(_unwrapped(env), calib)
    finally:
        env.close()
    other = tmp_path / "other.yml"
    write_block(other, "servo", {"gain": 0.95})
    args, hp = train_zoo.parse_args(["--config", str(f), "--calibration", str(other)])
    assert hp["env_kwargs"]["calibration"] == str(other.resolve())  # the flag wins


def test_first_round_train_takes_the_flag_and_a_json_config(calib, tmp_path) -> None:
    from inspect_env.training import train

    config = tmp_path / "run.json"
    config.write_text(json.dumps({"calibration": str(calib), "timesteps": 100}))
    for argv in (["--first-round", "--calibration", str(calib)], ["--config", str(config)]):
        args = train.parse_args(argv)
        assert train.env_kwargs(args, training=True)["calibration"] == str(calib.resolve())
        env = train.make_env_fn(args, 0)()
        try:
            _assert_plays(_unwrapped(env), calib)
        finally:
            env.close()
        _assert_record(train.make_run_config(args, argv)["calibration"], calib)
    args = train.parse_args(["--first-round"])
    assert "calibration" not in train.env_kwargs(args, training=False)
    assert train.make_run_config(args, [])["calibration"] is None


@pytest.mark.parametrize(("name", "text", "words"), BAD, ids=[b[0] for b in BAD])
def test_train_refuses_a_bad_calibration_file_in_one_line(tmp_path, capsys, name, text, words):
    from inspect_env.training import train as first_round
    from inspect_env.training import train_zoo

    f, out = _bad_file(tmp_path, name, text), tmp_path / "tr"
    for main, extra in ((train_zoo.main, []), (first_round.main, ["--first-round"])):
        argv = [*extra, "--calibration", str(f), "--out", str(out)]
        _refused(capsys, lambda argv=argv, main=main: main(argv), out, f, words)
