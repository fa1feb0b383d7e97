"""The bridge: any ``Policy`` driving the real arm (or the twin) at the camera rate, supervised.

One cycle (``RealInspectEnv`` does the arm, camera and supervisor work):
frame (the camera paces the loop; perception runs on it) -> observation (shared
``build_observation``) -> policy, run in a worker thread with a deadline -> supervisor ->
speedL (or speedStop) -> one JSON line in the log: ``t_s`` (since start), ``mono_s``
(``time.monotonic``), ``cycle``, ``obs`` (summary), ``truth`` (twin camera only),
``commanded_twist_cam``, ``sent``, ``safety`` (``state``, ``reasons`` as ``Reason`` values,
``message``).
The first line is ``{"event": "start", ...}``, the last ``{"event": "end", "exit_code",
"reason", ...}``.

Deadlines (``SupervisorConfig``): ``policy_deadline_s`` (50 ms) covers ``policy.act`` alone,
from the observation handed over to the answer; perception and the frame's transport are
covered by the frame's age at supervision (``stale_frame_s``). One late answer holds the arm
for that cycle (zero twist through the acceleration limit) and the run goes on; a call still
unanswered ``policy_stall_s`` (80 ms) after it began, or ``policy_late_max`` late answers in a
row, stop the arm (fatal): the stop goes out before the controller's RTDE watchdog (100 ms)
would trip. No frame within two frame periods: a zero-twist cycle on the old observation keeps
the watchdog fed (the supervisor turns it into a stop once the frame is stale); none for
``camera_timeout_s`` -> stop, fatal.

Ends: ``duration_s`` reached -> speedStop, exit 0. A fatal supervisor decision (link lost,
protective or emergency stop, program stopped, NaN/Inf twist, stalled policy, workspace,
camera lost) -> speedStop where the link still lives, exit 3. Ctrl-C (``KeyboardInterrupt``
anywhere, also raised by the policy) -> speedStop, exit 130. Any other exception -> speedStop,
exit 1. In every case the arm is left (on a dead link without waiting for anything) and
``message`` says what happened.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np

from inspect_env.core.errors import BridgeError
from inspect_env.core.realtime import frozen_heap
from inspect_env.real.arm import LEFT_REMOTE_CONTROL
from inspect_env.real.camera import FrameTimeout
from inspect_env.real.env import RealInspectEnv
from inspect_env.real.outcome import (  # noqa: F401  (re-exported: the bridge's exit codes)
    EXIT_CRASH,
    EXIT_ERROR,
    EXIT_INTERRUPT,
    EXIT_OK,
    EXIT_REFUSED,
    EXIT_SAFETY,
    BridgeResult,
)
from inspect_env.real.recording import RecordingError
from inspect_env.real.supervisor import Decision, Reason, describe


class PolicyRunner:
    """Runs ``policy.act`` in one daemon worker thread, so a call can be given a deadline.

    A call that misses its deadline keeps running; the next ``act`` waits for it until
    ``stall_s`` after it began, drops its answer (it is for an older observation) and asks
    again; if it has not answered by then, the policy has stalled."""

    _CLOSE = object()  # the job that ends the worker

    def __init__(self, policy: Any) -> None:
        self.policy = policy
        self._jobs: queue.Queue[Any] = queue.Queue()
        self._results: queue.Queue[tuple[Any, BaseException | None]] = queue.Queue()
        self._pending_since: float | None = None
        self.worker = threading.Thread(target=self._work, name="policy", daemon=True)
        self.worker.start()

    def close(self) -> None:
        """End the worker once its call in progress (if any) returns; each run had left one
        thread and its policy behind, for as long as the process lived."""
        self._jobs.put(self._CLOSE)

    def _work(self) -> None:
        while True:
            obs = self._jobs.get()
            if obs is self._CLOSE:
                return
            try:
                self._results.put((self.policy.act(obs), None))
            except BaseException as exc:  # handed to the bridge, KeyboardInterrupt included
                self._results.put((None, exc))

    def act(self, obs: Any, deadline_s: float, stall_s: float) -> tuple[Any, float]:
        """``(action, seconds)``: ``(None, seconds > deadline_s)`` for a late answer,
        ``(None, inf)`` for a call still unanswered ``stall_s`` after it began."""
        if self._pending_since is not None:
            left = self._pending_since + stall_s - time.monotonic()
            try:
                _, exc = self._results.get(timeout=max(left, 0.0))
            except queue.Empty:
                return None, float("inf")
            self._pending_since = None
            if exc is not None:
                raise exc
        t0 = time.monotonic()
        self._jobs.put(obs)
        try:
            action, exc = self._results.get(timeout=deadline_s)
        except queue.Empty:
            self._pending_since = t0
            return None, time.monotonic() - t0
        if exc is not None:
            raise exc
        return action, time.monotonic() - t0


class PolicyMismatch(BridgeError):
    """The policy does not fit the env's spaces; found before any motion."""


