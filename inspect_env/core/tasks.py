"""What every task runner reports for a task it gave up on: the local pool
(``inspect_env.evaluation.pool``), this process (``evaluation.parallel``) and Ray
(:mod:`inspect_env.core.ray_backend`)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TaskFailure:
    """A task given up after ``attempts`` tries; ``error`` is the last one (a traceback's last
    line, or how the worker died)."""

    attempts: int
    error: str
