"""The one forkserver every child process of the project is forked from (eval workers, the twin).

Python keeps a single forkserver per process: the first ``Process.start()`` of the
``forkserver`` context starts it (a fresh interpreter that imports the preload modules once),
and every later child is forked from it in milliseconds, without the parent's threads or GL
contexts (which a plain ``fork`` would copy). A ``spawn`` child instead imports everything
again and tears its interpreter down at exit: for the twin (mujoco and the robot model) that
was 4-5 s a start and 1 s a close on a loaded 2-core machine, against 1.5-2 s and 0.06 s forked.

``context(preload)`` asks for ``preload`` on top of what earlier callers asked for; modules
asked for after the server started are imported by each child instead (correct, only slower).
``start(process)`` starts a child with one BLAS/OpenMP thread unless the user set a count:
the forkserver takes the environment of the moment it starts, and N children on N cores must
not run N x N threads. A child that needs the parent's environment as it is now (not as it was
when the server started) takes ``os.environ`` as an argument and applies it with ``adopt``.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

SINGLE_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
_PRELOAD: dict[str, None] = {}  # in the order asked for


def context(preload: Iterable[str] = ()) -> Any:
    """The ``forkserver`` context, with ``preload`` added to the modules its server imports."""
    _PRELOAD.update(dict.fromkeys(preload))
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(list(_PRELOAD))
    return ctx


def child_environ() -> dict[str, str]:
    """The environment a child should run with: the parent's, one thread where it sets none."""
    return {**dict.fromkeys(SINGLE_THREAD_ENV, "1"), **os.environ}


def start(process: Any) -> None:
    """``process.start()`` with the thread counts of :func:`child_environ` in ``os.environ``
    (they reach the forkserver if this start is the one that starts it), then put back."""
    environ = child_environ()
    saved = {k: os.environ.get(k) for k in SINGLE_THREAD_ENV}
    os.environ.update({k: environ[k] for k in SINGLE_THREAD_ENV})
    try:
        process.start()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)


def adopt(environ: Mapping[str, str], path: Sequence[str]) -> None:
    """In a child: take the parent's environment and ``sys.path`` as they were at its start."""
    os.environ.clear()
    os.environ.update(environ)
    sys.path[:] = list(path)
