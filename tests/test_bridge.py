"""The bridge end to end: real ur_rtde against the MuJoCo twin on loopback, faults one by one.

Each test takes its own address 127.0.0.(30+k); the twin runs in a child process
(``TwinProcess``: ur_rtde's control constructor holds the GIL). Every test checks its JSON
log against the supervisor's limits and that no child process is left behind. ``_run`` runs the
bridge in this process (``Bridge``); ``_watched`` runs ``inspect-env bridge`` as the operator
does, its loop in a watched child process.
"""

from __future__ import annotations

import functools
import gc
import io
import json
import multiprocessing as mp
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from inspect_env.cli.real import bridge_main
from inspect_env.controllers.policy import AdmittancePolicy
from inspect_env.core.errors import ConfigError
from inspect_env.real.arm import ArmBackend, ArmReading, RtdeArm, RtdeArmConfig
from inspect_env.real.bridge import (
    EXIT_CRASH,
    EXIT_INTERRUPT,
    EXIT_OK,
    EXIT_REFUSED,
    EXIT_SAFETY,
    Bridge,
    BridgeResult,
)
from inspect_env.real.env import RealInspectEnv
from inspect_env.real.operator_input import ProgrammaticOperator
from inspect_env.real.supervisor import Supervisor, SupervisorConfig
from inspect_env.twin import ControllerConfig, RtdeFault, TwinProcess, TwinState
from inspect_env.twin.camera import TwinCamera
from inspect_env.twin.mujoco_backend import MujocoTwinBackend, TwinSceneConfig, twin_serial

pytest.importorskip("rtde_control")
pytestmark = [pytest.mark.twin, pytest.mark.timeout(60)]

SCENE = TwinSceneConfig("human-30", seed=3)
LIMITS = SupervisorConfig()


def _host(k: int) -> str:
    return f"127.0.0.{30 + k}"


class Scripted:
    """AdmittancePolicy, with ``fault(k, obs)`` called at every cycle ``k`` (may raise/sleep)."""

    def __init__(self, fault: Callable[[int], Any] | None = None) -> None:
        self.inner, self.fault, self.k = AdmittancePolicy(), fault, 0
        self.fault_s: float | None = None

    def reset(self) -> None:
        self.inner.reset()

    def act(self, obs: Any) -> np.ndarray:
        a = self.inner.act(obs)
        self.k += 1
        if self.fault is not None:
            out = self.fault(self.k)
            if out is not None:
                self.fault_s = time.monotonic()
                return out() if callable(out) else out
        return a


@dataclass
class Run:
    """One bridge run: its result and log, the twin's final state (None if killed), the time
    the fault injection began and returned, the time ``Bridge.run`` returned (monotonic [s])."""

    result: BridgeResult
    records: list[dict]
    final: TwinState | None
    t_fault: float
    t_fault_done: float
    t_end: float
    events: list[str]
    stop_reason: str


def _run(
    k: int,
    policy: Any,
    duration_s: float,
    during: Callable[[TwinProcess, TwinCamera], None] | None = None,
    dry_run: bool = False,
    estimator: str = "raw",
    operator: Any = None,
    controller_kw: dict[str, Any] | None = None,
    watchdog_hz: float = 2.0,
) -> Run:
    """Twin + bridge on 127.0.0.(30+k); ``during(twin, camera)`` runs in a thread 1 s in;
    ``controller_kw``: more ``ControllerConfig`` fields of the twin. The RTDE watchdog is
    armed at ``watchdog_hz``: 2 Hz unless a test is about the arm's 10 Hz, because a shared CI
    machine pauses the whole process for 80-170 ms now and then (docs/deploy.md, Stalls),
    which at 10 Hz ends a run that tests something else (CI's stop 30: a Remote Control test)."""
    log = io.StringIO()
    t_fault = [float("nan"), float("nan")]
    factory = functools.partial(MujocoTwinBackend, SCENE)
    controller = ControllerConfig(serial_number=twin_serial(SCENE), **(controller_kw or {}))
    with TwinProcess(host=_host(k), backend_factory=factory, controller_config=controller) as twin:
        arm = RtdeArm(_host(k), RtdeArmConfig(dry_run=dry_run, watchdog_hz=watchdog_hz)).connect()
        camera = TwinCamera(SCENE, lambda: arm.read().q)
        camera.check_scene(_host(k))
        env = RealInspectEnv(
            arm,
            camera.start(),
            operator,
            supervisor=Supervisor(LIMITS),
            dry_run=dry_run,
            estimator=estimator,
        )

        def fault() -> None:
            time.sleep(1.0)
            t_fault[0] = time.monotonic()
            if during is not None:
                during(twin, camera)
            t_fault[1] = time.monotonic()

        thread = threading.Thread(target=fault, daemon=True)
        if during is not None:
            thread.start()
        result = Bridge(env, policy, log, duration_s).run()
        t_end = time.monotonic()
        if during is not None:
            thread.join(5.0)
        final = twin.state() if twin.running() else None
        events = twin.events() if twin.running() else []
        stop_reason = twin.stop_reason() if twin.running() else "killed"
        # a dead link's disconnects run on after close, holding the GIL (RtdeArm docstring):
        # left running, they stood the next test's loop still for 1 s
        assert arm.wait_closed(5.0)
    records = [json.loads(line) for line in log.getvalue().splitlines()]
    _check_limits(records)
    assert mp.active_children() == []  # no process left behind
    _no_thread_left()
    return Run(result, records, final, t_fault[0], t_fault[1], t_end, events, stop_reason)


