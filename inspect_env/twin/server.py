"""TCP servers of the UR controller twin: RTDE (30004), script (30003), dashboard (29999).

One thread runs a selector over every socket and the controller's clock (one tick every
2 ms, however many RTDE sessions are open), so the twin costs one core at most (measured:
about 15 % of a core with both ur_rtde interfaces streaming at 500 Hz) and stops
deterministically. Bind to any 127.0.0.x address; parallel tests take one address each.

With ur_rtde in the same Python program, run the twin in a child process: the
``RTDEControlInterface`` constructor keeps the GIL while it waits for the script to run, so a
twin thread beside it deadlocks (``process.TwinProcess`` exists for this)::

    with TwinProcess(host="127.0.0.10") as twin:      # TwinServer + KinematicTwinBackend
        rtde_c = rtde_control.RTDEControlInterface("127.0.0.10")   # default flags
        rtde_r = rtde_receive.RTDEReceiveInterface("127.0.0.10")
        twin.protective_stop(); twin.kill()            # fault injection

    with TwinServer(backend, host="127.0.0.10") as twin: ...   # a client in another process

ur_rtde 1.6.5 needs no special flags: ``RTDEControlInterface(host)`` (FLAG_UPLOAD_SCRIPT,
500 Hz; FLAG_UPPER_RANGE_REGISTERS also works) and ``RTDEReceiveInterface(host)`` (any
frequency). Its remote-control check runs for hosts other than localhost / 127.0.0.1; the
twin answers "true".

Observed with ur_rtde 1.6.5 on loopback (connect: about 15 ms control, 5 ms receive):
``RTDEControlInterface(host)``
 1. RTDE 30004: ``V`` (protocol 2) -> accepted; ``v`` -> (5, 11, 1, 108318).
 2. Dashboard 29999: greeting read; ``PolyscopeVersion``, ``get serial number``,
    ``PolyscopeVersion``, ``is in remote control``.
 3. RTDE ``v`` again; script 30003 connected (kept open, nothing is read from it).
 4. RTDE ``O`` at 500 Hz: timestamp, robot_status_bits, safety_status_bits, runtime_state,
    output_int_register_0..2, output_double_register_0..5. Any NOT_FOUND makes ur_rtde raise.
 5. 23 ``I`` recipes, ids 1..23 in order; each starts with input_int_register_0 (the
    command); e.g. 4 = [int0] (clear / stopScript), 8 = [int0, double0] (speedStop,
    setWatchdog), 11 = [int0] (kickWatchdog), 13 = [int0, double0..7] (speedL), 23 = [int0,
    external_force_torque].
 6. ``S``, then 500 Hz ``U`` packages out; ``U`` recipe 4 cmd 0 (clear) in.
 7. The control script (42 kB, ``def rtde_control(): ... end``) on 30003; ur_rtde waits (5 s
    at most) for runtime_state PLAYING; commands then need output_int_register_0 = 1 (ready).
 8. Commands: ``U`` recipe 13 cmd 10 speedL (twist, a, t) -- not waited for; recipe 8 cmd 15
    speedStop (waits for 2 = done, then clears with cmd 0); recipe 8 cmd 35 setWatchdog;
    recipe 11 cmd 0 kick; recipe 4 cmd 255 stopScript (waits until not PLAYING).
 9. ``disconnect()`` closes the three sockets (then sleeps 0.5 s); the script keeps running.
``RTDEReceiveInterface(host)``: RTDE only: ``V``, ``v``, ``v``, ``O`` with 58 variables
(timestamp, target/actual q, qd, TCP pose and speed, modes, status bits, payload, output
registers 2, 12-19 ...), ``S``; then it only reads. ``disconnect()`` also sleeps 0.5 s.

Faults: after ``kill("reset")`` both interfaces report ``isConnected() == False`` within
about 5 ms; after ``kill("silent")`` only after ur_rtde's 2.5 s receive timeout. Either way
``speedL`` still returns True and the receive getters return the last state, and a blocking
call (``speedStop``) then hangs for minutes: never make one after a kill.
"""

