"""What every task runner reports for a task it gave up on: the local pool
(``inspect_env.evaluation.pool``), this process (``evaluation.parallel``) and Ray
(:mod:`inspect_env.core.ray_backend`); and how a command that runs tasks takes SIGTERM
(:func:`terminate_as_interrupt`: ``inspect-env eval``, ``sweep``, ``train --optimize``)."""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class TaskFailure:
    """A task given up after ``attempts`` tries; ``error`` is the last one (a traceback's last
    line, or how the worker died)."""

    attempts: int
    error: str


class Terminated(KeyboardInterrupt):
    """SIGTERM (``timeout``, a scheduler, ``kill``), raised where Ctrl-C would be, so a
    terminated run ends as an interrupted one: the partial report, one line, exit 143."""


def terminate_as_interrupt() -> Callable[[], None]:
    """Make SIGTERM raise :class:`Terminated` in the main thread; returns the undo."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None  # signals are the main thread's; nothing to install

    def on_term(signum: int, frame: Any) -> None:
        raise Terminated

    previous = signal.signal(signal.SIGTERM, on_term)

    def undo() -> None:
        signal.signal(signal.SIGTERM, previous)

    return undo
