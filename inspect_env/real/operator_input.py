"""The operator's command on the real arm: a camera-frame twist ``(v, w)`` [m/s, rad/s].

It reaches the policy through ``observation["operator_cmd"]``, as the simulated operators'
does. The operator owns the translation along the surface (camera x, y) and the roll about
the optical axis (camera z). A command older than ``hold_s`` is stale and reads as zero, so a
source that goes quiet never keeps the arm moving.

- ``ProgrammaticOperator``: ``set(twist_cam)`` from code (tests, a GUI, a joystick driver).
- ``KeyboardOperator``: keys read from stdin without blocking (cbreak mode on a terminal):
  ``a``/``d`` camera -x/+x, ``w``/``s`` camera -y/+y (image up/down), ``q``/``e`` roll -/+,
  space zero. Each key press holds its command for ``hold_s``.
- ``ScanningOperator``: the simulated scanning operator of ``inspect_env.scene.operators``
  (``scan``: a raster at ``speed_mps`` with occasional roll) on the wall clock, to run a policy
  through the bridge (on the twin) with the same command the ``scan`` scenarios give.
"""

from __future__ import annotations

import os
import select
import sys
import time
from abc import ABC, abstractmethod
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from inspect_env.core.errors import ActionError
from inspect_env.scene.operators import Operator, OperatorConfig

F = NDArray[np.float64]


class OperatorInput(ABC):
    """A source of operator commands."""

    @abstractmethod
    def command(self, now_s: float | None = None) -> F:
        """The current camera-frame twist (6,) [m/s, rad/s]; zero when stale."""

    def close(self) -> None:  # noqa: B027 (optional hook: most sources hold nothing)
        """Release the source (restore the terminal). Idempotent."""


class ProgrammaticOperator(OperatorInput):
    """Commands set from code; each holds for ``hold_s`` [s] (``inf``: until replaced)."""

    def __init__(self, hold_s: float = float("inf")) -> None:
        self.hold_s = float(hold_s)
        self._twist = np.zeros(6)
        self._stamp_s = -np.inf

    def set(self, twist_cam: ArrayLike, now_s: float | None = None) -> None:
        tw = np.asarray(twist_cam, dtype=float).reshape(-1)
        if tw.shape != (6,) or not np.all(np.isfinite(tw)):
            raise ActionError(f"operator twist must be 6 finite numbers, got {twist_cam!r}")
        self._twist = tw
        self._stamp_s = time.monotonic() if now_s is None else now_s

    def command(self, now_s: float | None = None) -> F:
        now = time.monotonic() if now_s is None else now_s
        return self._twist.copy() if now - self._stamp_s <= self.hold_s else np.zeros(6)


_KEYS: dict[str, tuple[int, float]] = {
    "a": (0, -1.0),
    "d": (0, 1.0),
    "w": (1, -1.0),
    "s": (1, 1.0),
    "q": (5, -1.0),
    "e": (5, 1.0),
}


class KeyboardOperator(OperatorInput):
    """Keys on stdin (see the module docstring) at ``speed_mps`` and ``roll_radps``."""

    def __init__(
        self,
        speed_mps: float = 0.02,
        roll_radps: float = 0.2,
        hold_s: float = 0.3,
        stream: Any = None,
    ) -> None:
        self.speed_mps, self.roll_radps, self.hold_s = speed_mps, roll_radps, hold_s
        self._stream = stream if stream is not None else sys.stdin
        self._inner = ProgrammaticOperator(hold_s)
        self._saved: Any = None
        self._cbreak()

    def _cbreak(self) -> None:
        try:
            import termios
            import tty

            fd = self._stream.fileno()
            if os.isatty(fd):
                self._saved = termios.tcgetattr(fd)
                tty.setcbreak(fd)
        except (ImportError, OSError, ValueError, AttributeError):
            self._saved = None  # not a terminal: read lines as they come

    def _pending(self) -> str:
        chars = ""
        try:
            while select.select([self._stream], [], [], 0.0)[0]:
                c = os.read(self._stream.fileno(), 64).decode(errors="ignore")
                if not c:
                    break
                chars += c
        except (OSError, ValueError):
            pass
        return chars

    def command(self, now_s: float | None = None) -> F:
        for ch in self._pending():
            if ch == " ":
                self._inner.set(np.zeros(6), now_s)
            elif ch.lower() in _KEYS:
                axis, sign = _KEYS[ch.lower()]
                twist = np.zeros(6)
                twist[axis] = sign * (self.roll_radps if axis == 5 else self.speed_mps)
                self._inner.set(twist, now_s)
        return self._inner.command(now_s)

    def close(self) -> None:
        if self._saved is not None:
            import termios

            termios.tcsetattr(self._stream.fileno(), termios.TCSADRAIN, self._saved)
            self._saved = None


class ScanningOperator(OperatorInput):
    """The simulated ``scan`` operator, advanced by the time between calls (the first call
    starts it, at t = 0). Its random draws (direction, rolls) come from ``seed``.

    ``area_radius_m``: an operator who stays on the part. The raster's legs go back and
    forth along a line of the camera's x, y, but the rolls turn that line, so over minutes the
    pivot wanders (the 30-minute soak left the human-30 panel after 27 minutes). With a radius,
    the pivot's offset from its start is dead-reckoned from the commands (the translation
    turned by the roll commanded so far, in the start camera's x, y: exact for a camera that
    stays square to a flat part), and a command leading further out once the offset is past
    the radius is reversed, as an operator turns back at the edge of the area. ``None``: the
    scenario's operator as it is."""

    def __init__(
        self,
        config: OperatorConfig | None = None,
        seed: int = 0,
        area_radius_m: float | None = None,
    ) -> None:
        config = config or OperatorConfig(kind="scan")
        if config.kind != "scan":
            raise ActionError(f"ScanningOperator runs the 'scan' operator, got {config.kind!r}")
        if area_radius_m is not None and not (np.isfinite(area_radius_m) and area_radius_m > 0):
            raise ActionError(f"area_radius_m must be a number > 0 [m], got {area_radius_m!r}")
        self._operator = Operator(config)
        self._operator.reset(np.random.default_rng(seed))
        self._last_s: float | None = None
        self.area_radius_m = area_radius_m
        self.offset_m = np.zeros(2)  # dead-reckoned pivot offset from the start [m]
        self._roll_rad = 0.0  # roll commanded since the start [rad]
        self._last_cmd = np.zeros(6)

    def command(self, now_s: float | None = None) -> F:
        now = time.monotonic() if now_s is None else now_s
        dt = 0.0 if self._last_s is None else max(now - self._last_s, 0.0)
        self._last_s = now
        cmd = self._operator.command(dt)
        if self.area_radius_m is None:
            return cmd
        self.offset_m = self.offset_m + self._in_start_frame(self._last_cmd[:2]) * dt
        self._roll_rad += float(self._last_cmd[5]) * dt
        out = self._in_start_frame(cmd[:2])
        if np.linalg.norm(self.offset_m) > self.area_radius_m and out @ self.offset_m > 0:
            cmd[:2] = -cmd[:2]
        self._last_cmd = cmd.copy()
        return cmd

    def _in_start_frame(self, v_xy: F) -> F:
        c, s = np.cos(self._roll_rad), np.sin(self._roll_rad)
        return np.array([c * v_xy[0] - s * v_xy[1], s * v_xy[0] + c * v_xy[1]])
