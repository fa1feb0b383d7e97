"""The arm backend of the real-arm loop: a small interface and ``RtdeArm`` on ur_rtde 1.6.

``ArmBackend`` is what the bridge needs from an arm: ``read()`` one state per cycle,
``speed_l_cam(twist_cam)`` (a camera-frame twist ``(v, w)`` [m/s, rad/s] about the camera,
the active TCP), ``kick()`` the watchdog, ``speed_stop()``, ``close()``.

``RtdeArm`` (frames: design.md sections 4 and 9):
- connect: a pre-flight with plain sockets and their own timeouts (dashboard 29999: remote
  control, robot mode RUNNING, safety NORMAL; RTDE 30004 reachable) refuses an unreachable
  host or a robot in the wrong mode before ur_rtde is touched; ur_rtde's constructors then run
  under a hard deadline (``faulthandler``: the constructor holds the GIL, so no Python thread
  could time it out; past the deadline the process exits with a traceback, code 1);
- ``setTcp`` to the camera frame (``P_FLANGE_CAM_M``, axes of tool0); ``setWatchdog`` armed
  with the first motion command (setup may take longer than one watchdog period);
- per cycle: ``isConnected()`` of both interfaces, the RTDE timestamp advancing (its age is
  reported: the supervisor holds on data older than ``state_stale_s``; standing still for
  ``link_dead_s`` kills the link), the safety mode and the program state are read (never
  speedL's return value, which stays True on a dead link);
- ``speedL(R_base_cam v, R_base_cam w, accel)`` with ``R_base_cam`` from the live TCP pose;
- every blocking call (speedStop, stopScript, disconnect) runs in a worker thread bounded
  by its own timeout; past it the link is marked dead and never used again; on a dead link
  none is made and ``close`` returns at once, its disconnects left to a daemon thread.
  ur_rtde 1.6.5's disconnect holds the GIL while it runs (measured: every thread of the
  process stood still for 1.0 s while a dead link's disconnects ran, a while after ``close``
  had returned), so a program that runs the arm again in the same process (a test, a loop
  that reconnects) calls ``wait_closed`` first; the ``bridge`` command exits instead.
"""

from __future__ import annotations

import faulthandler
import re
import socket
import sys
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from inspect_env.core.config import require
from inspect_env.core.constants import P_FLANGE_CAM_M
from inspect_env.core.errors import BridgeError
from inspect_env.real.supervisor import twist_cam_to_base

F = NDArray[np.float64]
SAFETY_NORMAL = 1  # RTDE safety_mode NORMAL (REDUCED = 2 is also allowed to move)


@dataclass(frozen=True)
class ArmReading:
    """One cycle's arm state: poses [m, rad] and twists [m/s, rad/s] in base, the TCP being the
    camera; ``stamp_s`` the controller's clock [s]; ``link_ok`` False once the link is dead,
    ``link_detail`` then says why; ``data_age_s`` how long the RTDE data has stood still."""

    stamp_s: float
    tcp_pose_base: F
    tcp_twist_base: F
    q: F
    safety_mode: int
    link_ok: bool
    program_running: bool
    link_detail: str = ""
    data_age_s: float = 0.0  # since the RTDE timestamp last advanced [s]

    @property
    def safety_normal(self) -> bool:
        return self.safety_mode in (1, 2)


LEFT_REMOTE_CONTROL = "left Remote Control"  # a program_stop_cause: the pendant went Local


class ArmBackend(ABC):
    """The few calls the bridge makes on an arm (see the module docstring)."""

    #: How long the controller runs on without a command before it stops the program [s]
    #: (None: unknown). The bridge names its own stalls longer than this.
    watchdog_period_s: float | None = None
    model: str = "UR e-Series"  # what recordings name

    def sample(self) -> tuple[float, F] | None:
        """``(controller stamp [s], TCP twist in base (6,) [m/s, rad/s])`` now, from any
        thread, for the recorder's dense samples; None where the backend has none."""
        return None

    def program_stop_cause(self) -> str | None:
        """Why the control program stopped, where the controller can say (asked once, after
        a stop; bounded in time): ``LEFT_REMOTE_CONTROL`` when the pendant was switched to
        Local control, else None (a pendant stop and the RTDE watchdog look the same)."""
        return None

    @abstractmethod
    def read(self) -> ArmReading:
        """The arm's state now; never blocks."""

    @abstractmethod
    def speed_l_cam(self, twist_cam: ArrayLike, tcp_pose_base: ArrayLike) -> None:
        """Command camera-frame twist (6,) [m/s, rad/s], turned to base with ``tcp_pose_base``."""

    @abstractmethod
    def kick(self) -> None:
        """Keep the controller's watchdog from stopping the program."""

    @abstractmethod
    def speed_stop(self) -> bool:
        """Decelerate to rest; False if the link is dead or the call timed out."""

    @abstractmethod
    def close(self) -> None:
        """Leave the arm at rest and release the link; bounded in time. Idempotent."""


