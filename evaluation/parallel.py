"""The one runner of ``inspect-env eval`` and ``sweep``: episodes in this process, on local
processes (:mod:`.pool`) or as Ray tasks (:mod:`inspect_env.core.ray_backend`).

An :class:`EpisodeJob` says everything a worker needs to build the env and the policy of a
scenario (names and numbers only, so it pickles and hashes); an episode is a job and a seed.
A worker (or this process, with one worker) keeps the env and policy of its last job, and runs
episodes through :func:`inspect_env.evaluation.harness.run_episode`, so an episode gives the
same record wherever it runs: ``reset(seed=...)`` draws the whole scene and the policy is reset.
The parent orders results by seed before anything is summarised or written, so completion order
never shows, and the backend never shows in a file: 1 worker and N workers write the same
results.json, CSVs and report.

A failing episode, on every backend: an exception it raises (any ``Exception``) or the death of
its process is retried up to ``retries`` times, then the episode is recorded as failed by seed
(``failed_episodes`` in results.json, the report's failures, one line on stderr per distinct
error) and the run goes on with the other episodes; the run then exits 1 and its report says
PARTIAL. Why carry on rather than stop: episodes are independent draws, so one seed's failure
(no reachable start pose, a policy that raises on one observation, a worker killed by the OOM
killer) says nothing about the others, and stopping would throw away the evidence of the rest;
a pool cannot stop mid-flight without losing the episodes in flight anyway. The retries are the
same in this process as on the pool, so the attempts reported do not depend on ``--workers``.

``run_eval`` is ``inspect-env eval``'s loop: every scenario's episodes in one queue, one
progress bar, each episode's CSV and the scenario's ``results.json`` written by the parent as
results arrive (at most once a second for results.json, and at the end).
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

from inspect_env.core.errors import ConfigError
from inspect_env.scene.scenarios import Scenario, get_scenario

RETRIES_DEFAULT = 2  # a task is tried 1 + 2 times before it is reported as failed
PRELOAD = ("inspect_env.evaluation.harness",)


def default_workers() -> int:
    """All cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


@dataclass(frozen=True)
class EpisodeJob:
    """A scenario with its run options and overrides, as a worker rebuilds it.

    ``controller``: ``AdmittanceConfig`` fields over the scenario's; ``env``: ``EnvConfig``
    fields over the scenario's options, a dotted name reaching into a nested option
    (``operator.speed_mps``). Both are sorted ``(name, value)`` pairs."""

    scenario: str
    policy: str
    noise: str
    image: bool
    duration_s: float | None = None
    estimator: str = "raw"
    perception_model: str = "pipeline"
    controller: tuple[tuple[str, Any], ...] = ()
    env: tuple[tuple[str, Any], ...] = ()
    reference: bool = True  # the 1-DOF check in each record (the paper's controller only)


def _merge(options: Mapping[str, Any], overrides: Iterable[tuple[str, Any]]) -> dict[str, Any]:
    out = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in options.items()}
    for name, value in overrides:
        head, _, rest = name.partition(".")
        if rest:
            out[head] = {**out.get(head, {}), rest: value}
        else:
            out[head] = value
    return out


def job_scenario(job: EpisodeJob) -> Scenario:
    """The job's scenario with its controller and env overrides applied."""
    sc = get_scenario(job.scenario)
    return dataclasses.replace(
        sc,
        controller=MappingProxyType(_merge(sc.controller, job.controller)),
        env_options=MappingProxyType(_merge(sc.env_options, job.env)),
    )


def make_env(job: EpisodeJob) -> Any:
    from inspect_env.envs.env import InspectSurfaceEnv

    sc = job_scenario(job)
    return InspectSurfaceEnv(
        **sc.env_kwargs(job.noise, include_depth=job.image),
        estimator=job.estimator,
        perception_model=job.perception_model,
    )


# --- the worker side ---------------------------------------------------------------------------
_WORKER_CACHE: dict[EpisodeJob, tuple[Any, Any, Scenario, int]] = {}


