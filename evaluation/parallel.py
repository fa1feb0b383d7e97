"""Episodes in parallel: on local processes (:mod:`.pool`) or as Ray tasks (:mod:`.ray_backend`).

An :class:`EpisodeJob` says everything a worker needs to build the env and the policy of a
scenario (names and numbers only, so it pickles and hashes); an episode is a job and a seed.
A worker keeps the env and policy of its last job, and runs episodes through the harness's own
:func:`inspect_env.evaluation.harness.run_episode`, so an episode gives the same record wherever
it runs: ``reset(seed=...)`` draws the whole scene and the policy is reset. The parent orders
results by seed before anything is summarised or written, so completion order never shows.

``run_eval`` is ``inspect-env eval --workers N`` / ``--ray``: every scenario's episodes in one
queue, one progress bar, each episode's CSV and the scenario's ``results.json`` written by the
parent as results arrive (at most once a second for results.json, and at the end).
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

from inspect_env.core.errors import ConfigError, InspectEnvError
from inspect_env.scene.part_cli import part_overrides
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


def run_episode_task(task: tuple[EpisodeJob, int]) -> tuple[dict[str, Any], Any]:
    """``(job, seed)`` -> ``(record, trace)``: what the pool and the Ray tasks call."""
    from inspect_env.evaluation.harness import run_episode

    job, seed = task
    env, policy, sc, n_steps = _prepared(job)
    return run_episode(env, policy, sc, seed, n_steps, job.reference)


# --- the parent side ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Backend:
    """Where episodes run: ``workers`` local processes, or the Ray cluster at ``ray_address``
    (connected by :func:`inspect_env.evaluation.ray_backend.connect` before anything is
    written)."""

    workers: int
    ray_address: str | None = None
    retries: int = RETRIES_DEFAULT

    def describe(self) -> str:
        if self.ray_address is not None:
            return f"Ray cluster at {self.ray_address}"
        return f"{self.workers} local worker{'s' if self.workers > 1 else ''}"


def run_episodes(
    backend: Backend,
    tasks: list[tuple[Any, tuple[EpisodeJob, int]]],
    on_result: Callable[[Any, tuple[dict, Any]], None],
    on_failure: Callable[[Any, Any], None],
) -> None:
    """Every ``(key, (job, seed))`` of ``tasks`` on ``backend``; results and failures by key."""
    attempts = 1 + backend.retries
    if backend.workers == 1 and backend.ray_address is None:
        _run_here(tasks, on_result, on_failure, attempts)
        return
    if backend.ray_address is not None:
        from inspect_env.evaluation import ray_backend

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
    on_result: Callable[[Any, tuple[dict, Any]], None],
    on_failure: Callable[[Any, Any], None],
    attempts: int,
) -> None:
    """``--workers 1``: in this process, one after another (an exception is retried like the
    pool's; nothing can kill a worker here but the whole run)."""
    from inspect_env.evaluation.pool import TaskFailure

    for key, task in tasks:
        for attempt in range(1, attempts + 1):
            try:
                value = run_episode_task(task)
            except InspectEnvError as exc:
                if attempt == attempts:
                    on_failure(key, TaskFailure(attempts, f"{type(exc).__name__}: {exc}"))
            else:
                on_result(key, value)
                break


@dataclass
class _ScenarioRun:
    scenario: Scenario
    folder: Path
    header: dict
    planned: int
    records: dict[int, dict] = dataclasses.field(default_factory=dict)
    traces: dict[int, Any] = dataclasses.field(default_factory=dict)
    written_at: float = 0.0
    provenance: Callable[[bool], dict] | None = None  # complete -> results.json provenance

    def write(self, force: bool = False) -> None:
        from inspect_env.evaluation import report as R

        if force or time.monotonic() - self.written_at > 1.0:
            records = [self.records[s] for s in sorted(self.records)]
            complete = len(records) == self.planned
            if self.provenance is not None:
                self.header["provenance"] = self.provenance(complete)
            R.write_results(self.folder, self.header, records, complete)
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


def run_eval(
    jobs: list[tuple[EpisodeJob, int]],
    seed: int,
    out: Path,
    desc: Any,
    backend: Backend,
    provenance: Callable[[bool], dict] | None = None,
) -> tuple[dict[str, tuple[Scenario, dict, list]], list[str]]:
    """Run ``(job, episodes)`` per scenario on ``backend``; returns what the harness's plots
    take (``{name: (scenario, results, traces)}``, complete scenarios only) and one line per
    failed episode (scenario, seed, attempts, error). Ctrl-C: results so far are written."""
    from tqdm import tqdm

    from inspect_env.evaluation import report as R

    runs = {job.scenario: _scenario_run(job, out, n, seed, desc) for job, n in jobs}
    for run in runs.values():
        run.provenance = provenance
    tasks = [((job.scenario, seed + i), (job, seed + i)) for job, n in jobs for i in range(n)]
    failures: list[str] = []
    bar = tqdm(total=len(tasks), desc=backend.describe(), unit="ep", file=sys.stderr)

    def on_result(key: tuple[str, int], value: tuple[dict, Any]) -> None:
        run = runs[key[0]]
        record, trace = value
        run.records[key[1]], run.traces[key[1]] = record, trace
        R.write_episode_csv(run.folder / "episodes" / f"{key[1]}.csv", trace)
        run.write(force=len(run.records) == run.planned)
        bar.update()
        ok = sum(r["success"] for v in runs.values() for r in v.records.values())
        bar.set_postfix(ok=ok, failed=len(failures))

    def on_failure(key: tuple[str, int], failure: Any) -> None:
        failures.append(f"{key[0]} seed {key[1]}: failed {failure.attempts} times: {failure.error}")
        bar.update()
        bar.set_postfix(failed=len(failures))

    try:
        run_episodes(backend, tasks, on_result, on_failure)
    finally:
        bar.close()
        for run in runs.values():
            run.write(force=True)
    done = {
        name: (
            run.scenario,
            R.load_results(run.folder),
            [run.traces[s] for s in sorted(run.traces)],
        )
        for name, run in runs.items()
        if len(run.records) == run.planned
    }
    return done, failures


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
        from inspect_env.evaluation import ray_backend

        address = ray_backend.connect(ray, num_cpus=n)
    return Backend(n, address, retries)


def close_backend(backend: Backend) -> None:
    """Shut down what :func:`make_backend` started for this run (a private Ray instance)."""
    if backend.ray_address == "local":
        from inspect_env.evaluation import ray_backend

        ray_backend.disconnect()


def eval_main(
    args: Any,
    scenarios: list[Scenario],
    policy: Any,
    out: Path,
    backend: Backend,
    provenance: Any = None,
) -> int:
    """One policy of ``inspect-env eval`` on ``backend`` (the harness's ``main`` hands over here
    when ``--workers`` > 1 or ``--ray``): the same outputs as the serial run
    (``harness.run_policy``). Ctrl-C: the report of what finished is written (partial), then
    the interrupt propagates."""
    from inspect_env.evaluation import report as R

    image = bool(args.image or policy.needs_image)
    print(
        f"{R.run_header(R.policy_name(policy.details), args.noise, image, out)}, "
        f"estimator {args.estimator}, perception {args.perception}, on {backend.describe()}",
        flush=True,
    )
    reference = policy.spec == "admittance"
    jobs = [
        (
            EpisodeJob(
                sc.name,
                policy.spec,
                args.noise,
                image,
                args.duration,
                args.estimator,
                args.perception,
                env=part_overrides(args, sc),
                reference=reference,
            ),
            args.episodes or sc.default_episodes,
        )
        for sc in scenarios
    ]
    names = [sc.name for sc in scenarios]
    prov = (lambda complete: provenance.as_dict(complete)) if provenance is not None else None
    try:
        done, failures = run_eval(jobs, args.seed, out, policy.details, backend, prov)
    except KeyboardInterrupt:
        R.finish(out, names, names, None if prov is None else prov(False))
        raise
    for line in failures:
        print(f"inspect-env eval: error: {line}", file=sys.stderr)
    if not args.no_plots and done:
        from inspect_env.evaluation import plots

        plots.write_all(out, {n: done[n] for n in names if n in done})
    complete = not failures and len(done) == len(names)
    R.finish(out, names, names, None if prov is None else prov(complete))
    return 1 if failures else 0