UR_RTDE_MISSING = (
    "ur_rtde is not installed (the arm's RTDE client): pip install 'inspect-env[real]' "
    "(ur-rtde 1.6.x and pyrealsense2)"
)


def import_ur_rtde(*names: str) -> tuple[Any, ...]:
    """The ur_rtde modules ``names`` (``rtde_control``, ``rtde_receive``); ``BridgeError``
    naming the extra to install where ur_rtde is missing."""
    import importlib

    try:
        return tuple(importlib.import_module(n) for n in names)
    except ImportError as exc:
        raise BridgeError(f"{UR_RTDE_MISSING} ({exc})") from exc


class RtdeLinkMonitor:
    """Whether an RTDE link lives, for every arm backend that reads state over RTDE.

    Dead, for good, once ``kill(reason)`` is called, once one of the ``alive`` checks given to
    :meth:`ok` fails (``isConnected()`` of an interface, a ROS context), or once the receive
    interface's timestamp stands still for ``dead_after_s``: a link whose data stops
    advancing is dead even while ``isConnected()`` still says True (a half-open link).

    The stand-still clock only runs while this process is looking: if the previous check is
    itself older than ``dead_after_s`` (this process stalled, its receive thread with it),
    the window starts again at this check, so a stall of our own is not called a dead link
    (the bridge names the stall itself)."""

    def __init__(self, dead_after_s: float) -> None:
        self.dead_after_s = float(dead_after_s)
        self.dead_reason = ""
        self._receive: Any = None
        self._last = (-1.0, time.monotonic())  # (stamp, monotonic time it last advanced)
        self._checked_s = time.monotonic()

    def start(self, receive: Any) -> None:
        """Watch ``receive`` (an ``RTDEReceiveInterface``) from now on."""
        self._receive = receive
        now = time.monotonic()
        self._last, self._checked_s = (receive.getTimestamp(), now), now

    def kill(self, reason: str) -> None:
        """Declare the link dead (the first reason is kept)."""
        self.dead_reason = self.dead_reason or reason

    @property
    def data_age_s(self) -> float:
        """Since the RTDE timestamp last advanced [s]."""
        return time.monotonic() - self._last[1]

    def ok(self, *alive: tuple[Callable[[], bool], str]) -> bool:
        """Check the link now: each ``(check, reason)`` in ``alive``, then the timestamp."""
        if self.dead_reason:
            return False
        for check, reason in alive:
            if not check():
                self.kill(reason)
                return False
        stamp, now = self._receive.getTimestamp(), time.monotonic()
        if stamp != self._last[0] or now - self._checked_s > self.dead_after_s:
            self._last = (stamp, now)
        elif now - self._last[1] > self.dead_after_s:
            self.kill(f"no RTDE data for {now - self._last[1]:.3f} s")
        self._checked_s = now
        return not self.dead_reason


@dataclass(frozen=True)
class RtdeArmConfig:
    """Settings of ``RtdeArm`` (SI units). ``dry_run``: receive only, nothing can be sent."""

    accel: float = 1.0  # speedL / speedStop acceleration [m/s^2, rad/s^2]
    watchdog_hz: float = 10.0  # the program stops if no command arrives for 1 / f s
    connect_timeout_s: float = 5.0  # pre-flight sockets and the ur_rtde constructors
    call_timeout_s: float = 2.0  # speedStop, stopScript
    disconnect_timeout_s: float = 2.0
    link_dead_s: float = 0.5  # RTDE timestamp standing still this long: the link is dead
    tcp_pose_flange: tuple[float, ...] = (*(float(v) for v in P_FLANGE_CAM_M), 0.0, 0.0, 0.0)
    dry_run: bool = False

    def __post_init__(self) -> None:
        for name in (
            "accel",
            "watchdog_hz",
            "connect_timeout_s",
            "call_timeout_s",
            "disconnect_timeout_s",
            "link_dead_s",
        ):
            require(getattr(self, name) > 0, f"{name} must be > 0")
        require(len(self.tcp_pose_flange) == 6, "tcp_pose_flange needs 6 numbers [m, rad]")


def dashboard_query(host: str, commands: list[str], timeout_s: float) -> list[str]:
    """Send each dashboard command (port 29999) and return the replies, with a timeout."""
    with socket.create_connection((host, 29999), timeout=timeout_s) as sock:
        f = sock.makefile("rwb")
        if not f.readline():  # the greeting
            raise ConnectionError("the dashboard server closed the connection at once")
        replies = []
        for cmd in commands:
            f.write((cmd + "\n").encode())
            f.flush()
            line = f.readline()
            if not line:
                raise ConnectionError(f"the dashboard server closed the connection at {cmd!r}")
            replies.append(line.decode(errors="replace").strip())
        return replies