def check_action(action: Any) -> np.ndarray:
    """The policy's first action must be (6,) numeric: refused before any motion otherwise."""
    a = np.asarray(action)
    if a.dtype.kind not in "fiu" or a.shape != (6,):
        raise PolicyMismatch(
            f"the policy returned {a.dtype} {a.shape}, the action space is float32 "
            "(6,) (camera twist in [-1, 1]): a policy for another env?"
        )
    return a


STALL_BLAME_S = 1.0  # a program stop seen this soon after a stall of ours is blamed on it
# A gap this close to the watchdog period is a stall: the controller measures the gap on its
# own clock, after transport, so a gap of just the watchdog period trips it (docs/deploy.md);
# the longest gap the loop makes on purpose is a frame timeout, 2 frame periods.
STALL_FRACTION = 0.75
DEFAULT_WATCHDOG_S = 0.1  # the UR RTDE watchdog the bridge arms (10 Hz), when the arm says none
PHASES = {  # the parts of a cycle a stall's gap is split into (Stall.phases_s)
    "apply": "the supervisor and the speedL call",
    "log": "writing the log line",
    "record": "handing the cycle to the recorder",
    "observe": "waiting for the next frame and perceiving it",
    "policy": "the policy",
}


@dataclass(frozen=True)
class Stall:
    """A gap between two of the bridge's own cycles longer than ``STALL_FRACTION`` of the
    controller's watchdog period: ``gap_s`` [s] from the start of cycle ``after_cycle`` to the
    next one, which began at ``ended_s`` (``time.monotonic``); ``cpu_s``: CPU time the process
    got meanwhile (near 0: descheduled, the machine was busy; near ``gap_s``: our own code ran
    that long)."""

    gap_s: float
    after_cycle: int
    ended_s: float
    cpu_s: float
    phases_s: dict[str, float] = field(default_factory=dict)  # where the gap went [s]

    def describe(self, watchdog_s: float) -> str:
        cause = (
            f"it had {self.cpu_s:.3f} s of CPU in that time: it waited, or the machine was "
            "too busy to run it"
            if self.cpu_s < 0.5 * self.gap_s
            else f"it computed for {self.cpu_s:.3f} s of it"
        )
        if self.phases_s:
            slowest = max(self.phases_s, key=self.phases_s.__getitem__)
            cause += f"; {self.phases_s[slowest]:.3f} s of the gap was in {PHASES[slowest]}"
        return (
            f"the bridge process stalled for {self.gap_s:.3f} s between cycles "
            f"{self.after_cycle} and {self.after_cycle + 1} ({cause}; the controller's RTDE "
            f"watchdog allows {watchdog_s:.2f} s without a command)"
        )


@dataclass(frozen=True)
class StopCall:
    """The supervisor's last non-fatal ``speedStop``: sent in ``cycle``, the call took
    ``took_s`` [s] (it returns when the arm is at rest), for ``reason`` (a ``Reason`` value),
    ``message`` the supervisor's text. A long one is a gap of ours, not a stall."""

    cycle: int
    took_s: float
    reason: str
    message: str