def _no_thread_left(timeout_s: float = 3.0) -> None:
    """No thread of a run (its policy worker, an RTDE call) outlives it by ``timeout_s``."""
    t_end = time.monotonic() + timeout_s
    left: list[str] = []
    while time.monotonic() < t_end:
        left = [t.name for t in threading.enumerate() if t.name.startswith(("policy", "rtde-"))]
        if not left:
            return
        time.sleep(0.01)
    pytest.fail(f"threads left behind by the run: {left}")


def _check_limits(records: list[dict]) -> None:
    """No command in the log beyond v_max, w_max or the acceleration limit."""
    prev = np.zeros(6)
    for r in records:
        sent = r.get("sent", {})
        if sent.get("kind") == "speedL":
            tw = np.array(sent["twist_cam"])
            assert np.linalg.norm(tw[:3]) <= LIMITS.v_max_mps + 1e-5
            assert np.linalg.norm(tw[3:]) <= LIMITS.w_max_radps + 1e-5
            step = LIMITS.accel_max / 30.0 + 1e-5
            assert np.linalg.norm(tw[:3] - prev[:3]) <= step
            assert np.linalg.norm(tw[3:] - prev[3:]) <= step
            prev = tw
        elif sent.get("kind") in ("speedStop", "none (link dead)", "none (dry run)"):
            prev = np.zeros(6)


def _cycles(records: list[dict]) -> list[dict]:
    return [r for r in records if "cycle" in r]


def _speed_l_times(records: list[dict]) -> list[float]:
    return [r["sent"]["t_s"] for r in records if r.get("sent", {}).get("kind") == "speedL"]


def _sim_convergence_s(duration_s: float) -> float:
    from inspect_env.calibration.evaluate import sim_convergence_s

    return sim_convergence_s(SCENE.scenario, SCENE.seed, duration_s)


@pytest.mark.parametrize("k, estimator", [(0, "raw"), (9, "fused")])
def test_admittance_through_the_bridge_converges_like_the_simulated_env(k, estimator) -> None:
    from inspect_env.envs.metrics import convergence_time_s

    duration = 9.0
    run = _run(k, AdmittancePolicy(), duration, estimator=estimator)
    assert run.result.exit_code == EXIT_OK, run.result.message
    cyc = _cycles(run.records)
    t = [r["t_s"] - cyc[0]["t_s"] for r in cyc]
    e = [r["truth"]["error_deg"] for r in cyc]
    assert 29.0 < e[0] < 31.0
    bridge_s, sim_s = convergence_time_s(t, e), _sim_convergence_s(duration)
    print(
        f"convergence: bridge {bridge_s:.2f} s, sim env {sim_s:.2f} s, "
        f"{len(cyc) / t[-1]:.1f} Hz, final {np.mean(e[-10:]):.2f} deg"
    )
    assert abs(bridge_s - sim_s) <= 0.2 * sim_s
    assert run.final is not None and run.final.is_at_rest(2e-3)


@dataclass
class Watched:
    """One ``inspect-env bridge`` run (watched child): exit code, log, when the fault was injected
    and when ``bridge_main`` returned (monotonic [s]), the twin's program stop reason after."""

    code: int
    records: list[dict]
    t_fault: float
    t_end: float
    stop_reason: str
    final: TwinState | None


def _log_cycles(path: Path) -> int:
    try:
        return path.read_bytes().count(b'"cycle"')
    except OSError:
        return 0


def _watched(
    k: int,
    tmp_path: Path,
    during: Callable[[TwinProcess], None] | None,
    duration_s: float = 6.0,
    extra: tuple[str, ...] = (),
    after_cycles: int = 20,
) -> Watched:
    """Twin on 127.0.0.(30+k) and ``bridge_main`` as the operator runs it; ``during(twin)`` runs
    in a thread once the log holds ``after_cycles`` cycles."""
    log = tmp_path / f"bridge{k}.jsonl"
    factory = functools.partial(MujocoTwinBackend, SCENE)
    controller = ControllerConfig(serial_number=twin_serial(SCENE))
    t_fault = [float("nan")]
    with TwinProcess(host=_host(k), backend_factory=factory, controller_config=controller) as twin:

        def inject() -> None:
            give_up = time.monotonic() + 60.0
            while _log_cycles(log) < after_cycles and time.monotonic() < give_up:
                time.sleep(0.005)
            t_fault[0] = time.monotonic()
            if during is not None:
                during(twin)

        thread = threading.Thread(target=inject, daemon=True)
        thread.start()
        argv = ["--robot", _host(k), "--camera", "twin", "--scenario", SCENE.scenario]
        argv += ["--seed", str(SCENE.seed), "--duration", str(duration_s), "--log", str(log)]
        code = bridge_main([*argv, *extra])
        t_end = time.monotonic()
        thread.join(5.0)
        time.sleep(0.3)  # let the controller's watchdog act on a crashed bridge
        alive = twin.running()
        stop_reason = twin.stop_reason() if alive else "killed"
        final = twin.state() if alive else None
    records = [json.loads(line) for line in log.read_text().splitlines()]
    _check_limits(records)
    _check_complete(records)
    assert mp.active_children() == []
    return Watched(code, records, t_fault[0], t_end, stop_reason, final)