def robot_model(reply: str) -> str | None:
    """The robot model of the dashboard's ``get robot model`` reply (``UR5``, ``UR10``, ...;
    e-Series and CB3 name it alike), None for a reply that names none (an older PolyScope)."""
    return reply if re.fullmatch(r"UR\d+e?", reply.strip()) else None


def preflight(host: str, timeout_s: float = 5.0) -> str | None:
    """Refuse an unreachable host or a robot that cannot be commanded (``BridgeError``);
    returns the robot's model (:func:`robot_model`)."""
    try:
        remote, mode, safety, model = dashboard_query(
            host, ["is in remote control", "robotmode", "safetystatus", "get robot model"],
            timeout_s,
        )  # fmt: skip
        socket.create_connection((host, 30004), timeout=timeout_s).close()
    except OSError as exc:
        raise BridgeError(
            f"cannot reach the robot controller at {host} ({exc}): check the address, the cable, "
            "that this PC is on the robot's subnet (ports 29999, 30003, 30004 open) and that the "
            "Dashboard Server is enabled (Settings > Security > Services)"
        ) from exc
    if remote.lower() not in ("true", ""):
        raise BridgeError(
            f"robot {host} is in local control ({remote!r}): switch the pendant "
            "to Remote Control (Settings > System > Remote Control)"
        )
    if "RUNNING" not in mode:
        raise BridgeError(
            f"robot {host} is not running ({mode!r}): power it on and release "
            "the brakes on the pendant"
        )
    if "NORMAL" not in safety and "REDUCED" not in safety:
        raise BridgeError(
            f"robot {host} is in safety state {safety!r}: clear the stop on the "
            "pendant (inspect its cause first)"
        )
    return robot_model(model)


def bounded(fn: Callable[[], Any], timeout_s: float, what: str) -> Any:
    """``fn()`` in a daemon worker thread; ``BridgeError`` if it takes longer than ``timeout_s``."""
    box: dict[str, Any] = {}

    def run() -> None:
        try:
            box["value"] = fn()
        except BaseException as exc:  # handed to the caller
            box["error"] = exc

    worker = threading.Thread(target=run, name=f"rtde-{what}", daemon=True)
    worker.start()
    worker.join(timeout_s)
    if worker.is_alive():
        raise BridgeError(f"{what} did not return within {timeout_s} s")
    if "error" in box:
        raise box["error"]
    return box.get("value")


def _with_deadline(fn: Callable[[], Any], timeout_s: float, what: str) -> Any:
    """Run a GIL-holding constructor with a hard process deadline (see the module docstring)."""
    print(f"inspect-env: {what} (deadline {timeout_s:.0f} s)", file=sys.stderr, flush=True)
    faulthandler.dump_traceback_later(timeout_s, exit=True, file=sys.__stderr__ or sys.stderr)
    try:
        return fn()
    except RuntimeError as exc:
        raise BridgeError(f"{what} failed: {exc}") from exc
    finally:
        faulthandler.cancel_dump_traceback_later()