def _prepared(job: EpisodeJob) -> tuple[Any, Any, Scenario, int]:
    """This process's env, policy, scenario and step count for ``job`` (one job kept)."""
    if job not in _WORKER_CACHE:
        for env, *_ in _WORKER_CACHE.values():
            env.close()
        _WORKER_CACHE.clear()
        from inspect_env.controllers.admittance import scenario_controller
        from inspect_env.training.policies import resolve_policy

        sc = job_scenario(job)
        env = make_env(job)
        dt = env.cfg.ctrl_dt_s
        policy = resolve_policy(job.policy).make(scenario_controller(sc), dt)
        _WORKER_CACHE[job] = (env, policy, sc, sc.n_steps(dt, job.duration_s))
    return _WORKER_CACHE[job]


def run_episode_task(task: tuple[EpisodeJob, int]) -> tuple[dict[str, Any], Any, Any]:
    """``(job, seed)`` -> ``(record, trace, gl)``: what every backend calls. ``gl``: the GL
    back end and renderer this process renders with (``None`` if it has rendered nothing)."""
    from inspect_env.evaluation.harness import run_episode
    from inspect_env.sensing.camera import gl_used

    job, seed = task
    env, policy, sc, n_steps = _prepared(job)
    record, trace = run_episode(env, policy, sc, seed, n_steps, job.reference)
    return record, trace, gl_used()


def release_worker_cache() -> None:
    """Close the env kept by :func:`_prepared` (the serial backend's, in this process)."""
    for env, *_ in _WORKER_CACHE.values():
        env.close()
    _WORKER_CACHE.clear()


# --- the parent side ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Backend:
    """Where episodes run: ``workers`` local processes, or the Ray cluster at ``ray_address``
    (connected by :func:`inspect_env.core.ray_backend.connect` before anything is
    written)."""

    workers: int
    ray_address: str | None = None
    retries: int = RETRIES_DEFAULT

    def describe(self) -> str:
        if self.ray_address is not None:
            return f"Ray cluster at {self.ray_address}"
        if self.workers == 1:
            return "this process (1 worker)"
        return f"{self.workers} local workers"


def run_episodes(
    backend: Backend,
    tasks: list[tuple[Any, tuple[EpisodeJob, int]]],
    on_result: Callable[[Any, tuple[dict, Any, Any]], None],
    on_failure: Callable[[Any, Any], None],
) -> None:
    """Every ``(key, (job, seed))`` of ``tasks`` on ``backend``; results and failures by key."""
    attempts = 1 + backend.retries
    if backend.workers == 1 and backend.ray_address is None:
        _run_here(tasks, on_result, on_failure, attempts)
        return
    if backend.ray_address is not None:
        from inspect_env.core import ray_backend

        ray_backend.run_tasks(run_episode_task, tasks, on_result, on_failure, attempts=attempts)
        return
    from inspect_env.evaluation import pool

    pool.run_tasks(
        run_episode_task,
        tasks,
        backend.workers,
        on_result,
        on_failure,
        attempts=attempts,
        preload=PRELOAD,
    )


def _run_here(
    tasks: list[tuple[Any, tuple[EpisodeJob, int]]],
    on_result: Callable[[Any, tuple[dict, Any, Any]], None],
    on_failure: Callable[[Any, Any], None],
    attempts: int,
) -> None:
    """``--workers 1``: in this process, one after another. An exception is retried and
    reported exactly as a pool worker reports it (module docstring); Ctrl-C and SIGTERM
    (``KeyboardInterrupt``) are not caught. Nothing can kill a worker here but the whole run."""
    from inspect_env.evaluation.pool import TaskFailure, exception_line

    try:
        for key, task in tasks:
            for attempt in range(1, attempts + 1):
                try:
                    value = run_episode_task(task)
                except Exception as exc:  # noqa: BLE001 - as the pool's workers: reported
                    if attempt == attempts:
                        on_failure(key, TaskFailure(attempts, exception_line(exc)))
                else:
                    on_result(key, value)
                    break
    finally:
        release_worker_cache()