class Bridge:
    """The loop (module docstring) over ``env`` with ``policy``, logging to ``log``.

    Every cycle record carries ``gap_s``, the time since the previous cycle began; a gap near
    the arm's watchdog period (``STALL_FRACTION``) is a stall of this process (``Stall``),
    logged as an ``{"event": "stall"}`` line, and a program stop that follows it is named as
    such."""

    def __init__(
        self,
        env: RealInspectEnv,
        policy: Any,
        log: IO[str] | None = None,
        duration_s: float | None = None,
        recorder: Any = None,
    ) -> None:
        self.env, self.policy, self.log, self.duration_s = env, policy, log, duration_s
        self.recorder = recorder  # a recording.BridgeRecorder (--record DIR), or None
        self._t0 = time.monotonic()
        self._runner: PolicyRunner | None = None
        self.cycles = 0
        self._log_lost = ""
        self._last_cycle: tuple[float, float] | None = None  # (monotonic, process CPU) [s]
        self.stall: Stall | None = None  # the last stall longer than the watchdog period
        self.max_gap_s = 0.0
        self._stop_call: StopCall | None = None
        self._phases: dict[str, float] = {}  # time per phase since the current cycle began [s]
        self._mark_s = 0.0
        self.watchdog_s = getattr(env.arm, "watchdog_period_s", None) or DEFAULT_WATCHDOG_S

    def _write(self, record: dict[str, Any]) -> None:
        if self.log is None:
            return
        try:
            self.log.write(json.dumps(record, default=str) + "\n")
            self.log.flush()
        except (OSError, ValueError) as exc:  # the file or the watcher's pipe is gone
            self.log, self._log_lost = None, f"the log could not be written ({exc})"

    def run(self) -> BridgeResult:
        """Run until the duration, a fault, Ctrl-C or an exception; always leaves the arm."""
        self._t0 = time.monotonic()
        self._write(
            {
                "event": "start",
                "arm": self.env.arm.model,
                "dry_run": self.env.dry_run,
                "fps": self.env.camera.fps,
                "watchdog_s": getattr(self.env.arm, "watchdog_period_s", None),
                "limits": self.env.supervisor.config.__dict__,
            }
        )
        try:
            with frozen_heap():  # no full collection of the set-up's objects mid-loop
                result = self._loop()
        except KeyboardInterrupt:
            self._stop("Ctrl-C")
            result = self._result(EXIT_INTERRUPT, "interrupted (Ctrl-C): arm stopped")
        except PolicyMismatch as exc:
            self._stop(str(exc))
            result = self._result(EXIT_REFUSED, f"refused before any motion: {exc}")
        except BridgeError as exc:
            self._stop(str(exc))
            result = self._result(EXIT_ERROR, f"bridge error: {exc}; arm stopped")
        except Exception as exc:
            self._stop(f"exception {exc!r}")
            result = self._result(
                EXIT_ERROR, f"unexpected {type(exc).__name__}: {exc}; arm stopped"
            )
        finally:
            self.env.close()
            if self._runner is not None:
                self._runner.close()
        if self.recorder is not None:
            self.recorder.close({"exit_code": result.exit_code, "reason": result.reason})
        self._write(
            {
                "event": "end",
                "t_s": self._elapsed(),
                "exit_code": result.exit_code,
                "message": result.message,
                "cycles": result.cycles,
                "reason": result.reason,
            }
        )
        return result

    def _loop(self) -> BridgeResult:
        env = self.env
        cfg = env.supervisor.config
        runner = self._runner = PolicyRunner(self.policy)
        self.policy.reset()
        obs, info = env.reset()
        first, late = True, 0
        started = time.monotonic()  # the duration counts policy cycles, not the reset before
        while self.duration_s is None or time.monotonic() - started < self.duration_s:
            k = 10.0 if first else 1.0  # the first call may warm up (imports, JIT, caches)
            action, policy_s = runner.act(obs, k * cfg.policy_deadline_s, k * cfg.policy_stall_s)
            self._mark("policy")
            if first and action is not None:
                check_action(action)
                first = False
            late = late + 1 if policy_s > cfg.policy_deadline_s else 0
            action = np.zeros(6) if action is None else action
            decision = self._cycle(action, policy_s, late, info, obs)
            if decision.fatal:
                return self._fatal(decision)
            obs, info = self._next_observation()
            if obs is None:
                return self._fatal(info["decision"])
        self._stop("duration reached")
        return self._result(EXIT_OK, f"done: {self.duration_s} s, arm stopped")

    def _mark(self, phase: str) -> None:
        """Add the time since the last mark to ``phase`` (``PHASES``) of the current cycle."""
        now = time.monotonic()
        self._phases[phase] = self._phases.get(phase, 0.0) + now - self._mark_s
        self._mark_s = now

    def _gap(self) -> float:
        """Time since the previous cycle began [s]; notes a stall past the watchdog period,
        with the phases the gap was spent in."""
        now, cpu = time.monotonic(), time.process_time()
        last, self._last_cycle = self._last_cycle, (now, cpu)
        phases, self._phases, self._mark_s = self._phases, {}, now
        if last is None:
            return 0.0
        gap = now - last[0]
        self.max_gap_s = max(self.max_gap_s, gap)
        if gap > STALL_FRACTION * self.watchdog_s:
            phases = {k: round(v, 4) for k, v in phases.items()}
            self.stall = Stall(gap, self.cycles - 1, now, cpu - last[1], phases)
            self._write(
                {
                    "event": "stall",
                    "t_s": self._elapsed(),
                    "mono_s": round(now, 4),
                    "gap_s": round(gap, 4),
                    "after_cycle": self.cycles - 1,
                    "cpu_s": round(cpu - last[1], 4),
                    "phases_s": phases,
                }
            )
        return gap

    def _cycle(
        self, action: Any, policy_s: float, late: int, info: dict[str, Any], obs: Any = None
    ) -> Decision:
        gap = self._gap()
        record = self.env.apply(action, policy_s, late)
        self._mark("apply")
        decision: Decision = record.pop("decision")
        sent = record.get("sent") or {}
        if sent.get("kind") == "speedStop" and decision.reasons and not decision.fatal:
            took = float(sent.get("took_s", 0.0))
            reason = decision.reasons[0].value
            self._stop_call = StopCall(self.cycles, took, reason, decision.message)
        line = {
            "t_s": self._elapsed(),
            "mono_s": round(time.monotonic(), 4),
            "cycle": self.cycles,
            "gap_s": round(gap, 4),
            **info,
            **record,
        }
        self._write(line)
        self._mark("log")
        if self.recorder is not None and obs is not None:
            try:
                self.recorder.cycle(line, obs, self.env)
            except RecordingError as exc:  # no run without its record
                raise BridgeError(str(exc)) from exc
            self._mark("record")
        self.cycles += 1
        if self._log_lost:  # no run without its record
            raise BridgeError(self._log_lost)
        return decision

    def _next_observation(self) -> tuple[Any, dict[str, Any]]:
        """The next observation; while no frame comes, supervised zero-twist cycles on the old
        one (the supervisor stops them once that frame is stale) keep the watchdog fed. No frame
        for ``camera_timeout_s``: ``(None, {"decision": <fatal CAMERA_LOST>})``."""
        env, cfg = self.env, self.env.supervisor.config
        since = time.monotonic()
        while True:
            try:
                obs = env.observe(timeout_s=2.0 / env.camera.fps)
                self._mark("observe")
                return obs, env.cycle_info()
            except FrameTimeout as exc:
                self._mark("observe")
                waited = time.monotonic() - since
                if waited > cfg.camera_timeout_s:
                    detail = f"none for {waited:.2f} s: {exc}"
                    self._stop(describe(Reason.CAMERA_LOST, detail))
                    fatal = Decision(
                        np.zeros(6), True, True, (Reason.CAMERA_LOST,), "fatal", detail
                    )
                    return None, {"decision": fatal}
                info = {"camera": f"no frame for {waited:.3f} s"}
                self._cycle(np.zeros(6), 0.0, 0, info, self.env.last_observation())

    def _fatal(self, decision: Decision) -> BridgeResult:
        stall = self.stall  # a stall this recent is a cause (judged before asking the arm)
        if stall is not None and time.monotonic() - stall.ended_s >= STALL_BLAME_S:
            stall = None
        if decision.reasons[0] is Reason.PROGRAM_STOPPED:
            cause = self.env.arm.program_stop_cause()  # the controller's word beats timing
            if cause == LEFT_REMOTE_CONTROL:
                message = (
                    f"stopped: {decision.message}: the robot left Remote Control (the pendant "
                    "was switched to Local control), which stopped the program. Switch it back "
                    "to Remote Control (Settings > System > Remote Control), then start the "
                    "bridge again"
                )
                if stall is not None:
                    message += f" (a stall came just before: {stall.describe(self.watchdog_s)})"
                return self._result(EXIT_SAFETY, message, decision.reasons[0].value)
        if stall is not None:
            stop = self._stop_call
            if (
                decision.reasons[0] is Reason.PROGRAM_STOPPED
                and stop is not None
                and stop.cycle == stall.after_cycle
                and stop.took_s >= 0.5 * stall.gap_s
            ):  # our own speedStop blocked past the watchdog: the stop's reason is the cause
                message = (
                    f"stopped: {stop.message}; the speedStop that stopped the arm took "
                    f"{stop.took_s:.3f} s "
                    "(it returns when the arm is at rest), longer than the controller's RTDE "
                    f"watchdog allows without a command ({self.watchdog_s:.2f} s), which then "
                    "stopped the program. The robot is fine"
                )
                return self._result(EXIT_SAFETY, message, stop.reason)
            if decision.reasons[0] is Reason.PROGRAM_STOPPED:
                message = _stall_advice(
                    f"{stall.describe(self.watchdog_s)}; the controller's "
                    "RTDE watchdog stopped the program"
                )
                return self._result(EXIT_SAFETY, message, Reason.BRIDGE_STALLED.value)
            message = f"{_advice(decision)} (right after {stall.describe(self.watchdog_s)})"
            return self._result(EXIT_SAFETY, message, decision.reasons[0].value)
        return self._result(EXIT_SAFETY, _advice(decision), decision.reasons[0].value)

    def _stop(self, reason: str) -> None:
        try:
            record = self.env.stop(reason)
        except Exception as exc:  # the stop itself failed: say so, keep shutting down
            record = {"kind": "failed", "error": repr(exc), "stop_reason": reason}
        self._write(
            {
                "t_s": self._elapsed(),
                "mono_s": round(time.monotonic(), 4),
                "event": "stop",
                "sent": record,
            }
        )

    def _elapsed(self) -> float:
        return round(time.monotonic() - self._t0, 4)

    def _result(self, code: int, message: str, reason: str = "") -> BridgeResult:
        return BridgeResult(code, message, self.cycles, reason)


