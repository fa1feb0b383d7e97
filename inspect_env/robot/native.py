"""The C inner loop of the speedL servo (``inspect_env/robot/_native.c``), reached through ctypes.

:class:`NativeServoLoop` runs ``n`` physics steps with the servo cycle between ``mj_step1`` and
``mj_step2`` in C: the same algorithm as :meth:`inspect_env.robot.servo.SpeedLServo.update` (the
reference, and the fallback), ~10x cheaper per step than the Python cycle. It is used when the
extension was built (``pip install`` compiles it where a C compiler exists) and
``INSPECT_ENV_NATIVE`` is not ``0``; :func:`available` says which loop runs.
Agreement with the Python loop is tested in ``tests/test_servo_native.py``.
"""

from __future__ import annotations

import ctypes
import functools
import glob
import os
from typing import Any

import numpy as np
from numpy.typing import NDArray

STATE_SIZE = 67  # see the layout comment in _native.c
BATCH_ARGS = 15  # pointers per arm of inspect_servo_run_batch (_native.c)
_P = ctypes.c_void_p


@functools.lru_cache(maxsize=1)
def _library() -> tuple[Any, tuple[int, int, int], Any, int] | None:
    if os.environ.get("INSPECT_ENV_NATIVE", "1") == "0":
        return None
    try:
        from inspect_env.robot import _native
    except ImportError:
        return None
    import mujoco

    here = os.path.dirname(mujoco.__file__)
    names = ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll")
    found = [p for name in names for p in sorted(glob.glob(os.path.join(here, name)))]
    if not found:
        return None
    lib = ctypes.CDLL(_native.__file__)
    if lib.inspect_servo_state_size() != STATE_SIZE:
        return None
    run = lib.inspect_servo_run
    run.restype = ctypes.c_int
    run.argtypes = [_P] * 13 + [_P, ctypes.c_int, ctypes.c_int, _P]
    mj = ctypes.CDLL(found[0])
    fns = tuple(ctypes.cast(getattr(mj, f), _P).value for f in ("mj_step1", "mj_step2", "mj_jac"))
    # The many-arm entry point is newer: an extension built before it still serves one arm.
    batch = getattr(lib, "inspect_servo_run_batch", None)
    sizes = getattr(lib, "inspect_servo_batch_args", None)
    if batch is None or sizes is None or sizes() != BATCH_ARGS:
        batch = None
    else:
        batch.restype = None
        batch.argtypes = [ctypes.c_int, _P, _P, _P, _P, _P]
    kinematics = ctypes.cast(mj.mj_kinematics, _P).value
    return run, fns, batch, kinematics  # type: ignore[return-value]


def available() -> bool:
    """True if the C servo loop is built and enabled."""
    return _library() is not None


def batch_available() -> bool:
    """True if the C loop can step many arms in one call (:class:`NativeBatch`)."""
    lib = _library()
    return lib is not None and lib[2] is not None


class NativeServoLoop:
    """Pointers into one ``MjData`` for the C loop (they stay valid for its lifetime)."""

    def __init__(self, model: Any, data: Any, idx: Any, ctrl_ids: NDArray) -> None:
        lib = _library()
        if lib is None:
            raise RuntimeError("the C servo loop is not available (see inspect_env.robot.native)")
        self._run, fns = lib[0], lib[1]
        self._mj = (model._address, data._address, *fns)
        self._keep = (model, data)  # the addresses above live as long as these objects
        self._arrays = tuple(
            a.ctypes.data for a in (data.qpos, data.ctrl, data.xpos, data.xmat, data.site_xmat)
        )
        self.iparams = np.array(
            [
                model.nv,
                0,  # ik_period, set per call
                idx.body_tool,
                idx.site_base,
                *idx.qpos_adr,
                *idx.dof_adr,
                *ctrl_ids,
            ],
            dtype=np.int32,
        )
        self._jac = np.zeros(6 * model.nv)
        self.state = np.zeros(STATE_SIZE)
        self._empty = np.zeros((0, 8))
        # Addresses of the buffers this object owns (fixed for its lifetime).
        self._iparams_p = self.iparams.ctypes.data
        self._state_p = self.state.ctypes.data
        self._jac_p = self._jac.ctypes.data

    def args(
        self, dparams: NDArray, ik_period: int, queue: NDArray | None
    ) -> tuple[tuple[int, ...], int]:
        """The ``BATCH_ARGS`` pointers of one call (``dparams`` and ``queue`` must stay alive
        until it returns) and the number of queue rows; sets the per-call ``ik_period``."""
        self.iparams[1] = ik_period
        q = self._empty if queue is None else queue
        ptrs = (
            *self._mj,
            *self._arrays,
            self._iparams_p,
            dparams.ctypes.data,
            self._state_p,
            q.ctypes.data,
            self._jac_p,
        )
        return ptrs, len(q)

    def run(self, dparams: NDArray, ik_period: int, queue: NDArray | None, n_steps: int) -> int:
        """``n_steps`` cycles from ``self.state``; returns the queue rows consumed.
        ``queue``: C-contiguous float64 ``(n, 8)`` rows, or None for none."""
        ptrs, n_queue = self.args(dparams, ik_period, queue)
        return int(self._run(*ptrs[:14], n_queue, int(n_steps), ptrs[14]))


class NativeBatch:
    """Many :class:`NativeServoLoop` run by one C call (``inspect_servo_run_batch``), each arm
    followed by ``mj_kinematics``: the same results as one :meth:`NativeServoLoop.run` each."""

    def __init__(self, loops: list[NativeServoLoop]) -> None:
        lib = _library()
        if lib is None or lib[2] is None:
            raise RuntimeError("the many-arm C loop is not built (see inspect_env.robot.native)")
        self._batch, self._kinematics = lib[2], lib[3]
        self.loops = loops
        n = len(loops)
        self._ptrs = np.zeros((n, BATCH_ARGS), dtype=np.uint64)
        # The pointers that never change (model, data, functions, arrays, own buffers), once;
        # run() fills the two that do (dparams, queue).
        self._dparams_col, self._queue_col = 11, 13
        for i, loop in enumerate(loops):
            self._ptrs[i] = loop.args(np.zeros(1), 1, None)[0]
        self._n_queue = np.zeros(n, dtype=np.int32)
        self._n_steps = np.zeros(n, dtype=np.int32)
        self._used = np.zeros(n, dtype=np.int32)
        self._empty = np.zeros((0, 8))

    def run(self, calls: list[tuple[NDArray, int, NDArray | None]], n_steps: NDArray) -> NDArray:
        """``calls[i] = (dparams, ik_period, queue)`` of arm i, ``n_steps[i]`` physics steps;
        returns the queue rows each arm consumed. The arrays must stay alive until it returns."""
        dparams_p, queue_p, n_queue = [], [], []
        for loop, (dparams, ik_period, queue) in zip(self.loops, calls, strict=True):
            loop.iparams[1] = ik_period
            q = self._empty if queue is None else queue
            dparams_p.append(dparams.ctypes.data)
            queue_p.append(q.ctypes.data)
            n_queue.append(len(q))
        self._ptrs[:, self._dparams_col] = dparams_p
        self._ptrs[:, self._queue_col] = queue_p
        self._n_queue[:] = n_queue
        self._n_steps[:] = n_steps
        self._batch(
            len(self.loops),
            self._ptrs.ctypes.data,
            self._n_queue.ctypes.data,
            self._n_steps.ctypes.data,
            self._kinematics,
            self._used.ctypes.data,
        )
        return self._used.copy()