GL_NOT_USED = {"backend": "none", "renderer": "the image-free env renders nothing"}
GL_UNKNOWN = {"backend": "unknown", "renderer": "no episode came back to say"}


def gl_of_run(image: bool, seen: Iterable[dict[str, str]]) -> dict[str, str]:
    """The provenance's ``machine.gl`` of a run: what its episodes' processes rendered with
    (``seen``, from :func:`run_episode_task`), never what this process could have used."""
    distinct = sorted({(g["backend"], g["renderer"]) for g in seen})
    if not image:
        return dict(GL_NOT_USED)
    if not distinct:
        return dict(GL_UNKNOWN)
    return {
        "backend": "; ".join(b for b, _ in distinct),
        "renderer": "; ".join(r for _, r in distinct),
    }


@dataclass
class _ScenarioRun:
    scenario: Scenario
    folder: Path
    header: dict
    planned: int
    records: dict[int, dict] = dataclasses.field(default_factory=dict)
    traces: dict[int, Any] = dataclasses.field(default_factory=dict)
    failed: dict[int, dict] = dataclasses.field(default_factory=dict)  # seed -> why
    written_at: float = 0.0

    @property
    def complete(self) -> bool:
        return len(self.records) == self.planned

    def write(self, provenance: dict | None, force: bool = False) -> None:
        from inspect_env.evaluation import report as R

        if force or time.monotonic() - self.written_at > 1.0:
            if provenance is not None:
                self.header["provenance"] = provenance
            records = [self.records[s] for s in sorted(self.records)]
            failed = [self.failed[s] for s in sorted(self.failed)]
            R.write_results(self.folder, self.header, records, self.complete, failed)
            self.written_at = time.monotonic()


def _scenario_run(job: EpisodeJob, out: Path, episodes: int, seed: int, desc: Any) -> _ScenarioRun:
    from inspect_env.controllers.admittance import derived, scenario_controller
    from inspect_env.evaluation import report as R

    sc = job_scenario(job)
    env = make_env(job)  # for the header only (ctrl_dt_s, the error model)
    try:
        dt = env.cfg.ctrl_dt_s
        header = R.results_header(
            sc,
            desc,
            derived(scenario_controller(sc)),
            env,
            episodes,
            seed,
            sc.n_steps(dt, job.duration_s) * dt,
            job.image,
        )
    finally:
        env.close()
    return _ScenarioRun(sc, R.scenario_folder(out, sc.name), header, episodes)


@dataclass
class EvalOutcome:
    """What :func:`run_eval` ran: the complete scenarios as the plots take them
    (``{name: (scenario, results, traces)}``), one line per distinct error of the failed
    episodes, the provenance of the run as it ended (``None`` if none was given), and the
    interrupt that stopped it (the caller writes its report, then raises it)."""

    done: dict[str, tuple[Scenario, dict, list]]
    failures: list[str]
    provenance: dict | None
    interrupted: KeyboardInterrupt | None = None


def failure_lines(failed: Mapping[str, Mapping[int, dict]]) -> list[str]:
    """One line per distinct error: how many episodes it failed, which (scenario, seeds)."""
    by_error: dict[tuple[str, int], dict[str, list[int]]] = {}
    for name, seeds in failed.items():
        for seed, f in sorted(seeds.items()):
            by_error.setdefault((f["error"], f["attempts"]), {}).setdefault(name, []).append(seed)
    lines = []
    for (error, attempts), where in by_error.items():
        n = sum(len(v) for v in where.values())
        at = "; ".join(
            f"{name} seed{'s' if len(v) > 1 else ''} {_seeds(v)}" for name, v in where.items()
        )
        tries = f"{attempts} time{'s' if attempts > 1 else ''}"
        lines.append(f"{n} episode{'s' if n > 1 else ''} failed {tries} ({at}): {error}")
    return lines


