"""``inspect-env sweep``: a grid or random search over controller parameters and env options.

Usage::

    inspect-env sweep --param theta_max_deg=10:50:5 --param s=0.55:0.95:5 \\
        [--scenario randomised] [--episodes 20] [--seed 0] [--mode grid|random] [--samples N]
        [--sample-seed 0] [--noise d405] [--duration S] [--policy admittance]
        [--perception pipeline|surrogate] [--depth-obs render|raycast] [--out DIR]
        [--workers N] [--ray [ADDRESS]] [--retries K] [--no-plots] [--list]

Every setting runs the same episodes: seeds ``BASE + i`` of one scenario, so settings differ
only by what is swept. The env is the image-free one, or for a policy that reads the depth image
the image env with the options it records (a pixels policy's ``depth_obs_source``;
``--depth-obs`` over it), as ``inspect-env eval`` builds it (``ResolvedPolicy.episode_env``).
The scenario's own setting ("nominal": for randomised, the paper's theta_max 20 deg with our
s = 0.75) is always run too and marked, unless the sweep contains it.

Outputs in ``--out`` (default ``results/sweep-<timestamp>/``): ``sweep.json`` (the sweep as
asked and its settings), ``episodes.jsonl`` (one line per finished episode: setting, seed,
results.json record; appended and synced as each ends), ``sweep.csv`` and ``sweep.md`` (a row
per setting: success, convergence, final error, overshoot and peak speed statistics, Pareto
membership), ``sweep.png`` (convergence time against final error and against peak speed),
and ``provenance.json``: ``{"runs": [...]}``, one :mod:`inspect_env.core.provenance` record
per invocation that ran episodes into the folder (a resumed sweep was made by several), each
with ``complete``; ``sweep.md`` ends with the latest one's summary.

Resuming: run the same command with the same ``--out``; the episodes already in
``episodes.jsonl`` are kept and only the others run, so none is lost or run twice (a line cut
short by a kill is dropped, and its episode runs again). A folder holding a different sweep is
refused. Bad input (an unknown parameter, a value out of range, a bad form) exits 2 before any
episode runs, with the valid names and ranges. Exit codes as ``inspect-env eval``.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from inspect_env.core.errors import ConfigError, InspectEnvError
from inspect_env.envs import metrics as M
from inspect_env.envs.calibration_file import calibration_record, resolve_calibration
from inspect_env.envs.cli_options import (
    add_depth_obs_argument,
    add_part_arguments,
    check_duration,
)
from inspect_env.evaluation import parallel as P
from inspect_env.evaluation import sweep_params as SP
from inspect_env.evaluation.sweep_store import Appender, open_store
from inspect_env.scene.part_cli import check_parts, part_overrides

EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED, EXIT_TERMINATED = 1, 2, 130, 143
NOMINAL = "nominal"
# Columns of sweep.csv after the parameters: (column, summary key, statistic).
STATS = (
    ("convergence_median_s", "convergence_time_s", "median"),
    ("convergence_p90_s", "convergence_time_s", "p90"),
    ("never_converged", "convergence_time_s", "n_missing"),
    ("final_error_median_deg", "final_error_deg", "median"),
    ("final_error_p90_deg", "final_error_deg", "p90"),
    ("overshoot_p90_deg", "overshoot_deg", "p90"),
    ("peak_speed_p90_mps", "peak_linear_speed_mps", "p90"),
)


@dataclass(frozen=True)
class SweepSpec:
    """The sweep as asked (what ``sweep.json`` stores and a resume must match)."""

    mode: str
    params: tuple[str, ...]  # the --param texts, in order
    samples: int
    sample_seed: int
    scenario: str
    episodes: int
    seed: int
    noise: str
    duration_s: float | None
    policy: str
    perception: str = "pipeline"
    part: tuple[str, ...] = ()  # --part FILE ... (evaluation.part_cli), with its units, scale
    part_units: str = "m"
    part_scale: float = 1.0
    # --calibration FILE (absolute; inspect_env.envs.calibration_file) and its SHA-256, so a
    # resume with another file, or the same file changed, is refused
    calibration: str | None = None
    calibration_sha256: str | None = None
    # the env the policy runs on (ResolvedPolicy.episode_env): the image env for a policy that
    # reads the depth image, with the options it records (a pixels policy's depth_obs_source)
    image: bool = False
    policy_env: tuple[tuple[str, Any], ...] = ()
    # --depth-obs as given (None: not given): on the image env it replaces the policy's own
    # depth_obs_source, and policy_env holds the result
    depth_obs: str | None = None


def settings_of(spec: SweepSpec) -> list[dict[str, Any]]:
    """The settings (parameter name -> value) the spec asks for, in a fixed order; duplicates
    dropped. ``ConfigError`` on bad names, forms or values."""
    parsed = [SP.parse_values(text, spec.mode) for text in spec.params]
    names = [name for name, _, _ in parsed]
    if len(set(names)) != len(names):
        raise ConfigError(f"a parameter is given twice: {names}")
    if spec.mode == "grid":
        combos = itertools.product(*(values for _, _, values in parsed))
        out = [dict(zip(names, combo, strict=True)) for combo in combos]
    else:
        rng = np.random.default_rng(spec.sample_seed)
        out = [
            {name: SP.draw(SP.PARAMS[name], form, values, rng) for name, form, values in parsed}
            for _ in range(spec.samples)
        ]
    unique = {json.dumps(s, sort_keys=True): s for s in out}
    return list(unique.values())


def job_of(spec: SweepSpec, setting: dict[str, Any]) -> P.EpisodeJob:
    """The episode job of one setting (``{}``: the scenario's own, nominal setting), on the
    env the policy runs on (``spec.image``, ``spec.policy_env``) with the setting over it."""
    controller: list[tuple[str, Any]] = []
    env, noise = list(spec.policy_env), spec.noise
    for name, value in setting.items():
        p = SP.PARAMS[name]
        if p.target == "noise":
            noise = value
        else:
            (controller if p.target == "controller" else env).append((p.key, p.override(value)))
    if spec.part:
        env += [("part", spec.part), ("part_scale", spec.part_scale)]
        env.append(("part_units", spec.part_units))
    if spec.calibration is not None:
        env.append(("calibration", spec.calibration))
    return P.EpisodeJob(
        spec.scenario,
        spec.policy,
        noise,
        spec.image,
        spec.duration_s,
        perception_model=spec.perception,
        controller=tuple(sorted(controller)),
        env=tuple(sorted(dict(env).items())),
    )


def _resolved(job: P.EpisodeJob) -> tuple[Any, Any]:
    """The controller and env configs a job runs (built, so every check runs now)."""
    from inspect_env.controllers.admittance import scenario_controller

    env = P.make_env(job)
    try:
        return scenario_controller(P.job_scenario(job)), env.cfg
    finally:
        env.close()


def plan(spec: SweepSpec, with_nominal: bool = True) -> list[dict[str, Any]]:
    """Every setting to run, the nominal one first (``{NOMINAL: True}`` marks it; a swept
    setting equal to the nominal one is marked instead of adding it; ``with_nominal`` False:
    the swept settings only, none added). Builds each setting's controller and env so that a
    bad combination is refused now."""
    from inspect_env.scene.scenarios import get_scenario

    sc = get_scenario(spec.scenario)
    settings = settings_of(spec)
    if any("operator_speed_mps" in s for s in settings) and "operator" not in sc.env_options:
        raise ConfigError(
            f"operator_speed_mps has no effect in scenario {spec.scenario!r} (no operator); "
            "use a scenario with one (scan)"
        )
    nominal = _resolved(job_of(spec, {})) if with_nominal else None
    marked = False
    for s in settings:
        try:
            same = _resolved(job_of(spec, s)) == nominal
        except InspectEnvError as exc:
            raise ConfigError(f"setting {s}: {exc}") from None
        if same and with_nominal and not marked:
            s[NOMINAL] = marked = True
    return settings if marked or not with_nominal else [{NOMINAL: True}, *settings]


def nominal_values(spec: SweepSpec, names: list[str]) -> dict[str, Any]:
    """What the nominal setting uses for each of ``names`` (a per-episode range as "lo-hi")."""
    controller, cfg = _resolved(job_of(spec, {}))
    out: dict[str, Any] = {}
    for name in names:
        p = SP.PARAMS[name]
        if p.target == "controller":
            value = getattr(controller, p.key)
        else:
            value = cfg
            for part in p.key.split("."):
                value = getattr(value, part)
        if isinstance(value, tuple):
            value = value[0] if value[0] == value[1] else f"{value[0]:g}-{value[1]:g}"
        out[name] = value
    return out


def params_of(setting: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in setting.items() if k != NOMINAL}


# --- summaries -----------------------------------------------------------------------------------
def pareto_front(points: np.ndarray) -> np.ndarray:
    """Mask of the rows of ``points`` (n x 2, both minimised) that no other row dominates (<= in
    both, < in one); rows with a NaN are never on the front."""
    ok = np.all(np.isfinite(points), axis=1)
    front = np.zeros(len(points), dtype=bool)
    for i in np.flatnonzero(ok):
        others = points[ok]
        dominated = np.any(np.all(others <= points[i], axis=1) & np.any(others < points[i], axis=1))
        front[i] = not dominated
    return front


def summary_rows(
    settings: list[dict], done: dict[tuple[int, int], dict], spec: SweepSpec
) -> list[dict[str, Any]]:
    """A row per setting: its parameters, episode count, success rate, ``STATS``, and its
    membership of the two Pareto fronts (convergence median vs final error median, vs peak
    speed p90)."""
    names = list(dict.fromkeys(k for s in settings for k in params_of(s)))
    missing = any(n not in s for s in settings for n in names)
    nominal = nominal_values(spec, names) if missing else {}
    rows = []
    for i, s in enumerate(settings):
        recs = [
            done[(i, spec.seed + k)] for k in range(spec.episodes) if (i, spec.seed + k) in done
        ]
        summary = M.summarise_episodes([{k: _num(v) for k, v in r.items()} for r in recs])
        row: dict[str, Any] = {"setting": i, "nominal": bool(s.get(NOMINAL))}
        row.update({n: s[n] if n in s else nominal[n] for n in names})
        row["episodes"] = len(recs)
        row["success_rate"] = summary["success_rate"]
        for col, key, stat in STATS:
            row[col] = summary.get(key, {}).get(stat, math.nan)
        rows.append(row)
    conv = np.array([r["convergence_median_s"] for r in rows], dtype=float)
    for col, other in (
        ("pareto_error", "final_error_median_deg"),
        ("pareto_speed", "peak_speed_p90_mps"),
    ):
        mask = pareto_front(np.column_stack([conv, [r[other] for r in rows]]))
        for r, m in zip(rows, mask, strict=True):
            r[col] = bool(m)
    return rows


def _num(x: Any) -> Any:
    return math.nan if x is None else x


def write_tables(out: Path, rows: list[dict]) -> str:
    """``sweep.csv`` and ``sweep.md``; returns the markdown table."""
    with (out / "sweep.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    params = [k for k in rows[0] if k not in ("setting", "nominal", "episodes", "success_rate")]
    params = params[: params.index("convergence_median_s")]
    head = [*params, "episodes", "success", "convergence median / p90 [s]",
            "final error median / p90 [deg]", "overshoot p90 [deg]", "peak speed p90 [m/s]",
            "Pareto (error / speed)"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        never = f" ({r['never_converged']} never)" if r["never_converged"] else ""
        mark = " (nominal)" if r["nominal"] else ""
        cells = [f"{r[p]}" for p in params]
        cells[0] += mark
        cells += [
            str(r["episodes"]),
            f"{r['success_rate']:.0%}" if math.isfinite(r["success_rate"]) else "-",
            f"{r['convergence_median_s']:.2f} / {r['convergence_p90_s']:.2f}{never}",
            f"{r['final_error_median_deg']:.2f} / {r['final_error_p90_deg']:.2f}",
            f"{r['overshoot_p90_deg']:.2f}",
            f"{r['peak_speed_p90_mps']:.3f}",
            f"{'yes' if r['pareto_error'] else '-'} / {'yes' if r['pareto_speed'] else '-'}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    table = "\n".join(lines)
    (out / "sweep.md").write_text(table + "\n")
    return table


# --- running -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class SweepGroup:
    """One sweep of a run of several (``inspect-env eval --stress`` runs one per policy and
    axis): its spec, its settings (from :func:`plan`) and its folder."""

    spec: SweepSpec
    settings: list[dict[str, Any]]
    out: Path


def run(
    spec: SweepSpec,
    settings: list[dict],
    out: Path,
    backend: P.Backend,
    gl_seen: list[dict[str, str]] | None = None,
) -> tuple[dict[tuple[int, int], dict], list[str]]:
    """Run the episodes not yet in ``out``; returns all finished ones and the failures."""
    ((done, failures),) = run_groups([SweepGroup(spec, settings, out)], backend, gl_seen)
    return done, failures


def run_groups(
    groups: list[SweepGroup], backend: P.Backend, gl_seen: list[dict[str, str]] | None = None
) -> list[tuple[dict[tuple[int, int], dict], list[str]]]:
    """Run the episodes not yet in each group's folder, all groups' episodes in one queue
    (one progress bar, the workers kept busy across groups); per group, all its finished
    episodes by ``(setting, seed)`` and its failures. ``gl_seen`` gets the GL each process
    that rendered an episode rendered with (for :func:`parallel.gl_of_run`)."""
    from tqdm import tqdm

    dones, todo, stores = [], [], []
    failures: list[list[str]] = [[] for _ in groups]
    total = 0
    for g, group in enumerate(groups):
        spec, settings = group.spec, group.settings
        done = open_store(group.out, spec, settings)
        jobs = [job_of(spec, params_of(s)) for s in settings]
        todo += [
            ((g, i, spec.seed + k), (jobs[i], spec.seed + k))
            for i in range(len(settings))
            for k in range(spec.episodes)
            if (i, spec.seed + k) not in done
        ]
        dones.append(done)
        total += len(settings) * spec.episodes
    what = (
        f"{len(groups[0].settings)} settings x {groups[0].spec.episodes} episodes"
        if len(groups) == 1
        else f"{len(groups)} sweeps, {total} episodes"
    )
    print(f"{what}: {total - len(todo)} done, {len(todo)} to run on {backend.describe()}",
          flush=True)  # fmt: skip
    bar = tqdm(total=total, initial=total - len(todo), unit="ep", file=sys.stderr)
    try:
        stores = [Appender(group.out / "episodes.jsonl") for group in groups]

        def on_result(key: tuple[int, int, int], value: tuple[dict, Any, Any]) -> None:
            g, i, seed = key
            dones[g][(i, seed)] = value[0]
            gl = value[2]  # (record, trace, gl): parallel.run_episode_task
            if gl_seen is not None and gl is not None and gl not in gl_seen:
                gl_seen.append(gl)
            stores[g].add(i, seed, value[0])
            bar.update()

        def on_failure(key: tuple[int, int, int], failure: Any) -> None:
            g, i, seed = key
            failures[g].append(
                f"setting {i} {params_of(groups[g].settings[i])} seed {seed}: "
                f"failed {failure.attempts} times: {failure.error}"
            )
            bar.update()

        P.run_episodes(backend, todo, on_result, on_failure)
    finally:
        bar.close()
        for store in stores:
            store.close()
    return list(zip(dones, failures, strict=True))


# --- CLI ---------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    from inspect_env.envs.cli_options import add_env_option, add_env_options
    from inspect_env.evaluation.harness import add_scale_out_arguments
    from inspect_env.scene.scenarios import SCENARIOS

    p = argparse.ArgumentParser(
        prog="inspect-env sweep",
        description="Evaluate the controller over a grid or random sample of parameter "
        "settings, each on the same seeds.",
        epilog="parameters (NAME, valid values, meaning):\n" + SP.param_table(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=SPEC",
        help="a swept parameter: a,b,c or LO:HI:N (grid), LO:HI or a,b,c (random); repeat",
    )
    p.add_argument("--mode", choices=("grid", "random"), default="grid")
    p.add_argument("--samples", type=int, default=20, metavar="N", help="random: settings")
    p.add_argument("--sample-seed", type=int, default=0, metavar="S", help="random: its seed")
    p.add_argument("--scenario", default="randomised", help=f"valid: {', '.join(SCENARIOS)}")
    p.add_argument("--episodes", type=int, default=20, metavar="N", help="per setting")
    p.add_argument("--seed", type=int, default=0, metavar="BASE", help="episode i: BASE + i")
    add_env_options(p, "noise")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="episode [s]")
    p.add_argument(
        "--policy",
        default="admittance",
        metavar="admittance|admittance-rangecal|PATH.zip|module:attr",
        help="the policy, built on each setting's controller",
    )
    add_env_option(
        p, "perception_model", help="depth + estimator (pipeline) or the fast, slightly "
        "optimistic stand-in (surrogate)",
    )  # fmt: skip
    add_env_options(p, "calibration")
    add_depth_obs_argument(p)
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="also: resume DIR")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--list", action="store_true", help="print the parameters and exit")
    add_part_arguments(p)
    add_scale_out_arguments(p)
    return p


def _spec(args: argparse.Namespace) -> SweepSpec:
    from inspect_env.scene.scenarios import get_scenario
    from inspect_env.training.policies import resolve_policy

    if not args.param:
        raise ConfigError(f"give at least one --param NAME=SPEC; valid:\n{SP.param_table()}")
    check_parts(args, [get_scenario(args.scenario)])
    part = dict(part_overrides(args, get_scenario(args.scenario)))
    if args.episodes < 1 or args.samples < 1:
        raise ConfigError(f"--episodes and --samples must be >= 1, got {args.episodes}, "
                          f"{args.samples}")  # fmt: skip
    check_duration(args.duration)
    cal = calibration_record(resolve_calibration(args.calibration))
    policy = resolve_policy(args.policy)
    image, policy_env = policy.episode_env(False, args.depth_obs, args.perception)
    return SweepSpec(args.mode, tuple(args.param), args.samples if args.mode == "random" else 0,
                     args.sample_seed if args.mode == "random" else 0, args.scenario,
                     args.episodes, args.seed, args.noise, args.duration, args.policy,
                     args.perception, part.get("part", ()), part.get("part_units", "m"),
                     float(args.part_scale), cal and cal["path"],
                     cal and cal["sha256"], image, policy_env, args.depth_obs)  # fmt: skip


def finish(out: Path, spec: SweepSpec, settings: list[dict], done: dict, plots: bool) -> str:
    """Tables and plot from the episodes finished so far; returns the table."""
    rows = summary_rows(settings, done, spec)
    table = write_tables(out, rows)
    params = [k for k in rows[0] if k in SP.PARAMS]
    if plots:
        from inspect_env.evaluation.sweep_plots import write_sweep_plot

        title = f"{spec.scenario}, {spec.episodes} episodes per setting (seeds from {spec.seed})"
        if spec.perception == "surrogate":
            title += ", perception surrogate"
        write_sweep_plot(out / "sweep.png", rows, params, title)
    return table


def record_provenance(out: Path, prov: dict) -> list[dict]:
    """Append ``prov`` to ``<out>/provenance.json``'s runs (atomically); returns the runs."""
    path = out / "provenance.json"
    runs: list[dict] = []
    if path.is_file():
        try:
            runs = list(json.loads(path.read_text()).get("runs", []))
        except (OSError, ValueError, AttributeError):
            runs = []  # unreadable: this run's record starts a new list
    runs.append(prov)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps({"runs": runs}, indent=2, default=str) + "\n")
    tmp.replace(path)
    return runs


