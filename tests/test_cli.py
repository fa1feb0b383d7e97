"""Tests of the ``inspect-env`` command line as a tool: --version, help text and defaults on
every option of every subcommand, prog names, and teleop refusing to start without a display."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

from inspect_env.cli import main as cli
from inspect_env.cli import real
from inspect_env.core.cli_help import HelpFormatter
from inspect_env.evaluation import compare, harness, replay
from inspect_env.training import train, train_zoo

PARSERS = {
    "eval": harness.build_parser,
    "compare": compare.build_parser,
    "train": train_zoo.build_parser,
    "train --first-round": train.build_parser,
    "bridge": real._bridge_parser,
    "twin": real._twin_parser,
    "replay": replay.build_parser,
}  # teleop's options are reworked under issue 20


def test_version_is_the_installed_one(capsys) -> None:
    assert cli(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"inspect-env {metadata.version('inspect-env')}"


def test_top_level_help_lists_every_command_in_plain_text(capsys) -> None:
    assert cli(["--help"]) == 0
    text = capsys.readouterr().out
    assert "``" not in text and "--version" in text
    for name in ("eval", "compare", "teleop", "train", "bridge", "twin", "replay", "bench"):
        assert f"\n  {name} " in text
    assert cli([]) == 2 and "usage: inspect-env" in capsys.readouterr().err


@pytest.mark.parametrize("name", list(PARSERS))
def test_every_option_has_help_and_shows_its_default(name) -> None:
    parser = PARSERS[name]()
    assert parser.prog == f"inspect-env {name}"
    assert parser.formatter_class is HelpFormatter
    options = [a for a in parser._actions if a.option_strings and a.dest != "help"]
    assert options
    for action in options:
        assert action.help, f"{name} {action.option_strings} has no help text"
        if action.default is None or action.default is False or action.default == []:
            continue  # nothing to show: unset, or a flag that is off
        shown = HelpFormatter("x")._get_help_string(action) or ""
        assert "default" in shown, f"{name} {action.option_strings} hides its default"
    text = parser.format_help()
    assert "``" not in text and "lead" not in text


@pytest.mark.parametrize("what", ["controller", "perception", "env"])
def test_bench_help_shows_the_bench_options_under_its_own_name(what, capsys) -> None:
    assert cli(["bench", what, "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: inspect-env bench {what}") and "(default " in out
    assert cli(["bench", what, "--bogus"]) == 2
    assert f"inspect-env bench {what}: error" in capsys.readouterr().err


def test_teleop_without_a_display_exits_2_with_a_message(tmp_path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    script = Path(sys.executable).parent / "inspect-env"
    if not script.is_file():
        pytest.skip(f"no inspect-env script beside {sys.executable}")
    done = subprocess.run(
        [str(script), "teleop"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2 and "needs a display" in done.stderr
    assert "Traceback" not in done.stderr and list(tmp_path.iterdir()) == []


def test_help_formatter_leaves_unset_options_alone() -> None:
    p = argparse.ArgumentParser(formatter_class=HelpFormatter)
    p.add_argument("--flag", action="store_true", help="a flag")
    p.add_argument("--n", type=int, default=0, help="a count")
    p.add_argument("--m", type=int, default=3, help="m (default 3)")
    text = p.format_help()
    assert "a flag\n" in text and "a count (default: 0)" in text and "(default 3)\n" in text


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["bridge", "--robot", "127.0.0.9", "--duration", "-1"], "--duration must be in (0, "),
        (["bridge", "--robot", "127.0.0.9", "--v-max", "-1"], "--v-max must be in (0, 0.25] m/s"),
        (["bridge", "--robot", "127.0.0.9", "--seed", "-1"], "--seed must be >= 0"),
        (["bridge", "--robot", "127.0.0.9", "--watchdog-hz", "1"], "at least 2 Hz, got 1"),
        (["bridge", "--robot", "127.0.0.9", "--watchdog-hz", "20"], "half of --fps (15 Hz at 30"),
        (["bridge", "--robot", "127.0.0.9", "--watchdog-hz", "0"], "in (0, 500] Hz, got 0"),
        (
            ["bridge", "--robot", "127.0.0.9", "--servo", "moveit", "--watchdog-hz", "5"],
            "MoveIt Servo has its own",
        ),
        (["twin", "--seed", "-5"], "--seed must be >= 0, got -5"),
    ],
)
def test_bridge_and_twin_refuse_bad_numbers_before_connecting(argv, message, tmp_path, capsys):
    log = tmp_path / "run.jsonl"
    extra = ["--log", str(log)] if argv[0] == "bridge" else []
    assert cli([*argv, *extra]) == 2
    assert message in capsys.readouterr().err and not log.exists()


def test_a_bridge_refused_at_connect_logs_only_why(tmp_path, capsys):
    import json

    log = tmp_path / "run.jsonl"  # nothing listens on 127.0.0.9: refused at connect
    assert cli(["bridge", "--robot", "127.0.0.9", "--dry-run", "--log", str(log)]) == 2
    assert "refused before any motion" in capsys.readouterr().err
    (end,) = [json.loads(line) for line in log.read_text().splitlines()]
    assert end["event"] == "end" and end["exit_code"] == 2 and end["reason"] == "refused"
    assert "cannot reach the robot controller" in end["message"]
