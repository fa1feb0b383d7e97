"""The ``inspect-env`` command line (its help text is ``USAGE`` below)."""

from __future__ import annotations

import argparse
import os
import sys
from importlib import metadata

USAGE = """usage: inspect-env [--version] [--help] COMMAND [ARGS]

Commands:
  eval      evaluate one or more policies over the scenarios (the main job)
  compare   compare finished eval runs: metrics and paired differences on shared seeds
  sweep     evaluate the controller over a grid or random sample of parameter settings
  teleop    a person aligns the camera in a window of its own, timed like Table I
  train     train a residual policy with stable-baselines3
  dataset   write a policy's rollouts as a Minari dataset (offline RL, imitation)
  train-bc  clone a policy from a Minari dataset (behaviour cloning)
  bridge    run a policy on a real UR5e (or the twin) through ur_rtde
  twin      a loopback stand-in for a UR e-Series controller, backed by MuJoCo
  calibrate fit the sim's servo or depth error model to a recorded run (calib.yml)
  bench     benchmarks: controller, perception, env

inspect-env COMMAND --help describes each."""


def version() -> str:
    try:
        return metadata.version("inspect-env")
    except metadata.PackageNotFoundError:  # run from a checkout that is not installed
        return "unknown"


BENCHES = {
    "controller": "inspect_env.evaluation.bench_controller",
    "perception": "inspect_env.evaluation.bench_perception",
    "env": "inspect_env.evaluation.bench_env",
}


def _bench(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="inspect-env bench",
        description="Print benchmark figures, after the provenance of the run (commit, "
        "packages, machine). inspect-env bench WHAT --help lists each one's options.",
    )
    parser.add_argument("what", choices=list(BENCHES), help="which benchmark")
    if not argv or argv[0] not in BENCHES:  # --help, nothing, or a wrong name
        try:
            parser.parse_args(argv[:1])
        except SystemExit as exc:
            return int(exc.code or 0)
    import importlib

    from inspect_env.core.provenance import Provenance, summary_lines

    bench = importlib.import_module(BENCHES[argv[0]])
    prov = Provenance(["inspect-env", "bench", *argv], gl=not {"-h", "--help"} & set(argv))
    try:
        code = int(bench.main(argv[1:]) or 0)  # 1: a target missed, still a finished run
    except SystemExit as exc:  # --help, or argparse refused an option
        return int(exc.code or 0)
    print("\n".join(["provenance:", *summary_lines(prov.as_dict(complete=True))]))
    return code


def _eval(argv: list[str]) -> int:
    from inspect_env.evaluation.harness import main as run

    return int(run(argv) or 0)


def _compare(argv: list[str]) -> int:
    from inspect_env.evaluation.compare import main as run

    return run(argv)


def _sweep(argv: list[str]) -> int:
    from inspect_env.evaluation.sweep import main as run

    return int(run(argv) or 0)


def has_display() -> bool:
    """Whether a window can open: on Linux an X or Wayland display must be named."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _teleop(argv: list[str]) -> int:
    no_window = any(a in ("-h", "--help") or a.startswith("--report") for a in argv)
    if not has_display() and not no_window:
        # checked before MuJoCo's viewer starts, so no GLFW error and no MUJOCO_LOG.TXT
        print(
            "inspect-env teleop: needs a display for the MuJoCo viewer window (DISPLAY and "
            "WAYLAND_DISPLAY are unset); run it on a desktop session or with X forwarding",
            file=sys.stderr,
        )
        return 2
    from inspect_env.evaluation.teleop import main as run

    return int(run(argv) or 0)


def _train(argv: list[str]) -> int:
    from inspect_env.training.train import main as run

    return int(run(argv) or 0)


def _dataset(argv: list[str]) -> int:
    from inspect_env.evaluation.dataset import main as run

    return int(run(argv) or 0)


def _train_bc(argv: list[str]) -> int:
    from inspect_env.training.bc import main as run

    return int(run(argv) or 0)


def _bridge(argv: list[str]) -> int:
    from inspect_env.cli.real import bridge_main

    return int(bridge_main(argv) or 0)


def _calibrate(argv: list[str]) -> int:
    from inspect_env.cli.calibrate import main as run

    return run(argv)


def _twin(argv: list[str]) -> int:
    from inspect_env.cli.real import twin_main

    return int(twin_main(argv) or 0)


COMMANDS = {
    "eval": _eval,
    "compare": _compare,
    "sweep": _sweep,
    "teleop": _teleop,
    "train": _train,
    "dataset": _dataset,
    "train-bc": _train_bc,
    "bridge": _bridge,
    "twin": _twin,
    "calibrate": _calibrate,
    "bench": _bench,
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE, file=sys.stdout if argv else sys.stderr)
        return 0 if argv else 2
    if argv[0] in ("-V", "--version"):
        print(f"inspect-env {version()}")
        return 0
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        print(
            f"inspect-env: unknown command {command!r}; valid: {', '.join(COMMANDS)}",
            file=sys.stderr,
        )
        return 2
    return COMMANDS[command](rest)


if __name__ == "__main__":
    sys.exit(main())
