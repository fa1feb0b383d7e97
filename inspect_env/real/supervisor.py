"""The safety supervisor of the real-arm loop: a pure function of one cycle's inputs.

Every cycle the bridge hands :meth:`Supervisor.check` what the policy asked for (a camera-frame
twist ``twist_cam = (v, w)`` [m/s, rad/s] about the camera origin, which is the active TCP) and
what the robot and the camera report; it answers a :class:`Decision`: the twist to send (or a
stop), whether the stop ends the run, and the reasons, for the log. Checks, in order:

1. link / safety: RTDE link down, a safety mode other than NORMAL, or the program not
   running -> stop, fatal (nothing more may be sent); robot state older than
   ``state_stale_s`` (the RTDE data stood still; a starved receive thread on a loaded PC, or
   the start of a half-open link, which the arm declares dead later) -> "hold" at zero twist;
2. the policy: a call still unanswered ``policy_stall_s`` after it began (``policy_s`` is
   ``inf``), or ``policy_late_max`` late answers in a row -> stop, fatal; one answer later than
   ``policy_deadline_s`` -> "hold": the twist is zero for this cycle (through the acceleration
   limit, so the arm decelerates) and the run goes on;
3. the twist is not 6 finite numbers (NaN, Inf) -> stop, fatal;
4. stale frame (the observation is older than ``stale_frame_s``) -> stop, not fatal;
5. perception invalid -> no orientation correction: only the operator's command passes
   ("hold"); invalid for longer than ``perception_timeout_s`` -> stop (not fatal);
6. TCP outside the workspace box -> stop, fatal; a base-frame linear component that would
   leave the box within ``lookahead_s`` is zeroed;
7. standoff (optical-axis distance to the surface, from perception) outside
   ``standoff_range_m``: the part of ``v_z`` (camera) that makes it worse is zeroed;
8. ``|v| <= v_max_mps`` and ``|w| <= w_max_radps``: the whole twist is scaled by one factor
   (its direction, so the orbit ``v = w x r``, is kept);
9. acceleration: the change from the previously sent twist is scaled so
   ``|dv| <= accel_max * dt`` and ``|dw| <= accel_max * dt`` (``dt`` the cycle period).

A stop is sent as ``speedStop(accel_max)``; the twist of a stop decision is zero.
Every check that acts names itself with a :class:`Reason` (machine-readable, the log's
``safety.reasons``); the operator's text is derived from it (:func:`describe`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from inspect_env.core.config import require
from inspect_env.core.frames import pose_to_T, rotate_twist
from inspect_env.core.task import TASK

F = NDArray[np.float64]


class Reason(Enum):
    """Why the supervisor changed or stopped a command; ``value`` is the name in the log."""

    LINK_LOST = "link_lost"
    SAFETY_STOP = "safety_stop"
    PROGRAM_STOPPED = "program_stopped"
    POLICY_STALLED = "policy_stalled"
    POLICY_TOO_SLOW = "policy_too_slow"
    POLICY_LATE = "policy_late"
    STATE_STALE = "state_stale"
    NON_FINITE_TWIST = "non_finite_twist"
    STALE_FRAME = "stale_frame"
    PERCEPTION_HOLD = "perception_hold"
    PERCEPTION_LOST = "perception_lost"
    OUTSIDE_WORKSPACE = "outside_workspace"
    WORKSPACE_BOX = "workspace_box"
    STANDOFF_RANGE = "standoff_range"
    SPEED_LIMIT = "speed_limit"
    ACCEL_LIMIT = "acceleration_limit"
    CAMERA_LOST = "camera_lost"  # raised by the bridge: no frame within the camera timeout
    # named by the bridge: its own loop stalled past the controller's watchdog, which then
    # stopped the program (the supervisor itself sees PROGRAM_STOPPED)
    BRIDGE_STALLED = "bridge_stalled"


_TEXT = {
    Reason.LINK_LOST: "link to the controller lost",
    Reason.SAFETY_STOP: "robot safety mode is not NORMAL (protective or emergency stop)",
    Reason.PROGRAM_STOPPED: "control program not running on the controller",
    Reason.POLICY_STALLED: "policy stalled (no answer)",
    Reason.POLICY_TOO_SLOW: "policy late several cycles in a row",
    Reason.POLICY_LATE: "policy late: hold at zero twist for one cycle",
    Reason.STATE_STALE: "robot state not fresh: hold at zero twist",
    Reason.NON_FINITE_TWIST: "policy twist is not 6 finite numbers",
    Reason.STALE_FRAME: "stale frame",
    Reason.PERCEPTION_HOLD: "perception invalid: hold",
    Reason.PERCEPTION_LOST: "perception invalid for too long",
    Reason.OUTSIDE_WORKSPACE: "TCP is outside the workspace box",
    Reason.WORKSPACE_BOX: "workspace box",
    Reason.STANDOFF_RANGE: "standoff range",
    Reason.SPEED_LIMIT: "speed limit",
    Reason.ACCEL_LIMIT: "acceleration limit",
    Reason.CAMERA_LOST: "no depth frame from the camera",
    Reason.BRIDGE_STALLED: "the bridge process stalled",
}


SAFETY_MODE_NAMES = {  # RTDE safety_mode (UR RTDE guide)
    1: "NORMAL",
    2: "REDUCED",
    3: "PROTECTIVE_STOP",
    4: "RECOVERY",
    5: "SAFEGUARD_STOP",
    6: "SYSTEM_EMERGENCY_STOP",
    7: "ROBOT_EMERGENCY_STOP",
    8: "VIOLATION",
    9: "FAULT",
}


def describe(reason: Reason, detail: str = "") -> str:
    """The operator's text for ``reason`` (with the cycle's ``detail``, if any)."""
    return f"{_TEXT[reason]} ({detail})" if detail else _TEXT[reason]


@dataclass(frozen=True)
class SupervisorConfig:
    """Limits of the supervisor (SI units); defaults suit the paper's task.

    ``v_max_mps`` is the task's own limit, 0.1 m/s (the admittance law's ``v_max``, which the
    shipped policies stay under): nothing the task needs is cut, and a policy that asks for
    more is scaled down rather than trusted with a margin."""

    v_max_mps: float = TASK.v_max_mps  # camera linear speed limit [m/s]: the task's v_max
    w_max_radps: float = 0.6  # camera angular speed limit (the task needs <= 0.33 rad/s)
    accel_max: float = 1.0  # [m/s^2, rad/s^2]: command change limit and speedL acceleration
    workspace_m: tuple[tuple[float, float], ...] = TASK.workspace_m
    standoff_range_m: tuple[float, float] = (0.07, 0.5)  # D405 ideal range
    lookahead_s: float = 0.1  # the workspace box is checked this far ahead
    perception_timeout_s: float = 1.0  # invalid perception longer than this -> stop
    policy_deadline_s: float = 0.05  # an answer later than this is late: hold one cycle
    policy_stall_s: float = 0.08  # a call unanswered this long has stalled: stop
    policy_late_max: int = 5  # this many late answers in a row: stop
    stale_frame_s: float = 0.2  # an observation older than this is stale
    state_stale_s: float = 0.1  # robot state (RTDE data) older than this: hold
    camera_timeout_s: float = 0.5  # no frame for this long: stop (the bridge holds meanwhile)

    def __post_init__(self) -> None:
        for name in (
            "v_max_mps",
            "w_max_radps",
            "accel_max",
            "lookahead_s",
            "perception_timeout_s",
            "policy_deadline_s",
            "policy_stall_s",
            "stale_frame_s",
            "state_stale_s",
            "camera_timeout_s",
        ):
            value = getattr(self, name)
            require(math.isfinite(value) and value > 0, f"{name} must be > 0, got {value!r}")
        require(
            len(self.workspace_m) == 3 and all(lo < hi for lo, hi in self.workspace_m),
            "workspace_m must be three (lo, hi) pairs with lo < hi [m, base frame]",
        )
        lo, hi = self.standoff_range_m
        require(0 <= lo < hi, f"standoff_range_m must satisfy 0 <= lo < hi, got {lo, hi}")
        require(
            self.policy_stall_s >= self.policy_deadline_s,
            f"policy_stall_s ({self.policy_stall_s}) must be >= policy_deadline_s "
            f"({self.policy_deadline_s})",
        )
        require(
            self.policy_late_max >= 1, f"policy_late_max must be >= 1, got {self.policy_late_max}"
        )


@dataclass(frozen=True)
class CycleInputs:
    """What one cycle knows besides the policy's twist (frames and units in the names).

    ``standoff_m``: optical-axis distance to the surface [m] (NaN when unknown).
    ``policy_s``: how long the policy took [s] (``inf``: stalled, no answer within
    ``policy_stall_s``); ``policy_late``: late answers in a row, this cycle's included.
    ``frame_age_s``: age of the observation's depth frame [s].
    ``safety_mode``: RTDE safety mode (for the message); ``link_detail``: why the link is dead;
    ``state_age_s``: age of the robot state (since the RTDE data last advanced) [s].
    """

    t_s: float
    dt_s: float
    tcp_pose_base: F
    operator_cmd_cam: F = field(default_factory=lambda: np.zeros(6))
    perception_valid: bool = True
    standoff_m: float = float("nan")
    policy_s: float = 0.0
    policy_late: int = 0
    frame_age_s: float = 0.0
    link_ok: bool = True
    safety_normal: bool = True
    program_running: bool = True
    safety_mode: int = 1
    link_detail: str = ""
    state_age_s: float = 0.0


@dataclass(frozen=True)
class Decision:
    """The supervisor's answer. ``stop``: send speedStop instead of ``twist_cam``; ``fatal``:
    the run must end; ``reasons``: every check that changed or stopped the command, the
    stopping one first; ``detail``: the first reason's numbers, for the message."""

    twist_cam: F
    stop: bool = False
    fatal: bool = False
    reasons: tuple[Reason, ...] = ()
    state: str = "ok"  # "ok" | "limited" | "hold" | "stop" | "fatal" (for the log)
    detail: str = ""

    @property
    def message(self) -> str:
        """The first reason as text ("" when nothing acted)."""
        return describe(self.reasons[0], self.detail) if self.reasons else ""