from __future__ import annotations

import collections
import logging
import re
import selectors
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from inspect_env.core.config import require
from inspect_env.core.errors import BridgeError
from inspect_env.core.realtime import frozen_heap
from inspect_env.twin import rtde_protocol as rp
from inspect_env.twin.backend import TwinBackend
from inspect_env.twin.controller import ControllerConfig, TwinController
from inspect_env.twin.dashboard import GREETING, dashboard_reply

log = logging.getLogger(__name__)

_ZERO_OUTPUTS = {name: rp.zero_value(t) for name, t in rp.OUTPUT_TYPES.items()}
_PROGRAM_START = re.compile(r"^(?:def|sec)[ \t]+\w+[ \t]*\([ \t]*\)[ \t]*:", re.M)
_PROGRAM_END = re.compile(r"^end[ \t]*\r?$", re.M)


@dataclass(frozen=True)
class TwinServerConfig:
    """Ports (UR defaults) and limits of the twin's servers."""

    rtde_port: int = 30004
    script_port: int = 30003
    dashboard_port: int = 29999
    max_backlog_bytes: int = 1 << 16  # data packages are dropped while a client lags this much
    # A longer stall of the host skips ticks instead of catching up: a real controller never
    # stalls, and catching up 0.1 s of ticks before reading the inputs queued meanwhile made the
    # watchdog (0.1 s) trip on a loaded PC although the bridge had sent in time.
    max_lag_s: float = 0.02

    def __post_init__(self) -> None:
        for port in (self.rtde_port, self.script_port, self.dashboard_port):
            require(0 <= port <= 65535, f"port {port} out of range")
        require(self.max_lag_s > 0, "max_lag_s must be > 0")


@dataclass(frozen=True)
class RtdeFault:
    """Fault injection on the RTDE data packages the twin sends (all sessions).

    ``delay_s``: each package leaves this long after its tick; ``burst_s``: packages leave
    only every ``burst_s``, all at once (bursty); ``rate_divisor``: only every n-th tick's
    package is sent (the output rate drops from 500 Hz to 500 / n)."""

    delay_s: float = 0.0
    burst_s: float = 0.0
    rate_divisor: int = 1

    def __post_init__(self) -> None:
        require(self.delay_s >= 0 and self.burst_s >= 0, "delay_s and burst_s must be >= 0")
        require(self.rate_divisor >= 1, f"rate_divisor must be >= 1, got {self.rate_divisor}")


DASHBOARD_FAULTS = ("none", "refuse", "mute")


class _Conn:
    """One accepted client socket with its input and output buffers."""

    def __init__(self, sock: socket.socket, kind: str) -> None:
        self.sock, self.kind = sock, kind
        self.inbuf, self.outbuf = b"", bytearray()
        self.closed = self.broken = self.want_write = False

    def queue(self, data: bytes) -> None:
        self.outbuf += data
        self.flush()

    def flush(self) -> None:
        """Send what the socket takes now; a peer that reset marks the connection broken."""
        if not self.outbuf or self.broken:
            return
        try:
            sent = self.sock.send(self.outbuf)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self.broken = True
            self.outbuf.clear()
            return
        del self.outbuf[:sent]


class _RTDESession(_Conn):
    def __init__(self, sock: socket.socket) -> None:
        super().__init__(sock, "rtde")
        self.inputs: dict[int, rp.Recipe] = {}
        self.output: rp.Recipe | None = None
        self.decimation = 1
        self.started = False
        self.held: collections.deque[tuple[float, bytes]] = collections.deque()
        self.burst_at = 0.0