def interrupted(exc: KeyboardInterrupt, out: Path) -> int:
    """The line and exit code of a run stopped by Ctrl-C or SIGTERM whose finished episodes
    are kept in ``out`` for a resume."""
    from inspect_env.core.tasks import Terminated

    why = "terminated (SIGTERM)" if isinstance(exc, Terminated) else "interrupted"
    print(f"\n{why}: run the same command to resume {out}", file=sys.stderr)
    return EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``inspect-env sweep``; exit codes as ``inspect-env eval`` (SIGTERM ends
    it like Ctrl-C: the episodes so far are kept for a resume, exit 143)."""
    from inspect_env.core.provenance import Provenance, summary_lines
    from inspect_env.core.tasks import terminate_as_interrupt

    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    if args.list:
        print(SP.param_table())
        return 0
    try:
        spec = _spec(args)
        settings = plan(spec)
        backend = P.make_backend(args.workers, args.ray, args.retries)
        out = args.out or Path("results") / time.strftime("sweep-%Y%m%d-%H%M%S")
        open_store(out, spec, settings)
    except InspectEnvError as exc:
        print(f"inspect-env sweep: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    # the GL is recorded from the processes that render (parallel.gl_of_run), not probed here
    prov = Provenance(["inspect-env", "sweep", *argv], gl=False)
    gl_seen: list[dict[str, str]] = []
    undo = terminate_as_interrupt()
    try:
        done, failures = run(spec, settings, out, backend, gl_seen)
    except KeyboardInterrupt as exc:
        record_provenance(out, prov.as_dict(False, gl=P.gl_of_run(spec.image, gl_seen)))
        return interrupted(exc, out)
    finally:
        undo()
        P.close_backend(backend)
    gl = P.gl_of_run(spec.image, gl_seen)
    complete = not failures and len(done) == len(settings) * spec.episodes
    latest = prov.as_dict(complete, gl=gl)
    record_provenance(out, latest)
    table = finish(out, spec, settings, done, not args.no_plots)
    with (out / "sweep.md").open("a") as f:
        f.write("\n## Provenance (the latest run; every run: provenance.json)\n\n")
        f.write("\n".join(summary_lines(latest)) + "\n")
    print(table)
    for line in failures:
        print(f"inspect-env sweep: error: {line}", file=sys.stderr)
    print(f"results in {out}")
    return EXIT_FAILED if failures else 0