def _check_complete(records: list[dict]) -> None:
    """No lost line: start first, every cycle number once and in order, the end record last and
    counting them all."""
    assert records[0]["event"] == "start" and records[-1]["event"] == "end"
    numbers = [r["cycle"] for r in records if "cycle" in r]
    assert numbers == list(range(len(numbers)))
    assert records[-1]["cycles"] == len(numbers)


def _dead_cycles(records: list[dict]) -> list[dict]:
    return [r for r in _cycles(records) if not r["safety"]["link_ok"]]


def test_a_killed_controller_ends_the_run_at_once_with_its_log_complete(tmp_path: Path) -> None:
    """The controller resets every connection. The bridge notices within a cycle and sends
    nothing more; or ur_rtde's receive thread crashes the control process first (about 1 run
    in 10 with ur_rtde 1.6.5), which the watcher reports as such: exit 3 or 4, never anything
    else, and the process is gone within a few hundred ms of the detection."""
    w = _watched(1, tmp_path, lambda tw: tw.kill("reset"))
    assert w.records[0]["watchdog_s"] == pytest.approx(0.1)  # RtdeArmConfig's 10 Hz
    end = w.records[-1]
    assert (w.code, end["reason"]) in ((EXIT_SAFETY, "link_lost"), (EXIT_CRASH, "client_crash"))
    assert all(t < w.t_fault + 0.1 for t in _speed_l_times(w.records))
    dead = _dead_cycles(w.records)
    if w.code == EXIT_SAFETY:
        assert "link" in end["message"] and dead[0]["sent"]["kind"] == "none (link dead)"
        assert dead[0]["mono_s"] - w.t_fault < 0.1
    else:
        assert "SIGSEGV" in end["message"] and "watchdog" in end["message"]
    detected = dead[0]["mono_s"] if dead else w.t_fault
    print(f"exit {w.code} {(w.t_end - detected) * 1e3:.0f} ms after the detection")
    assert w.t_end - detected < 0.5


def test_the_watchdog_flag_arms_the_controllers_watchdog_and_the_log_says_which(
    tmp_path: Path,
) -> None:
    w = _watched(14, tmp_path, None, duration_s=1.0, extra=("--watchdog-hz", "5"))
    assert w.code == EXIT_OK, w.records[-1]["message"]
    assert w.records[0]["watchdog_s"] == pytest.approx(0.2)  # the default's 0.1: below


def test_a_crash_of_the_control_process_is_a_stop_with_the_whole_log(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    tests_dir = str(Path(__file__).parent)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([tests_dir, os.environ.get("PYTHONPATH", "")]))
    monkeypatch.setenv("INSPECT_ENV_TEST_CRASH_AT", "60")
    policy = ("--policy", "crash_policy:CrashingPolicy")
    w = _watched(10, tmp_path, None, extra=policy, after_cycles=0)
    end = w.records[-1]
    assert w.code == EXIT_CRASH, end["message"]
    assert end["reason"] == "client_crash" and end["child_exit"] == -11
    assert "SIGSEGV after cycle 58" in end["message"] and "watchdog" in end["message"]
    assert len(_cycles(w.records)) == 59  # every cycle before the crash, none lost
    assert "watchdog" in w.stop_reason  # the controller stopped the program
    assert w.final is not None and w.final.is_at_rest(2e-3)


def test_ctrl_c_reaches_the_watched_loop_which_stops_the_arm(tmp_path: Path) -> None:
    w = _watched(11, tmp_path, lambda tw: os.kill(os.getpid(), signal.SIGINT))
    assert w.code == EXIT_INTERRUPT and "Ctrl-C" in w.records[-1]["message"]
    stop = [r for r in w.records if r.get("event") == "stop"]
    assert stop and stop[0]["sent"]["kind"] == "speedStop"
    assert w.final is not None and w.final.is_at_rest(2e-3)


def test_one_late_policy_answer_holds_the_arm_and_the_run_goes_on() -> None:
    def late() -> np.ndarray:
        time.sleep(0.065)  # past the 50 ms deadline, short of the 80 ms stall
        return np.zeros(6)

    run = _run(12, Scripted(lambda k: late if k == 30 else None), 3.0)
    assert run.result.exit_code == EXIT_OK, run.result.message
    held = [r for r in _cycles(run.records) if "policy_late" in r["safety"]["reasons"]]
    assert held and all(r["safety"]["state"] == "hold" for r in held)
    assert all(r["sent"]["kind"] == "speedL" for r in held)


def test_a_stalled_policy_gets_a_speed_stop_within_the_watchdog_period() -> None:
    def stall() -> np.ndarray:
        time.sleep(2.0)
        return np.zeros(6)

    policy = Scripted(lambda k: stall if k == 30 else None)
    run = _run(2, policy, 5.0)
    assert run.result.exit_code == EXIT_SAFETY and "stalled" in run.result.message
    stop = next(r["sent"] for r in run.records if r.get("sent", {}).get("kind") == "speedStop")
    assert policy.fault_s is not None
    latency = stop["t_s"] - policy.fault_s
    print(f"speedStop {latency * 1e3:.0f} ms after the stall began")
    assert latency < 1.0 / RtdeArmConfig().watchdog_hz
    assert run.final is not None and run.final.is_at_rest(2e-3)


