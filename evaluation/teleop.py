"""``inspect-env teleop``: a person aligns the camera by hand, timed like the paper's Table I.

The task is the ``human-30`` scene (flat plane, camera 30 deg off the normal). The operator
drives the camera in a window framed on the surface and the camera and presses SPACE when they
judge the optical axis parallel to the surface normal. Each trial is timed on the wall clock
from its start (ENTER) to SPACE, with the simulated time beside it. With ``--assist`` the
admittance controller aligns the camera and the operator only translates and rolls it (the
shared-autonomy case). ``--practice`` draws the true surface normal at the axis' hit point and
shows the true error; the benchmark (default) shows neither, as the paper's operator judged by
eye.

Keys (hold for continuous motion; SHIFT held: a quarter of the speed):
  I / K   tilt about the camera x axis     J / L   tilt about the camera y axis
  W / S   move along camera y (up/down)    A / D   move along camera x (left/right)
  Q / E   roll about the optical axis
  ENTER   start the trial (and the next one)   SPACE   done: the axis is on the normal
  BACKSPACE  give up this trial (recorded as failed)   ESC or closing the window: quit
  Mouse: left-drag orbits the view, scroll zooms; the view keeps following the camera.
Gamepad (GLFW's standard mapping, if one is connected): left stick moves, right stick tilts,
triggers roll, A = SPACE, START = ENTER, BACK = BACKSPACE.

Output (``--out FILE``, appended, one row as each trial ends): ``trial,time_s`` as in the paper's
file, then ``sim_time_s``, ``final_error_deg`` (true error at SPACE), ``success`` (done and
<= 1 deg), ``mode``, ``practice``, ``seed``, ``outcome`` (done / failed), ``reason``,
``realtime_factor`` (sim time / wall time) and ``behind_real_time``. Each trial's trajectory goes
to ``FILE_STEM_episodes/<trial>.csv`` in the layout of ``inspect-env eval``'s episode CSVs, plus
the wall clock, the operator command and the measured camera twist.
``inspect-env teleop --report FILE`` compares recorded trials with Table I and the controller.

Exit codes: 0 trials done or window closed, 2 bad input or no display, 130 Ctrl-C; the trials
finished so far are in the file in every case.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from inspect_env.core.errors import InspectEnvError
from inspect_env.envs.cli_options import add_env_options, add_part_arguments
from inspect_env.scene.part_cli import check_parts, part_overrides


# --- CLI ---------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="inspect-env teleop",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--assist", action="store_true", help="the admittance controller aligns")
    p.add_argument(
        "--practice", action="store_true", help="draw the true normal and show the true error"
    )
    p.add_argument("--trials", type=int, default=10, help="trials to record (default 10)")
    p.add_argument(
        "--out",
        type=Path,
        default=Path("teleop_trials.csv"),
        metavar="FILE",
        help="trials file, appended (default teleop_trials.csv)",
    )
    p.add_argument(
        "--seed", type=int, default=0, help="trial N of the file uses seed SEED + N - 1 (default 0)"
    )
    add_env_options(p, "noise")
    p.add_argument("--size", default="1280x720", metavar="WxH", help="window size in pixels")
    p.add_argument(
        "--dataset",
        metavar="ID",
        help="also write every step of the trials as the Minari dataset ID ([data] extra)",
    )
    p.add_argument(
        "--report",
        type=Path,
        metavar="FILE",
        help="print the Table I comparison of a trials file (no window) and exit",
    )
    add_part_arguments(p)
    return p


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InspectEnvError(f"--size must look like 1280x720, got {text!r}") from None
    if not (320 <= w <= 8192 and 240 <= h <= 8192):
        raise InspectEnvError(f"--size {text} is outside 320x240 .. 8192x8192")
    return w, h


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse has printed its message
        return int(exc.code or 0)
    from inspect_env.evaluation import teleop_record as TR

    if args.report is not None:  # no window: nothing of the viewer is imported
        return TR.report_main(args.report, args.noise)
    try:
        size = _size(args.size)
        if args.trials < 1:
            raise InspectEnvError(f"--trials must be >= 1, got {args.trials}")
        check_parts(args, [])
    except InspectEnvError as exc:
        print(f"inspect-env teleop: error: {exc}", file=sys.stderr)
        return 2
    from inspect_env.evaluation import teleop_view as TV

    problem = TV.display_problem()
    if problem:
        print(f"inspect-env teleop: {problem}", file=sys.stderr)
        return 2
    try:
        log = TR.TrialLog(args.out)
        if args.dataset:
            from inspect_env.evaluation.dataset import require_minari

            require_minari()
    except InspectEnvError as exc:
        print(f"inspect-env teleop: error: {exc}", file=sys.stderr)
        return 2
    from inspect_env.evaluation.teleop_session import TeleopSession

    try:
        session = TeleopSession(
            args.assist,
            noise=args.noise,
            seed=args.seed,
            trials=args.trials,
            practice=args.practice,
            first_trial=log.next_trial,
            on_record=log.append,
            env_options=dict(part_overrides(args)),
            record_steps=bool(args.dataset),
        )
    except KeyboardInterrupt:  # Ctrl-C while the scene loads: nothing ran, nothing to keep
        print("inspect-env teleop: interrupted", file=sys.stderr)
        return 130
    code = TV.run_window(session, size, log.path)
    if args.dataset and session.records:
        from inspect_env.evaluation.dataset import write_teleop_dataset

        try:
            ds = write_teleop_dataset(session, args.dataset)
        except InspectEnvError as exc:
            print(f"inspect-env teleop: dataset not written: {exc}", file=sys.stderr)
            return code or 1
        print(f"wrote Minari dataset {args.dataset}: {ds.total_episodes} trials")
    return code