class TwinServer:
    """The twin's servers on ``host``; ``start()``/``close()`` or use it as a context manager."""

    def __init__(
        self,
        backend: TwinBackend,
        host: str = "127.0.0.1",
        config: TwinServerConfig | None = None,
        controller_config: ControllerConfig | None = None,
    ) -> None:
        self.host = host
        self.config = config or TwinServerConfig()
        self.controller = TwinController(backend, controller_config)
        self.events: collections.deque[str] = collections.deque(maxlen=500)
        self.error: BaseException | None = None
        self._sel = selectors.DefaultSelector()
        self._listeners: list[socket.socket] = []
        self._conns: list[_Conn] = []
        self._wake_r, self._wake_w = socket.socketpair()
        self._stop_mode: str | None = None
        self._closed = False
        self._thread: threading.Thread | None = None
        self._ticks = 0
        self.rtde_fault = RtdeFault()
        self.dashboard_fault = "none"

    # --- lifecycle ---------------------------------------------------------------------------
    def start(self) -> TwinServer:
        """Bind the three ports on ``host`` and start the clock thread."""
        if self._thread is not None:
            raise BridgeError("twin already started")
        cfg = self.config
        for port, kind in ((cfg.rtde_port, "rtde"), (cfg.script_port, "script")):
            self._listen(port, kind)
        self._listen(cfg.dashboard_port, "dashboard")
        self._wake_r.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, ("wake", None))
        self._thread = threading.Thread(target=self._run, name="ur-twin", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the clock, close every socket (orderly FIN), join the thread. Idempotent."""
        self._stop("close")

    def kill(self, mode: str = "reset") -> None:
        """Fault injection: the controller vanishes; the arm's state freezes.

        ``reset``: every connection is reset (RST) and the ports close, as a controller that
        crashed. ``silent``: the ports close and connections stay open but nothing is sent or
        read any more, as a cable pulled (clients notice only through their own timeouts).
        """
        if mode not in ("reset", "silent"):
            raise BridgeError(f"kill mode must be 'reset' or 'silent', got {mode!r}")
        self._stop(mode)

    def set_rtde_fault(self, fault: RtdeFault) -> None:
        """Fault injection on RTDE output from now on (``RtdeFault()`` heals)."""
        self.rtde_fault = fault
        self.events.append(f"{self.controller.time_s:.3f} fault rtde {fault}")

    def set_dashboard_fault(self, fault: str) -> None:
        """``refuse``: new dashboard connections are closed at once; ``mute``: they get the
        greeting and no replies; ``none`` heals."""
        if fault not in DASHBOARD_FAULTS:
            raise BridgeError(f"dashboard fault must be one of {DASHBOARD_FAULTS}, got {fault!r}")
        self.dashboard_fault = fault

    def __enter__(self) -> TwinServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def running(self) -> bool:
        """True while the clock thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def _stop(self, mode: str) -> None:
        if self._closed:
            return
        if self._thread is not None:
            if self._stop_mode is None:
                self._stop_mode = mode
            self._wake_w.send(b"x")
            self._thread.join(timeout=5.0)
            if self._thread.is_alive():
                raise BridgeError("twin clock thread did not stop within 5 s")
        if mode == "close":  # also the connections a silent kill left open
            self._close_all(False)
            self._sel.close()
            self._wake_r.close()
            self._wake_w.close()
            self._closed = True

    def _listen(self, port: int, kind: str) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((self.host, port))
        except OSError as exc:
            sock.close()
            self._close_all(False)
            raise BridgeError(
                f"twin cannot bind {self.host}:{port} ({exc}); give each twin its own 127.0.0.x"
            ) from exc
        sock.listen(8)
        sock.setblocking(False)
        self._listeners.append(sock)
        self._sel.register(sock, selectors.EVENT_READ, ("listen", kind))

    # --- the loop ----------------------------------------------------------------------------
    def _run(self) -> None:
        with frozen_heap():  # the controller's clock must not wait for a full collection
            self._clock()
        self._shutdown(self._stop_mode or "close")

    def _clock(self) -> None:
        period = self.controller.config.period_s
        next_tick = time.monotonic()
        try:
            while self._stop_mode is None:
                now = time.monotonic()
                if now - next_tick > self.config.max_lag_s:
                    next_tick = now
                    for key, mask in self._sel.select(0):  # the inputs that came meanwhile first
                        self._on_event(key, mask)
                if next_tick <= now:
                    while next_tick <= now:
                        self.controller.tick()
                        self._ticks += 1
                        next_tick += period
                    self._broadcast()
                for key, mask in self._sel.select(max(0.0, next_tick - time.monotonic())):
                    self._on_event(key, mask)
        except Exception as exc:  # a backend bug: the controller "crashes"
            log.exception("twin: clock thread failed")
            self.error, self._stop_mode = exc, "reset"

    def _shutdown(self, mode: str) -> None:
        self.events.append(f"{self.controller.time_s:.3f} shutdown {mode}")
        if mode == "silent":  # the ports go, the connections stay open and mute
            for sock in self._listeners:
                sock.close()
            self._listeners.clear()
        else:
            self._close_all(mode == "reset")

    def _close_all(self, reset: bool) -> None:
        for conn in list(self._conns):
            self._drop(conn, reset)
        for sock in self._listeners:
            sock.close()
        self._listeners.clear()

    def _drop(self, conn: _Conn, reset: bool = False) -> None:
        if conn.closed:
            return
        conn.closed = True
        try:
            self._sel.unregister(conn.sock)
        except (KeyError, ValueError):
            pass
        if reset:
            conn.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        conn.sock.close()
        self._conns.remove(conn)
        self.events.append(f"{self.controller.time_s:.3f} {conn.kind} closed")

    def _on_event(self, key: selectors.SelectorKey, mask: int) -> None:
        tag, data = key.data
        if tag == "wake":
            self._wake_r.recv(64)
        elif tag == "listen":
            self._accept(key.fileobj, data)  # type: ignore[arg-type]
        else:
            conn: _Conn = data
            if mask & selectors.EVENT_READ:
                self._read(conn)
            if not conn.closed and mask & selectors.EVENT_WRITE:
                conn.flush()
            self._update_interest(conn)

    def _accept(self, listener: socket.socket, kind: str) -> None:
        try:
            sock, _ = listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if kind == "dashboard" and self.dashboard_fault == "refuse":
            sock.close()
            self.events.append(f"{self.controller.time_s:.3f} dashboard refused")
            return
        conn = _RTDESession(sock) if kind == "rtde" else _Conn(sock, kind)
        self._conns.append(conn)
        self._sel.register(sock, selectors.EVENT_READ, ("conn", conn))
        self.events.append(f"{self.controller.time_s:.3f} {kind} connected")
        if kind == "dashboard":
            conn.queue((GREETING + "\n").encode())

    def _read(self, conn: _Conn) -> None:
        try:
            data = conn.sock.recv(1 << 16)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._drop(conn)
            return
        conn.inbuf += data
        handler: dict[str, Callable[[Any], None]] = {
            "rtde": self._feed_rtde,
            "script": self._feed_script,
            "dashboard": self._feed_dashboard,
        }
        try:
            handler[conn.kind](conn)
        except rp.RTDEProtocolError as exc:
            log.warning("twin: %s protocol error, closing: %s", conn.kind, exc)
            self._drop(conn)

    def _update_interest(self, conn: _Conn) -> None:
        if conn.broken:
            self._drop(conn)
        if conn.closed or bool(conn.outbuf) == conn.want_write:
            return
        conn.want_write = bool(conn.outbuf)
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if conn.want_write else 0)
        self._sel.modify(conn.sock, events, ("conn", conn))

    def _broadcast(self) -> None:
        sessions = [c for c in self._conns if isinstance(c, _RTDESession) and c.started]
        if not sessions:
            return
        values = collections.ChainMap(self.controller.output_values(), _ZERO_OUTPUTS)
        fault, now = self.rtde_fault, time.monotonic()
        for s in sessions:
            if s.output is None or self._ticks % (s.decimation * fault.rate_divisor):
                continue
            if len(s.outbuf) > self.config.max_backlog_bytes:
                continue  # the client is not reading; a real controller drops packages too
            package = rp.encode_package(rp.DATA_PACKAGE, s.output.encode(values))
            if fault.delay_s > 0 or fault.burst_s > 0 or s.held:
                s.held.append((now + fault.delay_s, package))
                self._release(s, fault, now)
            else:
                s.queue(package)
            self._update_interest(s)

    @staticmethod
    def _release(s: _RTDESession, fault: RtdeFault, now: float) -> None:
        """Send the held packages that are due (all due ones at once, at burst instants)."""
        if fault.burst_s > 0:
            if now < s.burst_at:
                return
            s.burst_at = now + fault.burst_s
        while s.held and s.held[0][0] <= now:
            s.queue(s.held.popleft()[1])

    # --- protocols ---------------------------------------------------------------------------
    def _feed_rtde(self, s: _RTDESession) -> None:
        packages, s.inbuf = rp.split_packages(s.inbuf)
        for ptype, payload in packages:
            if ptype == rp.DATA_PACKAGE:
                recipe = s.inputs.get(payload[0]) if payload else None
                if recipe is None:
                    raise rp.RTDEProtocolError(f"data package for unknown recipe {payload[:1]!r}")
                self.controller.write_inputs(recipe.decode(payload))
                continue
            reply = self._rtde_control(s, ptype, payload)
            self.events.append(f"{self.controller.time_s:.3f} rtde {chr(ptype)}")
            s.queue(rp.encode_package(ptype, reply))

    def _rtde_control(self, s: _RTDESession, ptype: int, payload: bytes) -> bytes:
        if ptype == rp.REQUEST_PROTOCOL_VERSION:
            return rp.encode_accepted(rp.decode_protocol_request(payload) == 2)
        if ptype == rp.GET_URCONTROL_VERSION:
            return rp.encode_controller_version(self.controller.config.controller_version)
        if ptype == rp.CONTROL_PACKAGE_SETUP_OUTPUTS:
            frequency_hz, names = rp.decode_output_setup(payload)
            types = rp.lookup_types(names, rp.OUTPUT_TYPES)
            if rp.NOT_FOUND in types or not names:
                return rp.encode_setup_reply(0, types)
            s.output = rp.Recipe(1, names, types)
            period = self.controller.config.period_s
            s.decimation = max(1, round(1.0 / (max(frequency_hz, 1.0) * period)))
            return rp.encode_setup_reply(1, types)
        if ptype == rp.CONTROL_PACKAGE_SETUP_INPUTS:
            names = rp.decode_input_setup(payload)
            types = rp.lookup_types(names, rp.INPUT_TYPES)
            if rp.NOT_FOUND in types or not names or len(s.inputs) >= 255:
                return rp.encode_setup_reply(0, types)
            recipe_id = len(s.inputs) + 1
            s.inputs[recipe_id] = rp.Recipe(recipe_id, names, types)
            return rp.encode_setup_reply(recipe_id, types)
        if ptype in (rp.CONTROL_PACKAGE_START, rp.CONTROL_PACKAGE_PAUSE):
            s.started = ptype == rp.CONTROL_PACKAGE_START
            return rp.encode_accepted(True)
        raise rp.RTDEProtocolError(f"unknown RTDE package type {ptype}")

    def _feed_script(self, conn: _Conn) -> None:
        text = conn.inbuf.decode("utf-8", errors="replace")
        while (start := _PROGRAM_START.search(text)) and (
            end := _PROGRAM_END.search(text, start.end())
        ):
            program, text = text[start.start() : end.end()], text[end.end() :]
            ok = self.controller.load_program(program)
            self.events.append(f"{self.controller.time_s:.3f} script {len(program)} B ok={ok}")
        if not _PROGRAM_START.search(text) and "\n" in text:
            text = text[text.rindex("\n") + 1 :]  # single script lines are not executed
        conn.inbuf = text.encode()

    def _feed_dashboard(self, conn: _Conn) -> None:
        *lines, rest = conn.inbuf.split(b"\n")
        conn.inbuf = rest
        for raw in lines:
            line = raw.decode("utf-8", errors="replace").strip()
            self.events.append(f"{self.controller.time_s:.3f} dashboard {line!r}")
            if self.dashboard_fault == "mute":
                continue
            if line == "quit":
                conn.queue(b"Disconnected\n")
                self._drop(conn)
                return
            conn.queue((dashboard_reply(self.controller, line) + "\n").encode())