def _seeds(seeds: list[int]) -> str:
    """``0-2, 5`` for ``[0, 1, 2, 5]``."""
    runs: list[list[int]] = []
    for s in seeds:
        if runs and s == runs[-1][-1] + 1:
            runs[-1].append(s)
        else:
            runs.append([s])
    return ", ".join(str(r[0]) if len(r) == 1 else f"{r[0]}-{r[-1]}" for r in runs)


def run_eval(
    jobs: list[tuple[EpisodeJob, int]],
    seed: int,
    out: Path,
    desc: Any,
    backend: Backend,
    provenance: Any = None,
) -> EvalOutcome:
    """Run ``(job, episodes)`` per scenario on ``backend`` (any backend: the same files);
    ``provenance``: a :class:`inspect_env.core.provenance.Provenance`, recorded in every
    results.json with the GL the episodes used (:func:`gl_of_run`). Ctrl-C / SIGTERM: the
    results so far are written (``complete`` false) and the interrupt is returned in the
    outcome, so the caller can write the report before it raises it."""
    from tqdm import tqdm

    from inspect_env.evaluation import report as R

    runs = {job.scenario: _scenario_run(job, out, n, seed, desc) for job, n in jobs}
    image = any(job.image for job, _ in jobs)
    gl_seen: list[dict[str, str]] = []
    tasks = [((job.scenario, seed + i), (job, seed + i)) for job, n in jobs for i in range(n)]
    bar = tqdm(total=len(tasks), desc=backend.describe(), unit="ep", file=sys.stderr)

    def prov(run: _ScenarioRun | None) -> dict | None:
        if provenance is None:
            return None
        complete = all(r.complete for r in runs.values()) if run is None else run.complete
        return provenance.as_dict(complete, gl=gl_of_run(image, gl_seen))

    def on_result(key: tuple[str, int], value: tuple[dict, Any, Any]) -> None:
        run = runs[key[0]]
        record, trace, gl = value
        if gl is not None and gl not in gl_seen:
            gl_seen.append(gl)
        run.records[key[1]], run.traces[key[1]] = record, trace
        R.write_episode_csv(run.folder / "episodes" / f"{key[1]}.csv", trace)
        run.write(prov(run), force=run.complete)
        bar.update()
        ok = sum(r["success"] for v in runs.values() for r in v.records.values())
        bar.set_postfix(ok=ok, failed=sum(len(v.failed) for v in runs.values()))

    def on_failure(key: tuple[str, int], failure: Any) -> None:
        run = runs[key[0]]
        run.failed[key[1]] = {"seed": key[1], "attempts": failure.attempts, "error": failure.error}
        run.write(prov(run), force=True)
        bar.update()
        bar.set_postfix(failed=sum(len(v.failed) for v in runs.values()))

    interrupted = None
    try:
        run_episodes(backend, tasks, on_result, on_failure)
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM through core.tasks.terminate_as_interrupt
        interrupted = exc
    finally:
        bar.close()
        for run in runs.values():
            run.write(prov(run), force=True)
    done = {
        name: (
            run.scenario,
            R.load_results(run.folder),
            [run.traces[s] for s in sorted(run.traces)],
        )
        for name, run in runs.items()
        if run.complete
    }
    failures = failure_lines({name: run.failed for name, run in runs.items()})
    return EvalOutcome(done, failures, prov(None), interrupted)


def make_backend(workers: int | None, ray: str | None, retries: int) -> Backend:
    """``--workers`` / ``--ray`` / ``--retries`` made concrete (workers None: all cores), Ray
    connected; ``ConfigError`` (nothing written yet) on bad values or an unreachable cluster."""
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    if retries < 0:
        raise ConfigError(f"--retries must be >= 0, got {retries}")
    n = default_workers() if workers is None else workers
    address = None
    if ray is not None:
        from inspect_env.core import ray_backend

        address = ray_backend.connect(ray, num_cpus=n)
    return Backend(n, address, retries)


def close_backend(backend: Backend) -> None:
    """Shut down what :func:`make_backend` started for this run (a private Ray instance)."""
    if backend.ray_address == "local":
        from inspect_env.core import ray_backend

        ray_backend.disconnect()