class _StallingOperator(ProgrammaticOperator):
    """Blocks the bridge's own loop (the observation reads the operator) once, at call ``at``,
    for ``stall_s``: a stall of the bridge process, as a loaded machine gives one;
    ``before()``, if given, is called as the stall begins."""

    def __init__(self, at: int, stall_s: float, before: Callable[[], None] | None = None) -> None:
        super().__init__()
        self.at, self.stall_s, self.k, self.before = at, stall_s, 0, before

    def command(self, now_s: float | None = None) -> np.ndarray:
        self.k += 1
        if self.k == self.at:
            if self.before is not None:
                self.before()
            time.sleep(self.stall_s)
        return super().command(now_s)


def test_a_stop_whose_speedstop_outlasts_the_watchdog_is_named_by_its_own_reason() -> None:
    """The 30-minute soak's end: perception was lost for 1 s while the operator moved the
    camera, the supervisor's speedStop (it returns when the arm is at rest) took longer than the
    0.1 s watchdog, which stopped the program, and the run was blamed on a stall of the bridge
    process. Here the twin calls the arm at rest only below 1e-7 m/s, so the stop takes long."""
    from inspect_env.real.operator_input import ScanningOperator
    from inspect_env.scene.operators import OperatorConfig

    operator = ScanningOperator(OperatorConfig(kind="scan", speed_mps=0.02), seed=3)
    run = _run(
        41, AdmittancePolicy(), 6.0, lambda tw, cam: cam.inject("zero"), operator=operator,
        controller_kw={"rest_tol": 1e-7}, watchdog_hz=10.0,
    )  # fmt: skip
    stop = _first(run.records, "perception_lost")
    assert stop["sent"]["kind"] == "speedStop"
    if stop["sent"]["took_s"] > 0.1:  # the watchdog stopped the program meanwhile
        assert run.result.reason == "perception_lost", run.result.message
        assert "the speedStop that stopped the arm took" in run.result.message
    assert run.result.reason != "bridge_stalled", run.result.message


def test_the_loop_runs_on_a_frozen_heap_and_thaws_it_after() -> None:
    """A full collection of the set-up's objects (about 100k: 85-94 ms here) would take most of
    the controller's 0.1 s watchdog mid-loop; the loop runs with them frozen
    (``core/realtime.py``) and the heap is thawed when the run ends."""
    frozen: list[int] = []

    def look(k: int) -> None:
        # a few cycles only: get_freeze_count walks the frozen list, 16-27 ms for 132k
        # objects here, so a look every cycle made the policy late 5 cycles in a row (CI)
        if k in (5, 15, 25):
            frozen.append(gc.get_freeze_count())

    run = _run(40, Scripted(look), 1.0)
    assert run.result.exit_code == EXIT_OK, run.result.message
    assert len(frozen) == 3 and min(frozen) > 10_000  # the imports, the model, the policy
    assert gc.get_freeze_count() == 0


def test_a_stall_of_the_bridge_itself_is_named_with_its_length_not_blamed_on_the_pendant() -> None:
    run = _run(27, AdmittancePolicy(), 5.0, operator=_StallingOperator(30, 0.4), watchdog_hz=10.0)
    message = run.result.message
    assert run.result.exit_code == EXIT_SAFETY and run.result.reason == "bridge_stalled", message
    assert "the bridge process stalled for 0.4" in message and "pendant" not in message
    assert "the controller's RTDE watchdog stopped the program" in message
    assert "watchdog" in run.stop_reason  # the twin's program was indeed stopped by it
    stall = next(r for r in run.records if r.get("event") == "stall")
    assert 0.4 <= stall["gap_s"] < 0.6
    phases = stall["phases_s"]  # where the gap went: the observation, which read the operator
    assert set(phases) <= {"apply", "log", "observe", "policy"}, phases
    assert max(phases, key=phases.get) == "observe" and phases["observe"] >= 0.4, phases
    assert sum(phases.values()) == pytest.approx(stall["gap_s"], abs=2e-3)
    assert "s of the gap was in waiting for the next frame and perceiving it" in message
    gaps = [r["gap_s"] for r in _cycles(run.records)]
    assert max(gaps) == pytest.approx(stall["gap_s"], abs=1e-3)
    assert sorted(gaps)[-2] < RtdeArmConfig().link_dead_s  # one stall, not a slow loop


