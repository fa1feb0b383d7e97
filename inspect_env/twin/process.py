"""The twin in a child process: the way to run it beside ur_rtde in one Python program.

ur_rtde 1.6.5's ``RTDEControlInterface`` constructor keeps the GIL while it waits for the
control script to run (measured: a twin thread in the same interpreter never runs again, a
deadlock; later blocking calls such as ``speedStop`` do release it). ``TwinProcess`` runs
``TwinServer`` in a child process and forwards the few calls a test needs over a pipe.

    with TwinProcess(host="127.0.0.10") as twin:      # KinematicTwinBackend by default
        rtde_c = rtde_control.RTDEControlInterface("127.0.0.10")
        twin.protective_stop(); twin.state(); twin.kill()

``backend_factory`` must be picklable (a class, a module-level function, a functools.partial)
because the backend is built in the child. The child exits when the parent goes away. It is
forked from the project's forkserver (:mod:`inspect_env.core.forkserver`), which has imported
the twin and MuJoCo once, so a start after the first takes about a second, not the 4-5 s of a
spawned interpreter. As with any child that is not plainly forked, a script that starts one
needs the ``if __name__ == "__main__":`` guard.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping, Sequence
from multiprocessing.connection import Connection
from typing import Any

from inspect_env.core import forkserver
from inspect_env.core.errors import BridgeError
from inspect_env.twin.backend import KinematicTwinBackend, RuntimeState, TwinBackend, TwinState
from inspect_env.twin.controller import ControllerConfig
from inspect_env.twin.server import RtdeFault, TwinServer, TwinServerConfig

_CALLS: dict[str, Callable[[TwinServer, tuple[Any, ...]], Any]] = {
    "protective_stop": lambda s, a: s.controller.protective_stop(),
    "emergency_stop": lambda s, a: s.controller.emergency_stop(),
    "leave_remote_control": lambda s, a: s.controller.leave_remote_control(),
    "set_rtde_fault": lambda s, a: s.set_rtde_fault(*a),
    "set_dashboard_fault": lambda s, a: s.set_dashboard_fault(*a),
    "unlock_protective_stop": lambda s, a: s.controller.unlock_protective_stop(),
    "stop_program": lambda s, a: s.controller.stop_program(*a),
    "state": lambda s, a: s.controller.state(),
    "runtime_state": lambda s, a: s.controller.runtime_state,
    "stop_reason": lambda s, a: s.controller.stop_reason,
    "time_s": lambda s, a: s.controller.time_s,
    "events": lambda s, a: list(s.events),
    "kill": lambda s, a: s.kill(*a),
    "running": lambda s, a: s.running,
    "error": lambda s, a: None if s.error is None else repr(s.error),
}


# What the forkserver imports once for every twin child: the backends and MuJoCo.
PRELOAD = ("inspect_env.twin.process", "inspect_env.twin.mujoco_backend")


def serve(
    conn: Connection,
    backend_factory: Callable[[], TwinBackend],
    host: str,
    config: TwinServerConfig | None,
    controller_config: ControllerConfig | None,
    environ: Mapping[str, str] | None = None,
    path: Sequence[str] | None = None,
) -> None:
    """Child main: run a TwinServer and answer ``(name, args)`` requests until told to close.
    ``environ``, ``path``: the parent's environment and ``sys.path`` at the start (the
    forkserver has those of its own start)."""
    if environ is not None and path is not None:
        forkserver.adopt(environ, path)
    try:
        server = TwinServer(backend_factory(), host, config, controller_config).start()
    except Exception as exc:
        conn.send(("error", exc))
        return
    conn.send(("ok", None))
    try:
        while True:
            try:
                name, args = conn.recv()
            except (EOFError, OSError):
                break  # the parent is gone
            if name == "close":
                break
            try:
                conn.send(("ok", _CALLS[name](server, args)))
            except Exception as exc:
                conn.send(("error", exc))
    finally:
        server.close()
        try:
            conn.send(("ok", None))
        except OSError:
            pass


class TwinProcess:
    """A ``TwinServer`` on ``host`` in a child process, with a small remote control."""

    def __init__(
        self,
        backend_factory: Callable[[], TwinBackend] = KinematicTwinBackend,
        host: str = "127.0.0.1",
        config: TwinServerConfig | None = None,
        controller_config: ControllerConfig | None = None,
        timeout_s: float = 20.0,
    ) -> None:
        self.host, self.timeout_s = host, timeout_s
        self._args = (backend_factory, host, config, controller_config)
        self._conn: Connection | None = None
        self._proc: Any = None

    def start(self) -> TwinProcess:
        """Start the child and wait until its ports are bound (about 0.2 s once it runs)."""
        ctx = forkserver.context(PRELOAD)
        self._conn, child_conn = ctx.Pipe()
        environ = forkserver.child_environ()
        self._proc = ctx.Process(
            target=serve,
            args=(child_conn, *self._args, environ, list(sys.path)),
            name="ur-twin",
            daemon=True,
        )
        forkserver.start(self._proc)
        child_conn.close()
        try:
            self._reply("start")
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        """Close the servers and join the child. Idempotent."""
        if self._conn is not None:
            try:
                self._conn.send(("close", ()))
                self._reply("close")
            except (OSError, EOFError, BridgeError):
                pass
            self._conn.close()
            self._conn = None
        if self._proc is not None:
            self._proc.join(timeout=5.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join()
            self._proc = None

    def is_alive(self) -> bool:
        """True while the child process exists (it may have been killed with ``kill``)."""
        return self._proc is not None and bool(self._proc.is_alive())

    def __enter__(self) -> TwinProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _reply(self, what: str) -> Any:
        if self._conn is None:
            raise BridgeError("twin process is not running")
        if not self._conn.poll(self.timeout_s):
            raise BridgeError(f"twin process did not answer {what!r} in {self.timeout_s} s")
        status, value = self._conn.recv()
        if status == "error":
            raise value
        return value

    def _call(self, name: str, *args: Any) -> Any:
        if self._conn is None:
            raise BridgeError("twin process is not running")
        self._conn.send((name, args))
        return self._reply(name)

    # --- remote control (see TwinController / TwinServer for the semantics) ------------------
    def protective_stop(self) -> None:
        """Raise a protective stop on the twin."""
        self._call("protective_stop")

    def emergency_stop(self) -> None:
        """Press the twin's emergency stop (safety mode ROBOT_EMERGENCY_STOP)."""
        self._call("emergency_stop")

    def leave_remote_control(self) -> None:
        """Switch the twin to Local Control (its running program stops)."""
        self._call("leave_remote_control")

    def set_rtde_fault(self, fault: RtdeFault) -> None:
        """Delay, bunch or thin out the RTDE data packages (``TwinServer.set_rtde_fault``)."""
        self._call("set_rtde_fault", fault)

    def set_dashboard_fault(self, fault: str) -> None:
        """``refuse`` / ``mute`` / ``none`` (``TwinServer.set_dashboard_fault``)."""
        self._call("set_dashboard_fault", fault)

    def unlock_protective_stop(self) -> str:
        """As the dashboard's ``unlock protective stop``; returns its reply."""
        return str(self._call("unlock_protective_stop"))

    def stop_program(self, reason: str = "stopped by test") -> None:
        """Stop the control program, as pressing stop on the pendant."""
        self._call("stop_program", reason)

    def kill(self, mode: str = "reset") -> None:
        """The controller vanishes: ``reset`` (RST, ports closed) or ``silent`` (no traffic)."""
        self._call("kill", mode)

    def state(self) -> TwinState:
        """The backend state as of the last tick."""
        state: TwinState = self._call("state")
        return state

    def runtime_state(self) -> RuntimeState:
        """PLAYING while ur_rtde's control script runs."""
        return RuntimeState(self._call("runtime_state"))

    def stop_reason(self) -> str:
        """Why the last program stopped."""
        return str(self._call("stop_reason"))

    def time_s(self) -> float:
        """Controller time [s]."""
        return float(self._call("time_s"))

    def events(self) -> list[str]:
        """The server's recent control-plane events (connections, RTDE setup, programs)."""
        return list(self._call("events"))

    def error(self) -> str | None:
        """The exception that stopped the twin's clock thread, if one did (a backend bug)."""
        err = self._call("error")
        return None if err is None else str(err)

    def running(self) -> bool:
        """True while the twin's clock runs (False after a kill)."""
        return bool(self._call("running"))