def twist_cam_to_base(twist_cam: ArrayLike, tcp_pose_base: ArrayLike) -> F:
    """Base-frame TCP twist of a camera-frame twist, the TCP being the camera (same origin)."""
    R_base_cam = pose_to_T(tcp_pose_base)[:3, :3]
    return rotate_twist(twist_cam, R_base_cam)


def scale_to_limits(twist: F, v_max: float, w_max: float) -> tuple[F, bool]:
    """``twist`` scaled by one factor so ``|v| <= v_max`` and ``|w| <= w_max``; changed?"""
    v, w = float(np.linalg.norm(twist[:3])), float(np.linalg.norm(twist[3:]))
    k = min(1.0, v_max / v if v > 0 else 1.0, w_max / w if w > 0 else 1.0)
    return twist * k, k < 1.0


def _stop(reason: Reason, fatal: bool, detail: str = "") -> Decision:
    return Decision(np.zeros(6), True, fatal, (reason,), "fatal" if fatal else "stop", detail)


class Supervisor:
    """Stateful wrapper of the checks: remembers the last sent twist and the perception loss."""

    def __init__(self, config: SupervisorConfig | None = None) -> None:
        self.config = config or SupervisorConfig()
        self.reset()

    def reset(self) -> None:
        """Forget the history: the arm is taken to be at rest."""
        self._last_sent = np.zeros(6)
        self._invalid_since_s: float | None = None

    def check(self, twist_cam: ArrayLike, inputs: CycleInputs) -> Decision:
        """The decision for this cycle (see the module docstring for the order of the checks)."""
        decision = self._check(twist_cam, inputs)
        self._last_sent = np.zeros(6) if decision.stop else decision.twist_cam.copy()
        return decision

    def _check(self, twist_cam: ArrayLike, x: CycleInputs) -> Decision:
        cfg = self.config
        if (robot := self._robot(x)) is not None:
            return robot
        reasons: list[Reason] = []
        tw = np.asarray(twist_cam, dtype=float).reshape(-1)
        if not x.policy_s <= cfg.policy_deadline_s:
            if not math.isfinite(x.policy_s):
                return _stop(Reason.POLICY_STALLED, True, f"none within {cfg.policy_stall_s} s")
            if x.policy_late >= cfg.policy_late_max:
                return _stop(
                    Reason.POLICY_TOO_SLOW,
                    True,
                    f"{x.policy_late} cycles over {cfg.policy_deadline_s} s",
                )
            reasons.append(Reason.POLICY_LATE)
            tw = np.zeros(6)
        if tw.shape != (6,) or not np.all(np.isfinite(tw)):
            return _stop(Reason.NON_FINITE_TWIST, True, str(tw.tolist()))
        if not x.state_age_s <= cfg.state_stale_s:
            reasons.append(Reason.STATE_STALE)
            tw = np.zeros(6)
        if not x.frame_age_s <= cfg.stale_frame_s:
            return _stop(Reason.STALE_FRAME, False, f"{x.frame_age_s:.3f} s old")
        tw, held = self._perception(tw, x, reasons)
        if held is not None:
            return held
        if Reason.POLICY_LATE in reasons or Reason.STATE_STALE in reasons:
            tw = np.zeros(6)  # a hold: not even the operator's command moves the arm
        p = np.asarray(x.tcp_pose_base, dtype=float)[:3]
        box = np.asarray(cfg.workspace_m, dtype=float)
        if np.any(p < box[:, 0]) or np.any(p > box[:, 1]):
            return _stop(Reason.OUTSIDE_WORKSPACE, True, f"TCP at {p.round(3).tolist()} m")
        tw = self._workspace(tw, x, box, reasons)
        tw = self._standoff(tw, x, reasons)
        tw, limited = scale_to_limits(tw, cfg.v_max_mps, cfg.w_max_radps)
        if limited:
            reasons.append(Reason.SPEED_LIMIT)
        tw = self._accel(tw, x.dt_s, reasons)
        held_now = any(
            r in reasons for r in (Reason.POLICY_LATE, Reason.STATE_STALE, Reason.PERCEPTION_HOLD)
        )
        state = "hold" if held_now else ("limited" if reasons else "ok")
        return Decision(tw, False, False, tuple(reasons), state)

    @staticmethod
    def _robot(x: CycleInputs) -> Decision | None:
        if not x.link_ok:
            return _stop(Reason.LINK_LOST, True, x.link_detail)
        if not x.safety_normal:
            name = SAFETY_MODE_NAMES.get(x.safety_mode, str(x.safety_mode))
            return _stop(Reason.SAFETY_STOP, True, f"safety mode {name}")
        if not x.program_running:
            return _stop(Reason.PROGRAM_STOPPED, True)
        return None

    def _perception(
        self, tw: F, x: CycleInputs, reasons: list[Reason]
    ) -> tuple[F, Decision | None]:
        if x.perception_valid:
            self._invalid_since_s = None
            return tw, None
        if self._invalid_since_s is None:
            self._invalid_since_s = x.t_s
        lost_s = x.t_s - self._invalid_since_s
        if lost_s > self.config.perception_timeout_s:
            return tw, _stop(Reason.PERCEPTION_LOST, False, f"{lost_s:.2f} s")
        reasons.append(Reason.PERCEPTION_HOLD)
        op = np.asarray(x.operator_cmd_cam, dtype=float).reshape(6)
        return (op if np.all(np.isfinite(op)) else np.zeros(6)), None

    def _workspace(self, tw: F, x: CycleInputs, box: F, reasons: list[Reason]) -> F:
        R_base_cam = pose_to_T(x.tcp_pose_base)[:3, :3]
        v_base = R_base_cam @ tw[:3]
        ahead = np.asarray(x.tcp_pose_base, dtype=float)[:3] + v_base * self.config.lookahead_s
        out = ((ahead < box[:, 0]) & (v_base < 0)) | ((ahead > box[:, 1]) & (v_base > 0))
        if not np.any(out):
            return tw
        reasons.append(Reason.WORKSPACE_BOX)
        v_base[out] = 0.0
        return np.concatenate([R_base_cam.T @ v_base, tw[3:]])

    def _standoff(self, tw: F, x: CycleInputs, reasons: list[Reason]) -> F:
        lo, hi = self.config.standoff_range_m
        d = x.standoff_m
        if not math.isfinite(d) or lo <= d <= hi:
            return tw
        if (d < lo and tw[2] > 0) or (d > hi and tw[2] < 0):  # v_z > 0 approaches
            reasons.append(Reason.STANDOFF_RANGE)
            tw = tw.copy()
            tw[2] = 0.0
        return tw

    def _accel(self, tw: F, dt_s: float, reasons: list[Reason]) -> F:
        step = self.config.accel_max * max(float(dt_s), 0.0)
        delta = tw - self._last_sent
        dv, dw = float(np.linalg.norm(delta[:3])), float(np.linalg.norm(delta[3:]))
        k = min(1.0, step / dv if dv > step else 1.0, step / dw if dw > step else 1.0)
        if k < 1.0:
            reasons.append(Reason.ACCEL_LIMIT)
            return self._last_sent + delta * k
        return tw
