"""``inspect-env bridge`` and ``inspect-env twin``.

    inspect-env twin [--host 127.0.0.x] [--scenario NAME] [--seed N] [--fault NAME --fault-at S]
    inspect-env bridge --robot HOST --policy admittance|PATH [--duration S] [--log FILE]
                       [--record DIR]
                       [--dry-run] [--camera realsense|twin] [--servo rtde|moveit]
                       [--scenario NAME] [--seed N] [--v-max M/S] [--w-max RAD/S]

``PATH``: a stable-baselines3 ``.zip`` (checked against the env's spaces by
``inspect_env.training.policies.load_model``; loading one unpickles it, which runs code: load
only files you trust) or ``module:attr`` naming a ``Policy`` object or class. With ``--camera
twin`` the bridge renders the twin's scene: give it the twin's scenario and seed. Also runnable
as ``python -m inspect_env.cli.real bridge|twin ...``.

The loop runs in a child process watched by this one (``inspect_env.real.watcher``);
``--in-process`` runs it here (no crash isolation).
Exit codes: 0 done, 1 error, 2 refused before any motion, 3 safety stop, 4 the control process
crashed (by a signal), 130 Ctrl-C.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from inspect_env.core.cli_help import HelpFormatter
from inspect_env.core.errors import InspectEnvError
from inspect_env.core.task import TASK
from inspect_env.envs.cli_options import add_part_arguments
from inspect_env.real.arm import RtdeArmConfig
from inspect_env.real.outcome import EXIT_REFUSED, BridgeResult
from inspect_env.real.supervisor import Supervisor, SupervisorConfig

if TYPE_CHECKING:
    from inspect_env.real.bridge import Bridge

# Ceilings of the limit flags; a value beyond one is refused as a likely typo (0.5 for 0.05).
# The watching parent imports nothing heavier than this module: the loop's modules (MuJoCo,
# open3d, ur_rtde) are imported in the child only.
V_MAX_CEILING_MPS = TASK.action_linear_scale_mps  # no policy action can ask for more (0.25 m/s)
W_MAX_CEILING_RADPS = TASK.action_angular_scale_radps  # likewise (1 rad/s)
DURATION_CEILING_S = 3600.0  # omit --duration to run until Ctrl-C
WATCHDOG_FLOOR_HZ = 2.0  # 0.5 s: 5 cm at the 0.1 m/s speed limit before the controller stops it
WATCHDOG_CEILING_HZ = 500.0  # the RTDE rate


def load_policy(spec: str, ctrl_dt_s: float) -> tuple[Any, bool]:
    """``(policy, needs_depth)`` for any spec ``inspect-env eval`` accepts
    (``inspect_env.training.policies.resolve_policy``), on the default controller;
    ``InspectEnvError`` for one that cannot run on a camera's depth frames (a pixels policy
    trained on the ray-cast image: ``ResolvedPolicy.camera_problem``)."""
    if spec == "excitation":  # bridge only: identifies the arm (inspect-env calibrate servo)
        from inspect_env.real.excitation import ExcitationPolicy

        return ExcitationPolicy(ctrl_dt_s), False
    from inspect_env.training.policies import resolve_policy

    resolved = resolve_policy(spec)
    if problem := resolved.camera_problem():
        raise InspectEnvError(problem)
    return resolved.make(None, ctrl_dt_s), resolved.needs_image


def _ctrl_c_raises() -> None:
    """SIGINT and SIGTERM raise ``KeyboardInterrupt`` (also where a shell started the process
    in the background with SIGINT ignored); only possible from the main thread."""
    if threading.current_thread() is not threading.main_thread():
        return

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt(signal.Signals(signum).name)

    signal.signal(signal.SIGINT, interrupt)
    signal.signal(signal.SIGTERM, interrupt)


def bounded_float(name: str, ceiling: float, unit: str) -> Callable[[str], float]:
    """An argparse type: a number in (0, ``ceiling``], else a message naming the range."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not (math.isfinite(value) and 0 < value <= ceiling):
            raise argparse.ArgumentTypeError(
                f"{name} must be in (0, {ceiling:g}] {unit}, got {text}"
            )
        return value

    return parse


