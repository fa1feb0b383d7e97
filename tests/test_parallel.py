"""Tests of the scale-out path of ``inspect-env eval``: the fault-tolerant process pool
(inspect_env.evaluation.pool), parallel episodes identical to the serial run, killed workers
retried, a repeatedly failing episode reported by seed (the same with one worker as with two),
SIGTERM ending like Ctrl-C, the GL the workers used, and the refusals of bad ``--workers`` /
``--ray`` values before anything is written. The Ray test starts a private local instance and
is skipped where Ray is not installed."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from inspect_env.evaluation import harness as ev
from inspect_env.evaluation import pool

HERE = Path(__file__).parent
SHORT = ["--scenario", "randomised", "--episodes", "3", "--duration", "1", "--seed", "5"]
SHORT += ["--no-plots"]


# --- the pool, on toy tasks (module-level: the workers import this module by name) -----------
def square_or_die(arg: tuple[int, str, str]) -> int:
    """``x * x``; dies by SIGKILL when ``mode`` is "once" (first try only) or "always"; raises
    when ``mode`` is "raise"."""
    x, mode, marker = arg
    if mode == "always" or (mode == "once" and _claim(marker)):
        os.kill(os.getpid(), signal.SIGKILL)
    if mode == "raise":
        raise ValueError(f"bad task {x}")
    return x * x


def _claim(marker: str) -> bool:
    try:
        os.close(os.open(marker, os.O_CREAT | os.O_EXCL))
    except FileExistsError:
        return False
    return True


def _run(tasks, workers=2, attempts=3):
    results, failures = {}, {}
    pool.run_tasks(
        square_or_die,
        tasks,
        workers,
        results.__setitem__,
        failures.__setitem__,
        attempts=attempts,
    )
    return results, failures


def test_pool_retries_the_task_of_a_killed_worker(tmp_path):
    marker = str(tmp_path / "crashed")
    tasks = [(k, (k, "once" if k == 3 else "", marker)) for k in range(6)]
    results, failures = _run(tasks)
    assert results == {k: k * k for k in range(6)} and failures == {}
    assert Path(marker).exists()  # the crash did happen


def test_pool_reports_a_task_that_always_kills_its_worker(tmp_path):
    tasks = [(k, (k, "always" if k == 2 else "", "")) for k in range(5)]
    t0 = time.monotonic()
    results, failures = _run(tasks)
    assert results == {k: k * k for k in range(5) if k != 2}
    assert list(failures) == [2] and failures[2].attempts == 3
    assert "SIGKILL" in failures[2].error
    assert time.monotonic() - t0 < 60  # it gave up; it did not hang


def test_pool_reports_an_exception_with_its_message():
    results, failures = _run([(k, (k, "raise" if k == 1 else "", "")) for k in range(3)], 1, 2)
    assert results == {0: 0, 2: 4}
    assert failures[1].attempts == 2 and failures[1].error == "ValueError: bad task 1"


# --- the eval harness ---------------------------------------------------------------------------
def _episodes(out: Path) -> list[dict]:
    return json.loads((out / "randomised" / "results.json").read_text())["episodes"]


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    assert ev.main([*SHORT, "--workers", "1", "--out", str(out)]) == 0
    return out


def test_two_workers_give_the_serial_results_and_csvs(serial, tmp_path):
    out = tmp_path / "w2"
    assert ev.main([*SHORT, "--workers", "2", "--out", str(out)]) == 0
    assert _episodes(out) == _episodes(serial)
    r = json.loads((out / "randomised" / "results.json").read_text())
    assert r["complete"] is True and [e["seed"] for e in r["episodes"]] == [5, 6, 7]
    for seed in (5, 6, 7):
        name = f"randomised/episodes/{seed}.csv"
        assert (out / name).read_text() == (serial / name).read_text()


def test_a_killed_worker_loses_nothing(serial, tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(HERE))
    monkeypatch.setenv("INSPECT_ENV_TEST_MARKER", str(tmp_path / "crashed"))
    out = tmp_path / "crash"
    argv = [*SHORT, "--workers", "2", "--policy", "fault_policies:CrashOnce", "--out", str(out)]
    assert ev.main(argv) == 0
    assert (tmp_path / "crashed").exists()
    assert _episodes(out) == _episodes(serial)


def test_an_episode_that_always_kills_its_worker_is_reported_by_seed(tmp_path, monkeypatch, capsys):
    monkeypatch.syspath_prepend(str(HERE))
    out = tmp_path / "dead"
    argv = [*SHORT, "--episodes", "2", "--workers", "2", "--retries", "1"]
    argv += ["--policy", "fault_policies:CrashAlways", "--out", str(out)]
    assert ev.main(argv) == ev.EXIT_FAILED
    err = capsys.readouterr().err
    assert "2 episodes failed 2 times (randomised seeds 5-6): worker died by signal SIGKILL" in err
    r = json.loads((out / "randomised" / "results.json").read_text())
    assert r["complete"] is False and r["episodes"] == []
    assert [(f["seed"], f["attempts"]) for f in r["failed_episodes"]] == [(5, 2), (6, 2)]
    assert r["provenance"]["machine"]["gl"]["backend"] == "none"  # image-free: nothing rendered


def _without_provenance(report: str) -> str:
    return report.split("## Provenance")[0]


FAILING = ["--scenario", "paper-15", "paper-40", "--episodes", "2", "--duration", "1"]
FAILING += ["--retries", "0", "--no-plots", "--policy", "fault_policies:RaiseAbove30Deg"]


def test_a_failing_episode_ends_the_same_with_one_and_two_workers(tmp_path, monkeypatch, capsys):
    """The one runner: an episode that raises is recorded by seed and the run goes on, in this
    process as on the pool; the files are the same, the report says PARTIAL and names it."""
    monkeypatch.syspath_prepend(str(HERE))
    outs = {}
    for workers in ("1", "2"):
        out = outs[workers] = tmp_path / f"w{workers}"
        assert ev.main([*FAILING, "--workers", workers, "--out", str(out)]) == ev.EXIT_FAILED
        err = capsys.readouterr().err
        assert "Traceback" not in err
        (line,) = [x for x in err.splitlines() if x.startswith("inspect-env eval: error:")]
        assert line.endswith(
            "2 episodes failed 1 time (paper-40 seeds 0-1): "
            "RuntimeError: injected failure: start error above 30 deg"
        )
        r40 = json.loads((out / "paper-40" / "results.json").read_text())
        assert r40["complete"] is False and r40["episodes"] == []
        assert [f["seed"] for f in r40["failed_episodes"]] == [0, 1]
        assert len(json.loads((out / "paper-15" / "results.json").read_text())["episodes"]) == 2
        report = (out / "report.md").read_text()
        assert "PARTIAL" in report and "paper-40 0 of 2 episodes (2 failed to run)" in report
        assert "| paper-40 | 0 (2 failed to run) | n/a |" in report
        assert not re.search(r"\bnan\b", report)
        assert "paper-40: seed 1 failed to run (1 try): RuntimeError: injected" in report
        assert "paper-40: every" not in report and "paper-15: 2 of 2 failed" in report
    for name in ("paper-15", "paper-40"):
        a, b = (json.loads((outs[w] / name / "results.json").read_text()) for w in ("1", "2"))
        a.pop("provenance"), b.pop("provenance")
        assert a == b
    assert _without_provenance((outs["1"] / "report.md").read_text()) == _without_provenance(
        (outs["2"] / "report.md").read_text()
    )


def test_an_error_outside_the_episodes_is_one_line_and_a_partial_report(tmp_path, capsys):
    from inspect_env.core.errors import ConfigError
    from inspect_env.evaluation import parallel

    real = parallel.make_env

    def refuse_paper_40(job):
        if job.scenario == "paper-40":
            raise ConfigError("paper-40's env refused (injected)")
        return real(job)

    out = tmp_path / "o"
    argv = ["--scenario", "paper-15", "paper-40", "--episodes", "1", "--duration", "0.5"]
    with pytest.MonkeyPatch.context() as m:
        m.setattr(parallel, "make_env", refuse_paper_40)
        assert ev.main([*argv, "--workers", "1", "--no-plots", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "inspect-env eval: error: paper-40's env refused (injected)" in err
    assert "Traceback" not in err
    assert "PARTIAL" in (out / "report.md").read_text()


@pytest.mark.parametrize("workers", ["1", "2"])
def test_sigterm_ends_like_ctrl_c(tmp_path, workers):
    """SIGTERM to the whole process group, as ``timeout`` and schedulers send it: the partial
    report, one line, exit 143, and no traceback from the parent or a worker."""
    out = tmp_path / "term"
    cli = Path(sys.executable).with_name("inspect-env")
    argv = [str(cli), "eval", "--scenario", "randomised", "--episodes", "40", "--duration", "1"]
    argv += ["--no-plots", "--workers", workers, "--out", str(out)]
    proc = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    t0 = time.monotonic()
    while not list((out / "randomised" / "episodes").glob("*.csv")):
        assert proc.poll() is None and time.monotonic() - t0 < 120, "no episode finished"
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == ev.EXIT_TERMINATED, stderr
    assert "Traceback" not in stderr and "BrokenPipeError" not in stderr
    lines = [x for x in stderr.replace("\r", "\n").splitlines() if "terminated" in x]
    assert lines == [f"terminated (SIGTERM): the finished episodes are in {out}"]
    r = json.loads((out / "randomised" / "results.json").read_text())
    assert r["complete"] is False and 1 <= len(r["episodes"]) < 40
    report = (out / "report.md").read_text()
    assert f"randomised {len(r['episodes'])} of 40 episodes" in report and "PARTIAL" in report


def test_an_image_run_records_the_gl_its_workers_used(tmp_path, monkeypatch):
    """The provenance names the GL the rendering processes used (here the workers), and says
    unknown when no episode came back to say it."""
    from inspect_env.evaluation.parallel import GL_UNKNOWN

    monkeypatch.syspath_prepend(str(HERE))
    base = ["--scenario", "paper-15", "--episodes", "1", "--duration", "0.5", "--image"]
    base += ["--no-plots", "--workers", "2", "--retries", "0"]
    assert ev.main([*base, "--out", str(tmp_path / "ok")]) == 0
    gl = json.loads((tmp_path / "ok" / "paper-15" / "results.json").read_text())["provenance"]
    assert gl["machine"]["gl"]["backend"] == os.environ.get("MUJOCO_GL", "egl")
    assert not gl["machine"]["gl"]["renderer"].startswith("unknown")
    argv = [*base, "--policy", "fault_policies:CrashAlways", "--out", str(tmp_path / "dead")]
    assert ev.main(argv) == ev.EXIT_FAILED
    r = json.loads((tmp_path / "dead" / "paper-15" / "results.json").read_text())
    assert r["provenance"]["machine"]["gl"] == GL_UNKNOWN


@pytest.mark.parametrize("flags", [["--workers", "0"], ["--retries", "-1"]])
def test_bad_scale_out_values_are_refused(tmp_path, flags, capsys):
    assert ev.main([*SHORT, *flags, "--out", str(tmp_path / "o")]) == ev.EXIT_BAD_INPUT
    assert "must be >= " in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_ray_missing_is_refused_with_the_install_command(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    assert ev.main([*SHORT, "--ray", "--out", str(tmp_path / "o")]) == ev.EXIT_BAD_INPUT
    assert "pip install 'inspect-env[ray]'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_an_unreachable_ray_address_fails_fast_and_writes_nothing(tmp_path, capsys):
    pytest.importorskip("ray", reason="Ray is an optional extra: pip install 'inspect-env[ray]'")
    t0 = time.monotonic()
    argv = [*SHORT, "--ray", "127.0.0.1:9", "--out", str(tmp_path / "o")]
    assert ev.main(argv) == ev.EXIT_BAD_INPUT
    assert time.monotonic() - t0 < 10
    assert "no Ray head answers at 127.0.0.1:9" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_ray_tasks_give_the_serial_results(serial, tmp_path):
    pytest.importorskip("ray", reason="Ray is an optional extra: pip install 'inspect-env[ray]'")
    out = tmp_path / "ray"
    assert ev.main([*SHORT, "--ray", "local", "--workers", "2", "--out", str(out)]) == 0
    assert _episodes(out) == _episodes(serial)
