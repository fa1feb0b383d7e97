"""Tests of several policies in one ``inspect-env eval`` and of ``inspect-env compare``: the same
seeds for every policy, the paired table with its interval, the overlaid plots, the output
folder rules, and the paired statistics on known numbers (short runs: ~1 s episodes)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from inspect_env.cli import main as cli
from inspect_env.evaluation import compare as C
from inspect_env.evaluation import harness as ev

SHORT = ["--scenario", "paper-15", "--episodes", "3", "--duration", "1", "--workers", "1"]


@pytest.fixture(scope="module")
def two_policies(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cmp") / "both"
    argv = [*SHORT, "--policy", "admittance", "--policy", "admittance-rangecal", "--out", str(out)]
    assert ev.main([*argv, "--no-plots"]) == 0
    return out


def test_several_policies_run_on_the_same_seeds(two_policies: Path) -> None:
    runs = {
        p: json.loads((two_policies / p / "paper-15" / "results.json").read_text())
        for p in ("admittance", "admittance-rangecal")
    }
    seeds = [[e["seed"] for e in r["episodes"]] for r in runs.values()]
    assert seeds == [[0, 1, 2], [0, 1, 2]]
    assert [r["policy"] for r in runs.values()] == ["admittance", "admittance-rangecal"]
    assert all((two_policies / p / "report.md").is_file() for p in runs)
    text = (two_policies / "comparison.md").read_text()
    assert "| admittance | 0-2 | " in text and "| admittance-rangecal | 0-2 | " in text
    assert "admittance-rangecal - admittance, paired on shared seeds" in text
    a, b = ([e["final_error_deg"] for e in r["episodes"]] for r in runs.values())
    mean = sum(y - x for x, y in zip(a, b, strict=True)) / 3  # same seeds, paired
    assert f"  - final error: {mean:+.3f} deg [" in text and "n = 3" in text


def test_compare_cli_writes_the_table_and_overlaid_plots(two_policies: Path, tmp_path, capsys):
    out = tmp_path / "cmp"
    runs = [str(two_policies / "admittance"), str(two_policies / "admittance-rangecal")]
    assert cli(["compare", *runs, "--out", str(out)]) == 0
    text = (out / "comparison.md").read_text()
    assert text == capsys.readouterr().out.rstrip("\n") + "\n"
    assert "paired on shared seeds" in text and "bootstrap" in text
    assert (out / "paper-15_compare.png").read_bytes()[:4] == b"\x89PNG"
    # a folder of runs counts as each of them, and gives the same table
    assert cli(["compare", str(two_policies), "--out", str(tmp_path / "c2"), "--no-plots"]) == 0
    assert (tmp_path / "c2" / "comparison.md").read_text().split("## paper-15")[1] == text.split(
        "## paper-15"
    )[1].replace(str(out), str(tmp_path / "c2"))


def test_compare_refuses_bad_input_and_writes_nothing(two_policies: Path, tmp_path, capsys):
    out = tmp_path / "never"
    one = str(two_policies / "admittance")
    assert cli(["compare", one, "--out", str(out)]) == 2
    assert "at least two runs" in capsys.readouterr().err
    assert cli(["compare", one, str(tmp_path), "--out", str(out)]) == 2
    assert "holds no <scenario>/results.json" in capsys.readouterr().err
    assert cli(["compare", str(two_policies), "--out", str(two_policies), "--overwrite"]) == 2
    assert "holds one of the runs" in capsys.readouterr().err
    assert not out.exists() and (two_policies / "admittance" / "report.md").is_file()


def test_runs_with_no_scenario_in_common_are_refused_and_nothing_is_written(tmp_path, capsys):
    for run, scenario, policy in (("a", "paper-15", "admittance"), ("b", "paper-40", "other")):
        (tmp_path / run / scenario).mkdir(parents=True)
        (tmp_path / run / scenario / "results.json").write_text(json.dumps({"policy": policy}))
    out = tmp_path / "never"
    assert cli(["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no scenario is in two of the runs (admittance: paper-15; other: paper-40)" in err
    assert not out.exists()


def test_compare_help_prints_a_plain_percent_sign(capsys) -> None:
    assert cli(["compare", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "95 % bootstrap" in text and "%%" not in text


def test_paired_difference_on_known_numbers() -> None:
    base = {0: 5.0, 1: 6.0, 2: 7.0, 3: 8.0, 4: math.inf, 9: 1.0}
    other = {0: 3.0, 1: 4.0, 2: 5.0, 3: 6.0, 4: 2.0, 5: 2.0}
    p = C.paired_difference(base, other)
    assert p["n"] == 4 and p["n_dropped"] == 1  # seed 4 never converged in base; 5, 9 unshared
    assert p["mean"] == pytest.approx(-2.0) and p["ci"] == pytest.approx((-2.0, -2.0))
    assert p["rel"] == pytest.approx(-2.0 / 6.5)
    noisy = C.paired_difference({i: 5.0 for i in range(20)}, {i: 4.0 + (i % 3) for i in range(20)})
    lo, hi = noisy["ci"]
    assert lo < noisy["mean"] < hi and hi - lo < 1.0
    assert C.paired_difference({0: 1.0, 1: 2.0}, {0: 2.0, 1: 2.0})["ci"] is None  # < MIN_PAIRS
    assert C.paired_difference({0: 1.0}, {1: 1.0})["n"] == 0


def test_out_folder_is_refused_when_full_and_replaced_whole_with_overwrite(tmp_path, capsys):
    out = tmp_path / "run"
    argv = [*SHORT[:2], "--episodes", "1", "--duration", "0.5", "--no-plots", "--out", str(out)]
    assert ev.main(argv) == 0
    stray = out / "old_scenario" / "old.png"
    stray.parent.mkdir()
    stray.write_text("from an earlier run")
    assert ev.main(argv) == 2
    assert "not empty" in capsys.readouterr().err and stray.is_file()
    assert ev.main([*argv, "--overwrite"]) == 0
    assert not stray.parent.exists() and (out / "paper-15" / "results.json").is_file()
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("keep me")
    assert ev.main([*argv[:-1], str(foreign), "--overwrite"]) == 2
    assert "not an earlier inspect-env output" in capsys.readouterr().err
    assert (foreign / "thesis.tex").is_file()


def test_interrupted_comparison_keeps_what_finished_and_says_partial(tmp_path, monkeypatch):
    real, calls = ev.rollout, {"n": 0}

    def interrupt_fifth(*args, **kwargs):  # policy A: episodes 1-3; policy B: 4, then Ctrl-C
        calls["n"] += 1
        if calls["n"] == 5:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(ev, "rollout", interrupt_fifth)
    out = tmp_path / "both"
    argv = [*SHORT, "--policy", "admittance", "--policy", "admittance-rangecal"]
    assert ev.main([*argv, "--no-plots", "--out", str(out)]) == 130
    assert "Status: complete." in (out / "admittance" / "report.md").read_text()
    assert "PARTIAL" in (out / "admittance-rangecal" / "report.md").read_text()
    text = (out / "comparison.md").read_text()
    assert "admittance-rangecal - admittance" in text and "n = 1" in text
    (line,) = [x for x in text.splitlines() if x.startswith("- **admittance-rangecal**")]
    assert "PARTIAL" in line


def test_runs_judged_by_different_success_rules_are_flagged(two_policies: Path) -> None:
    """A scan run from before the following condition (judge version 1, no key) beside one
    judged by version 2: the success counts mean different things, and the section says so."""
    old, new = (
        json.loads((two_policies / p / "paper-15" / "results.json").read_text())
        for p in ("admittance", "admittance-rangecal")
    )
    same = C.scenario_section("paper-15", {"old": {"paper-15": old}, "new": {"paper-15": new}})
    assert not any("different success rules" in line for line in same)
    new = {**new, "judge_version": 2, "success_rule": old["success_rule"] + ", follow ratio >= 0.5"}
    lines = C.scenario_section("paper-15", {"old": {"paper-15": old}, "new": {"paper-15": new}})
    (line,) = [line for line in lines if "different success rules" in line]
    assert f"old version 1 ({old['success_rule']})" in line
    assert "new version 2 (" in line and "follow ratio >= 0.5)" in line
