"""A local process pool that outlives its workers, for episodes that may crash a process.

``run_tasks(fn, tasks, workers, ...)`` calls ``fn(arg)`` for every ``(key, arg)`` in ``tasks``
on ``workers`` processes and reports each result through ``on_result(key, value)`` in completion
order (the caller orders them by key). Each worker holds one task at a time, so when a worker
dies (a segfault, the OOM killer, ``kill -9``) the parent knows exactly which task it held: that
task is queued again on a fresh worker. A task that raises, or kills its worker, ``attempts``
times is given up and reported through ``on_failure(key, TaskFailure)`` with its last error;
the other tasks go on, so a run never hangs on one bad task.

Why not ``concurrent.futures.ProcessPoolExecutor``: one dead worker breaks the whole executor
(``BrokenProcessPool`` for every pending future), without saying which task killed it, so a
retry budget per task is impossible. The workers are forked from a ``forkserver`` that has
imported ``preload`` once: a fresh or replacement worker starts in milliseconds, and never
inherits the parent's threads or GL contexts (which ``fork`` would).
"""

from __future__ import annotations

import signal
import sys
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any

from inspect_env.core import forkserver
from inspect_env.core.tasks import TaskFailure


def exception_line(exc: BaseException) -> str:
    """The last line of ``exc``'s traceback (``ValueError: bad task 1``): how a task's error is
    reported, by the pool's workers and by the serial backend alike."""
    return traceback.format_exception_only(type(exc), exc)[-1].strip()


def _worker_loop(
    conn: Connection, fn: Callable[[Any], Any], environ: dict[str, str], path: list[str]
) -> None:
    """Run tasks from ``conn`` until it sends ``None`` or is gone; exceptions go back as text.
    ``environ`` and ``path``: the parent's environment and ``sys.path`` now (the forkserver
    has those of its own start), so a ``module:attr`` policy imports in a worker as in the
    parent. Ctrl-C and SIGTERM (a ``timeout`` or a scheduler signals the whole process group)
    are the parent's to handle: it writes the partial report and kills the workers. A parent
    that died without doing so closes the pipe: the worker then ends quietly, not with a
    ``BrokenPipeError`` traceback."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    forkserver.adopt(environ, path)
    try:
        while True:
            msg = conn.recv()
            if msg is None:
                return
            key, arg = msg
            try:
                conn.send(("ok", key, fn(arg)))
            except Exception as exc:  # noqa: BLE001 - any failure of a task is reported
                conn.send(("error", key, exception_line(exc)))
    except (EOFError, OSError):  # the parent is gone
        return


def _death(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        try:
            return f"worker died by signal {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"worker died by signal {-exitcode}"
    return f"worker exited with code {exitcode}"


@dataclass
class _Worker:
    process: Any
    conn: Connection
    task: tuple[Any, Any, int] | None = None  # (key, arg, attempts so far)


class _Pool:
    def __init__(self, fn: Callable[[Any], Any], preload: Sequence[str]) -> None:
        self.ctx = forkserver.context(preload)
        self.fn = fn
        self.workers: list[_Worker] = []

    def start_worker(self) -> _Worker:
        parent, child = self.ctx.Pipe()
        environ = forkserver.child_environ()  # one BLAS/OpenMP thread per worker
        proc = self.ctx.Process(
            target=_worker_loop, args=(child, self.fn, environ, list(sys.path)), daemon=True
        )
        forkserver.start(proc)
        child.close()
        worker = _Worker(proc, parent)
        self.workers.append(worker)
        return worker

    def retire(self, worker: _Worker) -> None:
        self.workers.remove(worker)
        worker.conn.close()
        worker.process.join(timeout=1.0)

    def shutdown(self, kill: bool) -> None:
        for w in list(self.workers):
            if kill:
                w.process.kill()
            else:
                try:
                    w.conn.send(None)
                except OSError:
                    pass
        for w in list(self.workers):
            self.retire(w)


def run_tasks(
    fn: Callable[[Any], Any],
    tasks: Iterable[tuple[Any, Any]],
    workers: int,
    on_result: Callable[[Any, Any], None],
    on_failure: Callable[[Any, TaskFailure], None],
    *,
    attempts: int = 3,
    preload: Sequence[str] = (),
) -> None:
    """Run every task to a result or a :class:`TaskFailure` (module docstring). ``fn`` must be
    a module-level function (it is pickled by name); ``preload``: modules the forkserver
    imports once. Ctrl-C kills the workers and re-raises."""
    if workers < 1 or attempts < 1:
        raise ValueError(f"workers and attempts must be >= 1, got {workers}, {attempts}")
    queue: deque[tuple[Any, Any, int]] = deque((k, a, 0) for k, a in tasks)
    pool = _Pool(fn, preload)
    try:
        for _ in range(min(workers, len(queue))):
            pool.start_worker()
        while queue or any(w.task for w in pool.workers):
            for w in pool.workers:
                if w.task is None and queue:
                    w.task = queue.popleft()
                    try:
                        w.conn.send(w.task[:2])
                    except OSError:
                        pass  # it died while idle: its sentinel reports it, charging this task
            _collect(pool, queue, on_result, on_failure, attempts)
    except BaseException:
        pool.shutdown(kill=True)
        raise
    pool.shutdown(kill=False)


def _collect(
    pool: _Pool,
    queue: deque[tuple[Any, Any, int]],
    on_result: Callable[[Any, Any], None],
    on_failure: Callable[[Any, TaskFailure], None],
    attempts: int,
) -> None:
    """Wait for a result or a death, and account for it."""
    busy = [w for w in pool.workers if w.task is not None]
    ready = set(wait([w.conn for w in busy] + [w.process.sentinel for w in busy]))
    for w in busy:
        key, arg, tries = w.task or (None, None, 0)
        outcome: tuple[str, Any, Any] | None = None
        if w.conn in ready:
            try:
                outcome = w.conn.recv()
            except (EOFError, OSError):
                outcome = None  # died mid-send: handled as a death below
        elif w.process.sentinel not in ready:
            continue
        if outcome is not None and outcome[0] == "ok":
            w.task = None
            on_result(key, outcome[2])
            continue
        error = outcome[2] if outcome is not None else None
        if error is None:  # the worker is gone: replace it
            w.process.join(timeout=1.0)
            error = _death(w.process.exitcode)
            pool.retire(w)
            if queue or tries + 1 < attempts:
                pool.start_worker()
        else:
            w.task = None
        if tries + 1 < attempts:
            queue.appendleft((key, arg, tries + 1))
        else:
            on_failure(key, TaskFailure(tries + 1, error))