def test_without_ur_rtde_the_bridge_names_the_extra_to_install(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import sys

    from inspect_env.core.errors import BridgeError

    monkeypatch.setitem(sys.modules, "rtde_control", None)  # import raises ImportError
    with pytest.raises(BridgeError, match=r"pip install 'inspect-env\[real\]'"):
        RtdeArm(_host(7)).connect()
    assert bridge_main(["--robot", _host(7), "--in-process", "--camera", "twin"]) == EXIT_REFUSED
    err = capsys.readouterr().err
    assert "pip install 'inspect-env[real]'" in err and "No module named" not in err.split("(")[0]


def test_a_nan_action_stops_the_arm() -> None:
    nan = np.full(6, np.nan, dtype=np.float32)
    run = _run(3, Scripted(lambda k: nan if k == 20 else None), 5.0)
    assert run.result.exit_code == EXIT_SAFETY and "finite" in run.result.message
    last = _cycles(run.records)[-1]
    assert last["sent"]["kind"] == "speedStop" and last["safety"]["state"] == "fatal"
    assert run.final is not None and run.final.is_at_rest(2e-3)


def test_a_protective_stop_of_the_twin_stops_and_is_reported() -> None:
    run = _run(4, AdmittancePolicy(), 5.0, lambda tw, cam: tw.protective_stop())
    assert run.result.exit_code == EXIT_SAFETY, run.result.message
    _print_fatal_after(run, "protective stop")
    assert "safety mode" in run.result.message, run.result.message
    assert "pendant" in run.result.message
    assert all(t < run.t_fault_done + 0.1 for t in _speed_l_times(run.records))
    assert run.final is not None and run.final.safety_mode == 3


def test_ctrl_c_stops_then_disconnects() -> None:
    def interrupt(k: int) -> None:
        if k == 15:
            raise KeyboardInterrupt

    run = _run(5, Scripted(interrupt), 5.0)
    assert run.result.exit_code == EXIT_INTERRUPT and "Ctrl-C" in run.result.message
    stop = [r for r in run.records if r.get("event") == "stop"]
    assert stop and stop[0]["sent"]["kind"] == "speedStop"
    assert run.records[-1]["event"] == "end"
    assert run.final is not None and run.final.is_at_rest(2e-3)
    opened = [e.split()[1] for e in run.events if e.endswith(" connected")]
    closed = [e.split()[1] for e in run.events if e.endswith(" closed")]
    assert opened.count("rtde") >= 3  # pre-flight probe, receive, control
    assert closed.count("rtde") == opened.count("rtde")  # both interfaces disconnected
    print("program stop reason:", run.stop_reason)
    assert run.stop_reason  # the control script does not keep running after the bridge


def test_dry_run_logs_commands_and_sends_nothing() -> None:
    run = _run(6, AdmittancePolicy(), 1.0, dry_run=True)
    assert run.result.exit_code == EXIT_OK
    cyc = _cycles(run.records)
    assert cyc and all(r["sent"]["kind"] == "none (dry run)" for r in cyc)
    assert any(np.any(r["sent"]["would_send_twist_cam"]) for r in cyc)
    assert run.final is not None and run.final.is_at_rest(5e-3)


def test_bad_input_is_refused_before_any_motion(capsys: pytest.CaptureFixture[str]) -> None:
    t0 = time.monotonic()
    here = ["--robot", _host(7), "--in-process"]
    assert bridge_main([*here, "--camera", "twin"]) == EXIT_REFUSED
    assert "cannot reach the robot controller" in capsys.readouterr().err
    assert time.monotonic() - t0 < 2.0
    assert bridge_main([*here, "--policy", "no_such_module:x"]) == EXIT_REFUSED
    run = _run(7, Scripted(lambda k: np.zeros(3, dtype=np.float32)), 2.0)
    assert run.result.exit_code == EXIT_REFUSED and "action space" in run.result.message
    assert not _speed_l_times(run.records)


def test_a_robot_in_protective_stop_or_another_scene_is_refused(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with TwinProcess(host=_host(8)) as twin:  # the kinematic twin: only the dashboard matters
        here = ["--robot", _host(8), "--camera", "twin", "--in-process"]
        assert bridge_main(here) == EXIT_REFUSED
        assert "is not a twin of scenario 'human-30' seed 0" in capsys.readouterr().err
        twin.protective_stop()
        assert bridge_main(here) == EXIT_REFUSED
        assert "PROTECTIVE_STOP" in capsys.readouterr().err
        assert twin.state().is_at_rest()
    assert mp.active_children() == []


class _StillArm(ArmBackend):
    """An arm that stands at the twin scene's start pose and records what it is sent."""

    def __init__(self, camera: TwinCamera) -> None:
        sim = camera.env.sim
        self.reading = ArmReading(0.0, sim.tcp_pose_base(), np.zeros(6), sim.q(), 1, True, True)
        self.sent: list[np.ndarray] = []

    def read(self) -> ArmReading:
        return self.reading

    def speed_l_cam(self, twist_cam: Any, tcp_pose_base: Any) -> None:
        self.sent.append(np.asarray(twist_cam, dtype=float))

    def kick(self) -> None:
        pass

    def speed_stop(self) -> bool:
        self.sent.append(np.zeros(6))
        return True

    def close(self) -> None:
        pass


@pytest.mark.parametrize("estimator", ["raw", "fused"])
def test_real_env_has_the_simulated_spaces_and_a_valid_observation(estimator) -> None:
    from inspect_env.envs.env import InspectSurfaceEnv

    arm: _StillArm | None = None
    camera = TwinCamera(SCENE, lambda: arm.read().q if arm else np.zeros(6), fps=90)
    arm = _StillArm(camera)
    with pytest.raises(ConfigError, match="estimator"):
        RealInspectEnv(arm, camera, estimator="kalman")
    env = RealInspectEnv(arm, camera.start(), estimator=estimator)
    sim = InspectSurfaceEnv(preset="paper", include_depth=False)
    assert env.observation_space == sim.observation_space
    assert env.action_space == sim.action_space
    obs, _ = env.reset()
    assert env.observation_space.contains(obs) and obs["perception_valid"][0] == 1.0
    assert np.degrees(np.linalg.norm(obs["error_cam"])) == pytest.approx(30.0, abs=1.0)
    obs, reward, terminated, truncated, info = env.step(AdmittancePolicy().act(obs))
    assert env.observation_space.contains(obs) and not terminated and reward == 0.0
    assert info["sent"]["kind"] == "speedL" and len(arm.sent) == 1
    _, _, terminated, _, info = env.step(np.full(6, np.nan, dtype=np.float32))
    assert terminated and info["sent"]["kind"] == "speedStop" and not arm.sent[-1].any()
    env.close()
    sim.close()


def test_the_fused_estimator_folds_in_frames_on_the_real_env_path() -> None:
    arm: _StillArm | None = None
    camera = TwinCamera(SCENE, lambda: arm.read().q if arm else np.zeros(6), fps=90)
    arm = _StillArm(camera)
    env = RealInspectEnv(arm, camera.start(), estimator="fused")
    obs, info = env.reset()
    for _ in range(5):
        obs = env.observe()
    fusion = env._fusion
    assert fusion is not None and fusion.estimate.n_fused == 6
    # A still camera over a plane: the fused normal is the frames' own, averaged.
    raw = env._frame.estimate.normal
    assert np.degrees(np.arccos(np.clip(raw @ obs["normal_cam"], -1, 1))) < 0.5
    env.close()


def test_the_bridge_loads_the_range_calibrated_controller_by_name() -> None:
    from inspect_env.cli.real import load_policy
    from inspect_env.controllers.range_calibration import RangeCalibratedPolicy

    policy, needs_depth = load_policy("admittance-rangecal", 1 / 60)
    assert isinstance(policy, RangeCalibratedPolicy) and not needs_depth
    assert policy.ctrl_dt_s == pytest.approx(1 / 60)


def test_the_bridge_takes_the_curvature_policy_and_a_scanning_operator(capsys) -> None:
    from inspect_env.cli.real import load_policy
    from inspect_env.controllers.curvature import CurvatureFeedforwardPolicy

    policy, needs_depth = load_policy("admittance-curvature", 1 / 30)
    assert isinstance(policy, CurvatureFeedforwardPolicy) and not needs_depth
    argv = ["--robot", _host(7), "--keyboard", "--scan-speed", "0.02"]
    assert bridge_main(argv) == EXIT_REFUSED  # refused before connecting
    assert "not both" in capsys.readouterr().err


# --- faults injected in the twin, one by one ----------------------------------------------------
def _first(records: list[dict], reason: str) -> dict:
    return next(r for r in _cycles(records) if reason in r["safety"]["reasons"])


def _print_fatal_after(run: Run, what: str) -> None:
    fatal = next(r for r in _cycles(run.records) if r["safety"]["state"] == "fatal")
    print(f"{what} noticed after {(fatal['mono_s'] - run.t_fault) * 1e3:.0f} ms")


def _nothing_sent_after(records: list[dict], t_s: float) -> bool:
    return all(t <= t_s for t in _speed_l_times(records))


def test_a_half_open_link_is_held_then_left_at_once() -> None:
    """Packets stop, the connections stay open (no FIN, no RST): only the RTDE timestamp
    standing still shows it. The arm is held at zero twist after ``state_stale_s``, the link
    declared dead after ``link_dead_s``."""
    run = _run(13, AdmittancePolicy(), 5.0, lambda tw, cam: tw.kill("silent"))
    assert run.result.exit_code == EXIT_SAFETY and run.result.reason == "link_lost"
    hold = _first(run.records, "state_stale")
    dead = _dead_cycles(run.records)[0]
    assert "no RTDE data" in dead["safety"]["message"]
    print(
        f"half-open link: hold after {(hold['mono_s'] - run.t_fault) * 1e3:.0f} ms, dead after "
        f"{(dead['mono_s'] - run.t_fault) * 1e3:.0f} ms"
    )
    assert hold["mono_s"] - run.t_fault < LIMITS.state_stale_s + 0.15
    assert dead["mono_s"] - run.t_fault < RtdeArmConfig().link_dead_s + 0.15
    held = [r for r in _cycles(run.records) if hold["mono_s"] <= r["mono_s"] < dead["mono_s"]]
    assert all(r["safety"]["state"] == "hold" for r in held)
    assert _nothing_sent_after(run.records, dead["mono_s"])
    assert run.t_end - dead["mono_s"] < 0.5


@pytest.mark.parametrize(
    "k, fault", [(14, RtdeFault(delay_s=0.05)), (15, RtdeFault(burst_s=0.05))], ids=str
)
def test_delayed_or_bursty_rtde_packets_are_ridden_out(k: int, fault: RtdeFault) -> None:
    run = _run(k, AdmittancePolicy(), 3.0, lambda tw, cam: tw.set_rtde_fault(fault))
    assert run.result.exit_code == EXIT_OK, run.result.message
    assert not _dead_cycles(run.records)


def test_an_rtde_output_rate_drop_holds_the_arm_or_ends_the_run() -> None:
    """500 -> 6.7 Hz: the arm holds whenever the state is older than ``state_stale_s``
    (0.15 s between packets, well inside ``link_dead_s`` even when a loaded host delays one);
    500 -> 1 Hz: the data stands still for ``link_dead_s``: a lost link."""
    five_hz, one_hz = RtdeFault(rate_divisor=75), RtdeFault(rate_divisor=500)
    run = _run(16, AdmittancePolicy(), 3.0, lambda tw, cam: tw.set_rtde_fault(five_hz))
    assert run.result.exit_code == EXIT_OK, run.result.message
    assert _first(run.records, "state_stale")["mono_s"] - run.t_fault < 0.3
    run = _run(25, AdmittancePolicy(), 5.0, lambda tw, cam: tw.set_rtde_fault(one_hz))
    assert run.result.exit_code == EXIT_SAFETY and run.result.reason == "link_lost"
    dead = _dead_cycles(run.records)[0]
    print(f"500 -> 1 Hz: dead after {(dead['mono_s'] - run.t_fault) * 1e3:.0f} ms")
    assert _nothing_sent_after(run.records, dead["mono_s"])


def test_an_emergency_stop_mid_motion_stops_and_is_named() -> None:
    run = _run(17, AdmittancePolicy(), 5.0, lambda tw, cam: tw.emergency_stop())
    assert run.result.exit_code == EXIT_SAFETY and run.result.reason == "safety_stop"
    _print_fatal_after(run, "emergency stop")
    assert "ROBOT_EMERGENCY_STOP" in run.result.message and "pendant" in run.result.message
    assert _nothing_sent_after(run.records, run.t_fault_done + 0.1)
    assert run.final is not None and run.final.safety_mode == 7


def test_leaving_remote_control_stops_the_run() -> None:
    run = _run(18, AdmittancePolicy(), 5.0, lambda tw, cam: tw.leave_remote_control())
    assert run.result.exit_code == EXIT_SAFETY and run.result.reason == "program_stopped"
    _print_fatal_after(run, "leaving Remote Control")
    assert "Remote Control" in run.result.message
    assert _nothing_sent_after(run.records, run.t_fault_done + 0.1)
    assert run.final is not None and run.final.is_at_rest(2e-3)


def test_leaving_remote_control_is_named_as_such_even_right_after_a_stall_of_the_bridge() -> None:
    """The pendant's switch to Local control during a stall of the bridge: the controller's
    dashboard says why the program stopped, so the stall is not blamed (CI had one 80 ms gap
    just before this test's Remote Control change and named the run ``bridge_stalled``)."""
    hook: list[Callable[[], None]] = []  # filled by ``during`` at 1 s; the stall is at 2 s
    operator = _StallingOperator(60, 0.4, lambda: hook[0]())
    run = _run(42, AdmittancePolicy(), 5.0, lambda tw, cam: hook.append(tw.leave_remote_control),
               operator=operator)  # fmt: skip
    message = run.result.message
    assert next(r for r in run.records if r.get("event") == "stall")["gap_s"] >= 0.4
    assert run.result.exit_code == EXIT_SAFETY and run.result.reason == "program_stopped", message
    assert "the robot left Remote Control" in message and "a stall came just before" in message
    assert run.stop_reason == "left Remote Control"


def test_a_dashboard_that_refuses_or_stays_mute_is_refused_before_any_motion(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from inspect_env.core.errors import BridgeError
    from inspect_env.real.arm import preflight

    with TwinProcess(host=_host(19)) as twin:
        twin.set_dashboard_fault("refuse")
        t0 = time.monotonic()
        here = ["--robot", _host(19), "--camera", "twin", "--in-process"]
        assert bridge_main(here) == EXIT_REFUSED
        assert "dashboard server closed the connection" in capsys.readouterr().err
        assert time.monotonic() - t0 < 2.0
        twin.set_dashboard_fault("mute")
        with pytest.raises(BridgeError, match="cannot reach"):
            preflight(_host(19), timeout_s=0.3)
        assert twin.state().is_at_rest()
    assert mp.active_children() == []


def test_camera_frames_that_stop_hold_the_arm_then_stop_it() -> None:
    # At the arm's 10 Hz: at 2 Hz the twin's blocking speedStop (stale frame) runs its full
    # 0.5 s, for it waits on the actual TCP speed under 1e-4 m/s (a real arm's returns with
    # its ramp, in tens of ms), and the camera-lost stop comes past this test's bar.
    run = _run(20, AdmittancePolicy(), 5.0, lambda tw, cam: cam.inject("stop"), watchdog_hz=10.0)
    assert run.result.exit_code == EXIT_SAFETY and run.result.reason == "camera_lost"
    assert "camera" in run.result.message
    holds = [r for r in _cycles(run.records) if "camera" in r]
    assert holds and all(r["sent"]["kind"] in ("speedL", "speedStop") for r in holds)
    stop = next(r for r in run.records if r.get("event") == "stop")
    lost_s = stop["mono_s"] - run.t_fault
    print(
        f"camera stopped: first hold after {(holds[0]['mono_s'] - run.t_fault) * 1e3:.0f} ms, "
        f"stop after {lost_s * 1e3:.0f} ms"
    )
    assert stop["sent"]["kind"] == "speedStop" and lost_s < LIMITS.camera_timeout_s + 0.2
    assert run.final is not None and run.final.is_at_rest(2e-3)


def test_late_camera_frames_are_ridden_out() -> None:
    run = _run(21, AdmittancePolicy(), 3.0, lambda tw, cam: cam.inject("late", 0.05))
    assert run.result.exit_code == EXIT_OK, run.result.message
    assert not [r for r in _cycles(run.records) if "camera" in r]


@pytest.mark.parametrize("k, fault", [(22, "nan"), (23, "zero")])
def test_nan_or_zero_depth_frames_hold_then_stop_the_arm(k: int, fault: str) -> None:
    run = _run(k, AdmittancePolicy(), 3.5, lambda tw, cam: cam.inject(fault))
    assert run.result.exit_code == EXIT_OK, run.result.message
    hold, lost = _first(run.records, "perception_hold"), _first(run.records, "perception_lost")
    print(
        f"{fault} depth: hold after {(hold['mono_s'] - run.t_fault) * 1e3:.0f} ms, "
        f"stop after {(lost['mono_s'] - run.t_fault) * 1e3:.0f} ms"
    )
    assert hold["mono_s"] - run.t_fault < 0.2
    after = [r for r in _cycles(run.records) if r["mono_s"] >= hold["mono_s"]]
    speeds = [np.linalg.norm(r["sent"].get("twist_cam", np.zeros(6))) for r in after]
    assert all(b <= a + 1e-9 for a, b in zip(speeds, speeds[1:], strict=False))  # only slowing down
    assert lost["sent"]["kind"] == "speedStop"
    assert run.final is not None and run.final.is_at_rest(2e-3)


# --- flags and policy files, refused before any motion ------------------------------------------
@pytest.mark.parametrize(
    "flags, words",
    [
        (["--v-max", "5"], "--v-max must be in (0, 0.25] m/s, got 5"),
        (["--w-max", "3"], "--w-max must be in (0, 1] rad/s"),
        (["--duration", "-1"], "--duration must be in (0, 3600] s"),
        (["--duration", "nan"], "--duration must be in (0, 3600] s"),
        (["--v-max", "fast"], "--v-max must be a number"),
    ],
)
def test_limit_flags_outside_their_ranges_are_refused(
    flags: list[str], words: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert bridge_main(["--robot", _host(24), *flags]) == EXIT_REFUSED
    assert words in capsys.readouterr().err


def test_an_unwritable_log_is_refused_before_anything_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = str(tmp_path / "no_such_dir" / "log.jsonl")
    assert bridge_main(["--robot", _host(24), "--log", log]) == EXIT_REFUSED
    assert "cannot write the log" in capsys.readouterr().err


def test_a_policy_file_unlike_its_record_is_refused_before_unpickling(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil
    import zipfile

    import stable_baselines3 as sb3

    from inspect_env.cli.real import load_policy
    from inspect_env.core.errors import ModelError

    def unpickle(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("the file was unpickled")

    for algo in ("SAC", "PPO"):
        monkeypatch.setattr(getattr(sb3, algo), "load", unpickle)
    shipped = Path(__file__).parents[1] / "models" / "policies" / "residual_sac_bc.zip"
    wrong_algo = tmp_path / "a.zip"
    shutil.copy(shipped, wrong_algo)
    config = json.loads(shipped.with_suffix(".json").read_text())
    wrong_algo.with_suffix(".json").write_text(json.dumps({**config, "algorithm": "PPO"}))
    with pytest.raises(ModelError, match="before unpickling.*SAC policy, its run config says PPO"):
        load_policy(str(wrong_algo), 1 / 30)
    foreign = tmp_path / "b.zip"  # its pickle would import a module from outside SB3
    with zipfile.ZipFile(shipped) as src, zipfile.ZipFile(foreign, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "data":
                record = json.loads(data)
                record["policy_class"]["__module__"] = "somewhere.else"
                data = json.dumps(record).encode()
            dst.writestr(item, data)
    shutil.copy(shipped.with_suffix(".json"), foreign.with_suffix(".json"))
    with pytest.raises(ModelError, match="'somewhere.else', not from stable_baselines3"):
        load_policy(str(foreign), 1 / 30)
    assert bridge_main(["--robot", _host(24), "--in-process", "--policy", str(foreign)]) == 2
    assert "refused before unpickling" in capsys.readouterr().err


def test_the_twin_command_injects_a_fault_when_asked() -> None:
    from inspect_env.cli.real import twin_main
    from inspect_env.real.arm import dashboard_query

    done: list[int] = []
    argv = ["--host", _host(26), "--fault", "kill-reset", "--fault-at", "1.0"]
    thread = threading.Thread(target=lambda: done.append(twin_main(argv)), daemon=True)
    thread.start()
    give_up = time.monotonic() + 30.0
    while time.monotonic() < give_up:  # the MuJoCo scene takes a while to build
        try:
            assert dashboard_query(_host(26), ["robotmode"], 1.0) == ["Robotmode: RUNNING"]
            break
        except OSError:
            time.sleep(0.1)
    thread.join(10.0)
    assert done == [0]  # the kill stopped the twin's clock, so the command returned


def test_the_policy_worker_ends_with_its_run() -> None:
    """``PolicyRunner.close`` ends the worker after its call in progress: a bridge run had
    left one thread, and its policy, behind for the life of the process."""
    from inspect_env.real.bridge import PolicyRunner

    class Slow:
        def act(self, obs: Any) -> np.ndarray:
            time.sleep(0.2)
            return np.zeros(6)

    runner = PolicyRunner(Slow())
    action, _ = runner.act(None, 0.05, 1.0)  # late: the call is still running
    assert action is None and runner.worker.is_alive()
    runner.close()
    runner.worker.join(2.0)
    assert not runner.worker.is_alive()
