"""Per-task overhead of the local pool and of Ray tasks, without the episodes' own work.

Runs N tasks that do nothing but return a payload the size of an episode's result (a
results.json record and a 450-sample trace, ~30 KB) through ``evaluation.pool.run_tasks`` and
``inspect_env.core.ray_backend.run_tasks`` (a private local Ray instance) with W workers each, and
prints the wall time per task after start-up. Divide by the wall time of an episode to get the
overhead per episode. Usage: python scripts/bench/overhead.py [N] [W]
"""

from __future__ import annotations

import sys
import time

import numpy as np

from inspect_env.core import ray_backend
from inspect_env.evaluation import pool


def payload(i: int) -> tuple[dict, np.ndarray]:
    return {"seed": i, "final_error_deg": 0.1 * i, "success": True}, np.zeros((450, 8))


def timed(run, n: int) -> float:
    got: dict = {}
    t0 = time.perf_counter()
    run([(i, i) for i in range(n)], got)
    dt = time.perf_counter() - t0
    assert sorted(got) == list(range(n))
    return dt


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 400
    w = int(sys.argv[2]) if len(sys.argv) > 2 else 2

    def local(tasks, got):
        pool.run_tasks(payload, tasks, w, got.__setitem__, print)

    def ray_tasks(tasks, got):
        ray_backend.run_tasks(payload, tasks, got.__setitem__, print)

    timed(local, w)  # start-up (forkserver, imports) not counted
    t_local = timed(local, n)
    ray_backend.connect("local", num_cpus=w)
    timed(ray_tasks, 2 * w)  # Ray's workers started
    t_ray = timed(ray_tasks, n)
    ray_backend.disconnect()
    print(f"{n} tasks on {w} workers: local pool {1e3 * t_local / n:.2f} ms/task, "
          f"Ray {1e3 * t_ray / n:.2f} ms/task")  # fmt: skip


if __name__ == "__main__":
    main()