def _bridge_parser() -> argparse.ArgumentParser:
    from inspect_env.envs.cli_options import add_env_options

    p = argparse.ArgumentParser(
        prog="inspect-env bridge",
        description="Run a policy on a UR e-Series arm (or the loopback twin) through ur_rtde "
        "speedL at the camera rate, behind a safety supervisor. Exit codes: 0 done, 1 error, "
        "2 refused before any motion, 3 safety stop, 4 the control process crashed, 130 Ctrl-C.",
        formatter_class=HelpFormatter,
    )
    p.add_argument("--robot", required=True, help="controller address (the twin: 127.0.0.x)")
    p.add_argument(
        "--policy",
        default="admittance",
        help="admittance | admittance-rangecal (experimental) | admittance-curvature (scanning) "
        "| admittance-curvature-track (scanning, with a tracking gain) "
        "| excitation (small PRBS twists per axis, 33 s: record them for `inspect-env calibrate "
        "servo`) "
        "| model.zip (loading one runs pickled code: only files you trust) | module:attr",
    )
    p.add_argument(
        "--duration",
        type=bounded_float("--duration", DURATION_CEILING_S, "s"),
        default=None,
        help=f"policy run time (0, {DURATION_CEILING_S:g}] s, counted from the first cycle "
        "(default: until Ctrl-C)",
    )
    p.add_argument("--log", default=None, help="JSON-lines log file (default: none)")
    p.add_argument(
        "--record",
        default=None,
        metavar="DIR",
        help="record every cycle (raw depth, intrinsics, RTDE state, command, observation, "
        "supervisor) into a new directory DIR (inspect_env/real/recording.py, docs/deploy.md)",
    )
    p.add_argument("--dry-run", action="store_true", help="compute and log, send nothing")
    p.add_argument(
        "--camera",
        choices=["realsense", "twin"],
        default="realsense",
        help="the D405 over USB, or the twin's rendered scene (give the twin's --scenario/--seed)",
    )
    p.add_argument("--scenario", default="human-30", help="twin camera: the twin's scenario")
    add_part_arguments(p)  # twin camera: the twin's part
    p.add_argument("--seed", type=int, default=0, help="twin camera: the twin's seed")
    p.add_argument(
        "--fps", type=int, default=30, choices=[30, 60, 90], help="camera and control rate [Hz]"
    )
    p.add_argument(
        "--v-max",
        type=bounded_float("--v-max", V_MAX_CEILING_MPS, "m/s"),
        default=SupervisorConfig.v_max_mps,
        help=f"camera speed limit (0, {V_MAX_CEILING_MPS:g}] m/s (default: the task's "
        f"{SupervisorConfig.v_max_mps:g})",
    )
    p.add_argument(
        "--w-max",
        type=bounded_float("--w-max", W_MAX_CEILING_RADPS, "rad/s"),
        default=SupervisorConfig.w_max_radps,
        help=f"camera angular speed limit (0, {W_MAX_CEILING_RADPS:g}] rad/s",
    )
    p.add_argument(
        "--watchdog-hz",
        type=bounded_float("--watchdog-hz", WATCHDOG_CEILING_HZ, "Hz"),
        default=RtdeArmConfig.watchdog_hz,
        help="the controller's RTDE watchdog: it stops the program when no command arrives for "
        f"1/f s; at least {WATCHDOG_FLOOR_HZ:g} Hz and at most half of --fps. Lower it only where "
        "the PC wakes the bridge late (scripts/latency_probe.py; docs/deploy.md, Stalls)",
    )
    p.add_argument(
        "--in-process",
        action="store_true",
        help="run the loop in this process, without crash isolation (for debugging)",
    )
    p.add_argument("--child-log-fd", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--keyboard", action="store_true", help="operator keys on stdin")
    p.add_argument(
        "--scan-speed",
        type=bounded_float("--scan-speed", V_MAX_CEILING_MPS, "m/s"),
        default=None,
        metavar="MPS",
        help="a simulated scanning operator (the scan scenarios' raster) at MPS [m/s], "
        "drawn from --seed; instead of --keyboard",
    )
    add_env_options(p, "estimator")
    p.add_argument(
        "--servo",
        choices=["rtde", "moveit"],
        default="rtde",
        help="rtde: ur_rtde speedL; moveit: MoveIt Servo over ROS 2 (state via RTDE receive)",
    )
    return p


def _camera(args: argparse.Namespace, arm: Any) -> Any:
    from inspect_env.real.camera import RealSenseCamera, RealSenseConfig
    from inspect_env.twin.camera import TwinCamera

    if args.camera == "realsense":
        return RealSenseCamera(RealSenseConfig(fps=args.fps)).start()
    cam = TwinCamera(_twin_scene(args), lambda: arm.read().q, args.fps)
    cam.check_scene(args.robot)
    return cam.start()


def _operator(args: argparse.Namespace) -> Any:
    from inspect_env.real.operator_input import KeyboardOperator, ScanningOperator
    from inspect_env.scene.operators import OperatorConfig

    if args.scan_speed is not None:
        return ScanningOperator(OperatorConfig(kind="scan", speed_mps=args.scan_speed), args.seed)
    return KeyboardOperator() if args.keyboard else None


def _bridge_argument_problem(args: argparse.Namespace) -> str | None:
    """What is wrong with the flags together (None: nothing), before anything connects; the
    limit flags are range-checked by their parsers."""
    if args.keyboard and args.scan_speed is not None:
        return "give --keyboard or --scan-speed, not both"
    if args.seed < 0:
        return f"--seed must be >= 0, got {args.seed}"
    if args.watchdog_hz < WATCHDOG_FLOOR_HZ:  # the arm's last stop if the bridge hangs: a
        # slower one lets it run on for more than 5 cm at the 0.1 m/s speed limit
        return f"--watchdog-hz must be at least {WATCHDOG_FLOOR_HZ:g} Hz, got {args.watchdog_hz:g}"
    if args.watchdog_hz > args.fps / 2:  # one frame period late would trip it
        return (
            f"--watchdog-hz must be at most half of --fps ({args.fps / 2:g} Hz at {args.fps} "
            f"Hz), got {args.watchdog_hz:g}"
        )
    if args.servo == "moveit" and args.watchdog_hz != RtdeArmConfig.watchdog_hz:
        return "--watchdog-hz is the RTDE watchdog of --servo rtde; MoveIt Servo has its own"
    return None


def build_bridge(args: argparse.Namespace, log: Any) -> Bridge:
    """Policy, arm, camera and env from the parsed flags; refuses (raises) before any motion."""
    from inspect_env.real.arm import RtdeArm
    from inspect_env.real.bridge import Bridge
    from inspect_env.real.env import RealInspectEnv

    policy, needs_depth = load_policy(args.policy, 1.0 / args.fps)
    sup = Supervisor(SupervisorConfig(v_max_mps=args.v_max, w_max_radps=args.w_max))
    if args.servo == "moveit":
        from inspect_env.real.ros2 import make_moveit_arm

        arm = make_moveit_arm(args.robot, dry_run=args.dry_run)
    else:
        config = RtdeArmConfig(
            accel=sup.config.accel_max, dry_run=args.dry_run, watchdog_hz=args.watchdog_hz
        )
        arm = RtdeArm(args.robot, config)
    arm.connect()
    try:
        camera = _camera(args, arm)
    except BaseException:
        arm.close()
        raise
    operator = _operator(args)
    env = RealInspectEnv(
        arm,
        camera,
        operator,
        sup,
        include_depth=needs_depth,
        dry_run=args.dry_run,
        estimator=args.estimator,
    )
    recorder = None
    if args.record:
        from inspect_env.real.recorder import BridgeRecorder

        scene = {"scenario": args.scenario, "seed": args.seed} if args.camera == "twin" else None
        meta = {
            "policy": args.policy,
            "accel": sup.config.accel_max,
            "limits": sup.config.__dict__,
            "scene": scene,
            "dry_run": args.dry_run,
        }
        try:
            recorder = BridgeRecorder(args.record, env, meta)
        except BaseException:
            env.close()
            raise
    return Bridge(env, policy, log, args.duration, recorder)


def bridge_main(argv: list[str] | None = None) -> int:
    """``inspect-env bridge``; returns the exit code (module docstring)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = _bridge_parser().parse_args(argv)
    except SystemExit as exc:  # argparse has printed what is wrong
        return 0 if exc.code == 0 else EXIT_REFUSED
    if problem := _bridge_argument_problem(args):
        print(f"inspect-env bridge: refused before any motion: {problem}", file=sys.stderr)
        return EXIT_REFUSED
    if args.child_log_fd is not None:
        _child(args)  # never returns
    if args.in_process:
        result = _run_here(args)
    else:
        from inspect_env.real.watcher import watch

        cmd = [sys.executable, "-m", "inspect_env.cli.real", "bridge", *argv]
        result = watch(cmd, args.log, args.dry_run)
    print(f"inspect-env bridge: {result.message} ({result.cycles} cycles)", file=sys.stderr)
    return result.exit_code


def _run_here(args: argparse.Namespace, log: Any = None) -> BridgeResult:
    """Build and run the bridge in this process, logging to ``log`` or ``args.log``."""
    _ctrl_c_raises()
    with contextlib.ExitStack() as stack:
        if log is None and args.log:
            log = stack.enter_context(open(args.log, "w"))  # noqa: SIM115
        try:
            bridge = build_bridge(args, log)
        except (InspectEnvError, OSError, ImportError) as exc:
            result = BridgeResult(EXIT_REFUSED, f"refused before any motion: {exc}", 0, "refused")
            if log is not None:
                end = {"event": "end", "exit_code": result.exit_code, "message": result.message}
                log.write(json.dumps({**end, "cycles": 0, "reason": result.reason}) + "\n")
            return result
        return bridge.run()


def _child(args: argparse.Namespace) -> None:
    """The watched child: the bridge with its log into the pipe, then an immediate exit (no
    interpreter teardown: ur_rtde's destructors would block or crash on a dead link, and the
    arm has already been left by ``Bridge.run``)."""
    log = os.fdopen(args.child_log_fd, "w", encoding="utf-8")
    try:
        code = _run_here(args, log).exit_code
    except BaseException as exc:  # the end record must still be written
        print(f"inspect-env bridge (child): {exc!r}", file=sys.stderr)
        code = 1
    with contextlib.suppress(OSError, ValueError):
        log.flush()
    sys.stderr.flush()
    os._exit(code)


TWIN_FAULTS: dict[str, Callable[[Any], None]] = {  # what --fault does to a TwinServer
    "kill-reset": lambda s: s.kill("reset"),
    "kill-silent": lambda s: s.kill("silent"),
    "protective-stop": lambda s: s.controller.protective_stop(),
    "emergency-stop": lambda s: s.controller.emergency_stop(),
    "leave-remote": lambda s: s.controller.leave_remote_control(),
    "rtde-delay-50ms": lambda s: s.set_rtde_fault(_rtde_fault(delay_s=0.05)),
    "rtde-burst-50ms": lambda s: s.set_rtde_fault(_rtde_fault(burst_s=0.05)),
    "rtde-5hz": lambda s: s.set_rtde_fault(_rtde_fault(rate_divisor=100)),
    "rtde-1hz": lambda s: s.set_rtde_fault(_rtde_fault(rate_divisor=500)),
    "dashboard-refuse": lambda s: s.set_dashboard_fault("refuse"),
}


def _rtde_fault(**kwargs: Any) -> Any:
    from inspect_env.twin import RtdeFault

    return RtdeFault(**kwargs)


def _fault_later(server: Any, name: str, at_s: float) -> None:
    def inject() -> None:
        time.sleep(at_s)
        print(f"inspect-env twin: injecting {name}", file=sys.stderr, flush=True)
        TWIN_FAULTS[name](server)

    threading.Thread(target=inject, name="twin-fault", daemon=True).start()


def _twin_parser() -> argparse.ArgumentParser:
    from inspect_env.envs.cli_options import add_env_option

    p = argparse.ArgumentParser(
        prog="inspect-env twin",
        description="A loopback stand-in for a UR e-Series controller (dashboard, RTDE), backed "
        "by the MuJoCo arm and scene; runs until Ctrl-C.",
        formatter_class=HelpFormatter,
    )
    p.add_argument("--host", default="127.0.0.1", help="a loopback address 127.0.0.x")
    p.add_argument("--scenario", default="human-30", help="the scene's scenario (eval's names)")
    p.add_argument("--seed", type=int, default=0, help="the scene's seed")
    p.add_argument(
        "--fault", choices=sorted(TWIN_FAULTS), default=None, help="inject this fault (testing)"
    )
    p.add_argument(
        "--fault-at", type=float, default=5.0, help="seconds after the start (default 5)"
    )
    servo = p.add_argument_group("the arm the twin plays (default: the scenario's nominal servo)")
    servo.add_argument("--servo-latency-s", type=float, default=None, help="speedL dead time [s]")
    servo.add_argument("--servo-gain", type=float, default=None, help="executed / commanded twist")
    servo.add_argument(
        "--servo-time-constant-s", type=float, default=None, help="first-order lag [s]"
    )
    add_env_option(
        servo, "calibration", help="play the servo of this calibration file (inspect-env "
        "calibrate ... --out FILE); the --servo-* flags override it",
    )  # fmt: skip
    add_part_arguments(p)
    return p


def _twin_scene(args: argparse.Namespace, **options: Any) -> Any:
    """The twin's scene (``TwinSceneConfig``) of ``--scenario``, ``--seed``, the part flags and
    ``options`` (its other fields)."""
    from inspect_env.twin.mujoco_backend import TwinSceneConfig

    files = tuple(str(Path(f).expanduser().resolve()) for f in dict.fromkeys(args.part or ()))
    return TwinSceneConfig(args.scenario, args.seed, part=files, part_units=args.part_units,
                           part_scale=float(args.part_scale), **options)  # fmt: skip


def twin_main(argv: list[str] | None = None) -> int:
    """``inspect-env twin``: the MuJoCo twin on a loopback address until Ctrl-C."""
    from inspect_env.twin import ControllerConfig, TwinServer
    from inspect_env.twin.mujoco_backend import MujocoTwinBackend, twin_serial

    args = _twin_parser().parse_args(argv)
    if args.seed < 0:
        print(f"inspect-env twin: --seed must be >= 0, got {args.seed}", file=sys.stderr)
        return EXIT_REFUSED
    _ctrl_c_raises()
    if not args.host.startswith("127."):
        print(
            f"inspect-env twin: --host must be a loopback address 127.x.y.z, got {args.host}",
            file=sys.stderr,
        )
        return EXIT_REFUSED
    try:
        scene = _twin_scene(
            args,
            servo_latency_s=args.servo_latency_s,
            servo_gain=args.servo_gain,
            servo_time_constant_s=args.servo_time_constant_s,
            calibration=args.calibration,
        )
        controller = ControllerConfig(serial_number=twin_serial(scene))
        server = TwinServer(MujocoTwinBackend(scene), args.host, controller_config=controller)
        server.start()
    except InspectEnvError as exc:
        print(f"inspect-env twin: {exc}", file=sys.stderr)
        return EXIT_REFUSED
    if args.fault is not None:
        _fault_later(server, args.fault, max(args.fault_at, 0.0))
    print(
        f"inspect-env twin: UR controller twin on {args.host} (scenario {args.scenario}, seed "
        f"{args.seed}); Ctrl-C to stop",
        file=sys.stderr,
    )
    try:
        while server.running:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    return 0


if __name__ == "__main__":
    commands = {"bridge": bridge_main, "twin": twin_main}
    if len(sys.argv) < 2 or sys.argv[1] not in commands:
        print("usage: python -m inspect_env.cli.real bridge|twin ...", file=sys.stderr)
        sys.exit(2)
    sys.exit(commands[sys.argv[1]](sys.argv[2:]))