class RtdeArm(ArmBackend):
    """A UR e-Series arm through ur_rtde (see the module docstring)."""

    def __init__(self, host: str, config: RtdeArmConfig | None = None) -> None:
        self.host = host
        self.config = config or RtdeArmConfig()
        self._c: Any = None
        self._r: Any = None
        self.link = RtdeLinkMonitor(self.config.link_dead_s)
        self._closed = False
        self._disconnecting: threading.Thread | None = None
        self._watchdog_armed = False

    def connect(self) -> RtdeArm:
        """Pre-flight, then both interfaces, TCP set to the camera, watchdog armed."""
        rtde_control, rtde_receive = import_ur_rtde("rtde_control", "rtde_receive")
        cfg = self.config
        self.model = preflight(self.host, cfg.connect_timeout_s) or self.model  # recordings
        self._r = _with_deadline(
            lambda: rtde_receive.RTDEReceiveInterface(self.host),
            cfg.connect_timeout_s,
            f"RTDE receive to {self.host}",
        )
        if not cfg.dry_run:
            self._c = _with_deadline(
                lambda: rtde_control.RTDEControlInterface(self.host),
                cfg.connect_timeout_s,
                f"RTDE control to {self.host}",
            )
            self._call(lambda: self._c.setTcp(list(cfg.tcp_pose_flange)), "setTcp")
        self.link.start(self._r)
        return self

    @property
    def dead_reason(self) -> str:
        """Why the link is dead ("" while it lives)."""
        return self.link.dead_reason

    @property
    def watchdog_period_s(self) -> float:
        return 1.0 / self.config.watchdog_hz

    def sample(self) -> tuple[float, F] | None:
        r = self._r
        if r is None or self.dead_reason:
            return None
        try:  # ur_rtde's getters lock its robot state: safe beside the control loop
            return float(r.getTimestamp()), np.array(r.getActualTCPSpeed(), dtype=float)
        except RuntimeError:
            return None

    def program_stop_cause(self) -> str | None:
        try:  # the dashboard server answers on its own socket, beside a stopped program
            (remote,) = dashboard_query(self.host, ["is in remote control"], 1.0)
        except OSError:
            return None
        return LEFT_REMOTE_CONTROL if remote.strip().lower() == "false" else None

    def _call(self, fn: Callable[[], Any], what: str) -> Any:
        if self.dead_reason:
            raise BridgeError(f"{what} refused: the link is dead ({self.dead_reason})")
        try:
            return bounded(fn, self.config.call_timeout_s, what)
        except BridgeError as exc:
            self.link.kill(str(exc))
            raise

    def _link_ok(self) -> bool:
        r, c = self._r, self._c
        return self.link.ok(
            (lambda: r.isConnected() and (c is None or c.isConnected()), "isConnected() is False")
        )

    def read(self) -> ArmReading:
        r = self._r
        ok = self._link_ok()
        running = self._c is None or (ok and bool(self._guard(self._c.isProgramRunning)))
        ok = ok and not self.dead_reason
        if ok and not running and r.getSafetyMode() == SAFETY_NORMAL:
            time.sleep(0.02)  # the two RTDE sessions lag each other: let a safety stop show
        return ArmReading(
            stamp_s=float(r.getTimestamp()),
            tcp_pose_base=np.array(r.getActualTCPPose(), dtype=float),
            tcp_twist_base=np.array(r.getActualTCPSpeed(), dtype=float),
            q=np.array(r.getActualQ(), dtype=float),
            safety_mode=int(r.getSafetyMode()),
            link_ok=ok,
            program_running=running,
            link_detail=self.dead_reason,
            data_age_s=self.link.data_age_s,
        )

    def speed_l_cam(self, twist_cam: ArrayLike, tcp_pose_base: ArrayLike) -> None:
        if self._c is None or self.dead_reason:
            return
        if not self._watchdog_armed:  # armed with the first motion, not at connect: setup
            self._call(lambda: self._c.setWatchdog(self.config.watchdog_hz), "setWatchdog")
            self._watchdog_armed = True  # (camera, first policy call) may take longer than 1/f
        twist_base = twist_cam_to_base(twist_cam, tcp_pose_base)
        # The return value means nothing (True on a dead link): read() checks the link.
        self._guard(lambda: self._c.speedL(twist_base.tolist(), self.config.accel, 0.0))

    def kick(self) -> None:
        if self._c is not None and not self.dead_reason:
            self._guard(self._c.kickWatchdog)

    def _guard(self, fn: Callable[[], Any]) -> Any:
        """A non-blocking ur_rtde call; its RuntimeError (a failed reconnect) kills the link."""
        try:
            return fn()
        except RuntimeError as exc:
            self.link.kill(f"ur_rtde: {exc}")
            return False

    def speed_stop(self) -> bool:
        if self._c is None or not self._link_ok():
            return False
        try:
            return bool(self._call(lambda: self._c.speedStop(self.config.accel), "speedStop"))
        except BridgeError:
            return False

    def close(self) -> None:
        """Stop the script and disconnect, bounded; on a link known dead nothing is waited
        for: the disconnects go to a daemon thread (ur_rtde's sleep 0.5 s each and may block
        on a dead socket) and the caller exits at once."""
        if self._closed:
            return
        self._closed = True
        if self._c is not None and self._link_ok() and self._guard(self._c.isProgramRunning):
            try:  # end ur_rtde's control script (disconnect alone leaves it running)
                self._call(self._c.stopScript, "stopScript")
            except BridgeError:
                pass
        ifaces = [(n, i) for n, i in (("control", self._c), ("receive", self._r)) if i is not None]
        if self.dead_reason:
            self._disconnecting = threading.Thread(
                target=self._disconnect, args=(ifaces,), name="rtde-disconnect", daemon=True
            )
            self._disconnecting.start()
            return
        self._disconnect(ifaces)

    def wait_closed(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the disconnects ``close`` left to a thread (a dead
        link); True when none is running. See the module docstring for why it matters."""
        if self._disconnecting is not None:
            self._disconnecting.join(timeout_s)
            if self._disconnecting.is_alive():
                return False
        return True

    def _disconnect(self, ifaces: list[tuple[str, Any]]) -> None:
        for name, iface in ifaces:
            try:  # ur_rtde's disconnect closes the sockets, then sleeps 0.5 s
                bounded(iface.disconnect, self.config.disconnect_timeout_s, f"{name} disconnect")
            except (BridgeError, RuntimeError) as exc:
                self.link.kill(str(exc))