def _stall_advice(what: str) -> str:
    return (
        f"stopped: {what}. The robot is fine: start the bridge again, at a higher priority "
        "(chrt -f 10 or nice -n -10), on isolated cores (taskset), or on a quieter machine "
        "(docs/deploy.md, Stalls)"
    )


def _advice(decision: Decision) -> str:
    """The operator's message for a fatal supervisor decision."""
    reason, text = decision.reasons[0], decision.message
    if reason is Reason.SAFETY_STOP:
        return (
            f"stopped: {text}. Inspect the cause on the pendant, unlock the protective "
            "stop there (an emergency stop: release it), then start the bridge again"
        )
    if reason is Reason.LINK_LOST:
        return (
            f"stopped: {text}: nothing more was sent. Check the controller and the "
            "network; the controller's own watchdog has stopped the program"
        )
    if reason is Reason.PROGRAM_STOPPED:
        return (
            f"stopped: {text}: the program was stopped on the controller (pendant stop, "
            "the RTDE watchdog, or the robot left Remote Control); check the pendant"
        )
    if reason in (Reason.POLICY_STALLED, Reason.POLICY_TOO_SLOW):
        return f"stopped: {text}: speedStop sent. Make the policy faster or raise the deadline"
    if reason is Reason.CAMERA_LOST:
        return f"stopped: {text}: speedStop sent. Check the camera's cable and USB 3 port"
    return f"stopped by the safety supervisor: {text}"
