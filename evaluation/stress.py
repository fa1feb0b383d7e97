"""``inspect-env eval --stress``: where each policy breaks, one sim-to-real gap at a time.

Usage::

    inspect-env eval --stress [AXIS ...] [--stress-levels N] [--stress-episodes N]
                     [--policy P ...] [--seed BASE] [--noise d405] [--duration S]
                     [--perception pipeline|surrogate] [--out DIR] [--workers N] [--ray [ADDR]]

Each axis (:data:`AXES`) is a one-parameter grid sweep of :mod:`inspect_env.evaluation.sweep`
(``N`` levels from its low to its high end, both included) run for every policy on the same
seeds ``BASE + i``: servo latency 0-100 ms, servo gain 0.8-1.2 (fixed per level), camera-mount
error 0-2 deg (RMS of the per-episode rotation), depth noise scale 0.5-3x on the randomised
scenario, and the scanning operator's speed 0.01-0.09 m/s on ``scan``. Every other term keeps
its scenario's per-episode randomisation, so a level changes one thing only. The policies:
``--policy`` as given, else the admittance law, the curvature controller
(``admittance-curvature``) and every ``models/policies/*.zip`` that loads (one that does not is
listed in the report with why). The env is the image-free one, or for a policy that reads the
depth image the image env with the options it records (a pixels policy's ``depth_obs_source``;
``--depth-obs`` over it), as ``inspect-env eval`` builds it (``ResolvedPolicy.episode_env``).

All the sweeps' episodes go through one queue on one backend (:func:`sweep.run_groups`, the
runner of ``eval`` and ``sweep``), so ``--workers`` and ``--ray`` behave as there. Out (default
``results/stress-<timestamp>/``): ``<policy>/<axis>/`` a sweep folder each (``sweep.json``,
``episodes.jsonl``, ``sweep.csv``, ``sweep.md``: the same command with the same ``--out``
resumes), ``stress.csv`` (a row per policy, axis and level), ``stress_<axis>.png`` (success and
median convergence against the level, a line per policy), ``report.md`` (a table per axis,
the figures, the latest run's provenance) and ``provenance.json`` (every run into the folder).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from inspect_env.core.errors import ConfigError, InspectEnvError
from inspect_env.envs.cli_options import check_duration
from inspect_env.evaluation import parallel as P
from inspect_env.evaluation import sweep as S

LEVELS_DEFAULT = 5
EPISODES_DEFAULT = 4


@dataclass(frozen=True)
class StressAxis:
    """One sim-to-real gap: the sweep parameter ``param`` from ``low`` to ``high`` on
    ``scenario``; ``label`` and ``display_scale`` for the tables and figures (a value is shown
    times ``display_scale``)."""

    param: str
    low: float
    high: float
    scenario: str
    label: str
    display_scale: float = 1.0

    def shown(self, value: float) -> str:
        return f"{value * self.display_scale:g}"


AXES: dict[str, StressAxis] = {a.param: a for a in (
    StressAxis("servo_latency_s", 0.0, 0.1, "randomised", "servo latency [ms]", 1000.0),
    StressAxis("servo_gain", 0.8, 1.2, "randomised", "servo gain"),
    StressAxis("mount_error_deg", 0.0, 2.0, "randomised", "camera-mount error, RMS [deg]"),
    StressAxis("noise_scale", 0.5, 3.0, "randomised", "depth noise scale"),
    StressAxis("operator_speed_mps", 0.01, 0.09, "scan", "operator speed [m/s]"),
)}  # fmt: skip


@dataclass(frozen=True)
class StressSpec:
    """The stress run as asked (``stress.json``)."""

    axes: tuple[str, ...]
    levels: int
    episodes: int
    seed: int
    noise: str
    duration_s: float | None
    perception: str
    policies: tuple[str, ...]  # the policy specs, in order
    skipped: tuple[tuple[str, str], ...] = ()  # (shipped policy, why it does not run)


def shipped_policies() -> list[Path]:
    """Every ``.zip`` of the installed ``models/policies/``, by name."""
    import inspect_env.models as models

    return sorted((Path(models.__file__).parent / "policies").glob("*.zip"))


def default_policies(perception: str = "pipeline") -> tuple[list[str], list[tuple[str, str]]]:
    """The admittance law, the curvature controller and every shipped policy that loads and
    runs with ``perception``; and the shipped ones that do not, with why."""
    from inspect_env.training.policies import resolve_policy

    specs, skipped = ["admittance", "admittance-curvature"], []
    for path in shipped_policies():
        try:
            resolve_policy(path).episode_env(perception=perception)
        except InspectEnvError as exc:
            skipped.append((path.name, str(exc)))
            continue
        specs.append(str(path))
    return specs, skipped


def sweep_spec(
    spec: StressSpec,
    axis: StressAxis,
    policy: str,
    image: bool = False,
    policy_env: tuple[tuple[str, Any], ...] = (),
    depth_obs: str | None = None,
) -> S.SweepSpec:
    """The one-axis grid sweep of ``axis`` for ``policy`` on its env (``image``,
    ``policy_env``: ``ResolvedPolicy.episode_env``; ``depth_obs``: ``--depth-obs``)."""
    grid = f"{axis.param}={axis.low:g}:{axis.high:g}:{spec.levels}"
    return S.SweepSpec("grid", (grid,), 0, 0, axis.scenario, spec.episodes, spec.seed,
                       spec.noise, spec.duration_s, policy, spec.perception,
                       image=image, policy_env=policy_env, depth_obs=depth_obs)  # fmt: skip


def groups_of(spec: StressSpec, out: Path, depth_obs: str | None = None) -> list[S.SweepGroup]:
    """A sweep per policy and axis, into ``out/<policy>/<axis>/``, each on the env its policy
    runs on (``depth_obs``: ``--depth-obs``). The levels are planned (and every level's env
    and controller built, so a bad one is refused now) once per axis: they do not depend on
    the policy."""
    from inspect_env.evaluation.harness import _labels
    from inspect_env.training.policies import resolve_policy

    labels = _labels(list(spec.policies))
    envs = [resolve_policy(p).episode_env(False, depth_obs, spec.perception)
            for p in spec.policies]  # fmt: skip
    groups = []
    for name in spec.axes:
        axis = AXES[name]
        settings = S.plan(sweep_spec(spec, axis, "admittance"), with_nominal=False)
        for label, policy, env in zip(labels, spec.policies, envs, strict=True):
            folder = out / label / name
            group = sweep_spec(spec, axis, policy, *env, depth_obs)
            groups.append(S.SweepGroup(group, settings, folder))
    return groups


def rows_of(spec: StressSpec, groups: list[S.SweepGroup], results: list[Any]) -> list[dict]:
    """A row per policy, axis and level: success and convergence (``sweep.summary_rows``)."""
    from inspect_env.evaluation.harness import _labels

    label = dict(zip(spec.policies, _labels(list(spec.policies)), strict=True))
    out = []
    for group, (done, _) in zip(groups, results, strict=True):
        param = group.spec.params[0].partition("=")[0]
        for r in S.summary_rows(group.settings, done, group.spec):
            ok = r["success_rate"]
            out.append({
                "policy": label[group.spec.policy],
                "axis": param,
                "level": r[param],
                "episodes": r["episodes"],
                "successes": round(ok * r["episodes"]) if math.isfinite(ok) else 0,
                "success_rate": ok,
                "convergence_median_s": r["convergence_median_s"],
                "never_converged": r["never_converged"],
                "final_error_median_deg": r["final_error_median_deg"],
                "peak_speed_p90_mps": r["peak_speed_p90_mps"],
            })  # fmt: skip
    return out


def _cell(row: dict) -> str:
    conv = row["convergence_median_s"]
    never = row["never_converged"]
    if not math.isfinite(conv):
        conv_text = "never converged"
    else:
        conv_text = f"{conv:.2f} s" + (f" ({never} never)" if never else "")
    return f"{row['successes']}/{row['episodes']}, {conv_text}"


def tables(spec: StressSpec, rows: list[dict]) -> str:
    """A markdown table per axis: a row per level, a column per policy, each cell
    ``successes/episodes, median convergence``."""
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    parts = []
    for name in spec.axes:
        axis = AXES[name]
        mine = [r for r in rows if r["axis"] == name]
        levels = list(dict.fromkeys(r["level"] for r in mine))
        head = [axis.label, *policies]
        lines = [f"### {axis.label} ({axis.scenario})", "",
                 "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]  # fmt: skip
        for level in levels:
            cells = [axis.shown(level)]
            for policy in policies:
                match = [r for r in mine if r["policy"] == policy and r["level"] == level]
                cells.append(_cell(match[0]) if match else "-")
            lines.append("| " + " | ".join(cells) + " |")
        parts.append("\n".join(lines))
    return "\n\n".join(parts)


def write_csv(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def write_figures(out: Path, spec: StressSpec, rows: list[dict]) -> list[Path]:
    """``stress_<axis>.png`` per axis: success rate and median convergence time against the
    level, one line per policy (a level where nothing converged leaves a gap)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for name in spec.axes:
        axis = AXES[name]
        mine = [r for r in rows if r["axis"] == name]
        fig, (ax_ok, ax_conv) = plt.subplots(1, 2, figsize=(10.5, 4.0), dpi=90)
        for policy in dict.fromkeys(r["policy"] for r in mine):
            pr = [r for r in mine if r["policy"] == policy]
            x = [r["level"] * axis.display_scale for r in pr]
            ax_ok.plot(x, [100.0 * r["success_rate"] for r in pr], "o-", label=policy)
            ax_conv.plot(x, [r["convergence_median_s"] for r in pr], "o-", label=policy)
        ax_ok.set_ylabel("success [%]")
        ax_ok.set_ylim(-5, 105)
        ax_conv.set_ylabel("convergence time to 1 deg, median [s]")
        for ax in (ax_ok, ax_conv):
            ax.set_xlabel(axis.label)
            ax.grid(alpha=0.3)
        ax_ok.legend(fontsize=8, loc="lower left")
        fig.suptitle(f"{axis.scenario}, {spec.episodes} episodes per level (seeds from "
                     f"{spec.seed}), {spec.perception} perception", fontsize=10)  # fmt: skip
        path = out / f"stress_{name}.png"
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
    return paths


def write_report(out: Path, spec: StressSpec, rows: list[dict], figures: list[Path],
                 failures: list[str], provenance: dict) -> str:  # fmt: skip
    """``report.md``; returns its tables."""
    from inspect_env.core.provenance import summary_lines

    table = tables(spec, rows)
    lines = [
        "# Stress: where each policy breaks", "",
        f"One axis at a time, {spec.levels} levels, {spec.episodes} episodes per level on seeds "
        f"{spec.seed}-{spec.seed + spec.episodes - 1} (the same for every level and policy); "
        f"noise {spec.noise}, {spec.perception} perception. Each cell: successes / episodes, "
        "median convergence time to 1 deg over the episodes that converged (how many never did).",
        "",
        table, "",
    ]  # fmt: skip
    if spec.skipped:
        lines += ["Shipped policies not run:", ""]
        lines += [f"- `{name}`: {why}" for name, why in spec.skipped] + [""]
    lines += [f"![{p.stem}]({p.name})" for p in figures] + [""]
    if failures:
        lines += ["## Failed episodes (PARTIAL)", ""] + [f"- {f}" for f in failures] + [""]
    lines += [
        "## Provenance (the latest run; every run: provenance.json)",
        "",
        *summary_lines(provenance),
        "",
    ]
    (out / "report.md").write_text("\n".join(lines))
    return table


def spec_of(args: argparse.Namespace, argv: Sequence[str]) -> StressSpec:
    """The stress run of eval's parsed ``args``; ``ConfigError`` on what it cannot take."""
    from inspect_env.training.policies import resolve_policy

    axes = tuple(dict.fromkeys(args.stress or AXES))
    unknown = [a for a in axes if a not in AXES]
    if unknown:
        raise ConfigError(f"--stress: unknown axis {', '.join(unknown)}; valid: {', '.join(AXES)}")
    if args.stress_levels < 2 or args.stress_episodes < 1:
        raise ConfigError(f"--stress-levels must be >= 2 and --stress-episodes >= 1, got "
                          f"{args.stress_levels}, {args.stress_episodes}")  # fmt: skip
    given = {a.split("=", 1)[0] for a in argv if a.startswith("--")}
    clash = sorted(given & {"--scenario", "--episodes", "--image", "--part", "--overwrite"})
    if clash:
        raise ConfigError(f"--stress sets each axis's scenario and episodes and runs "
                          f"image-free but for a policy that reads the image; drop "
                          f"{', '.join(clash)} (--stress-episodes N sets the "
                          "episodes)")  # fmt: skip
    if getattr(args, "calibration", None) is not None:
        raise ConfigError(
            "--stress varies the servo and camera terms that --calibration fixes (a calibrated "
            "servo overrides the levels): drop --calibration"
        )
    if args.estimator != "raw" or args.raycast != "mujoco":
        raise ConfigError("--stress runs the default estimator and ray cast (drop --estimator, "
                          "--raycast)")  # fmt: skip
    check_duration(args.duration)
    if args.policy:
        policies = list(dict.fromkeys(args.policy))
        for p in policies:  # refuses a policy that cannot run (no image with the surrogate)
            resolve_policy(p).episode_env(False, args.depth_obs, args.perception)
        skipped: list[tuple[str, str]] = []
    else:
        policies, skipped = default_policies(args.perception)
    return StressSpec(axes, args.stress_levels, args.stress_episodes, args.seed, args.noise,
                      args.duration, args.perception, tuple(policies), tuple(skipped))  # fmt: skip


def open_run(out: Path, spec: StressSpec) -> None:
    """Create ``out`` for ``spec`` or reopen it for a resume; ``ConfigError`` if it holds
    another stress run."""
    meta = out / "stress.json"
    want = json.loads(json.dumps(asdict(spec)))
    if meta.is_file():
        if json.loads(meta.read_text()) != want:
            raise ConfigError(f"{out} holds a different stress run; give another --out, or the "
                              "same arguments to resume it")  # fmt: skip
        return
    from inspect_env.evaluation.report import prepare_out_dir

    if out.exists() and any(out.iterdir()):
        raise ConfigError(f"{out} is not empty and holds no stress run; give another --out")
    prepare_out_dir(out)
    meta.write_text(json.dumps(want, indent=2) + "\n")


def main(args: argparse.Namespace, argv: Sequence[str]) -> int:
    """``inspect-env eval --stress``: exit codes as ``inspect-env eval`` (an interrupted run
    keeps its episodes: the same command resumes it)."""
    import sys

    from inspect_env.core.provenance import Provenance
    from inspect_env.core.tasks import terminate_as_interrupt
    from inspect_env.evaluation.harness import EXIT_BAD_INPUT, EXIT_FAILED

    try:
        spec = spec_of(args, argv)
        out = args.out or Path("results") / time.strftime("stress-%Y%m%d-%H%M%S")
        groups = groups_of(spec, out, args.depth_obs)
        backend = P.make_backend(args.workers, args.ray, args.retries)
        open_run(out, spec)
    except InspectEnvError as exc:
        print(f"inspect-env eval: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"stress: {len(spec.axes)} axes x {spec.levels} levels x {spec.episodes} episodes for "
          f"{len(spec.policies)} policies into {out}", flush=True)  # fmt: skip
    for name, why in spec.skipped:
        print(f"stress: not run: {name}: {why}", file=sys.stderr)
    prov = Provenance(["inspect-env", "eval", *argv], gl=False)
    image = any(g.spec.image for g in groups)
    gl_seen: list[dict[str, str]] = []
    undo = terminate_as_interrupt()
    try:
        results = S.run_groups(groups, backend, gl_seen)
    except KeyboardInterrupt as exc:
        S.record_provenance(out, prov.as_dict(False, gl=P.gl_of_run(image, gl_seen)))
        return S.interrupted(exc, out)
    finally:
        undo()
        P.close_backend(backend)
    gl = P.gl_of_run(image, gl_seen)
    failures = [
        f"{g.out.relative_to(out)}: {line}"
        for g, (_, lines) in zip(groups, results, strict=True)
        for line in lines
    ]
    for group, (done, _) in zip(groups, results, strict=True):
        S.finish(group.out, group.spec, group.settings, done, plots=False)
    rows = rows_of(spec, groups, results)
    write_csv(out / "stress.csv", rows)
    figures = [] if args.no_plots else write_figures(out, spec, rows)
    complete = not failures
    S.record_provenance(out, prov.as_dict(complete, gl=gl))  # every run: a resume too
    table = write_report(out, spec, rows, figures, failures, prov.as_dict(complete, gl=gl))
    print(table)
    for line in failures:
        print(f"inspect-env eval: error: {line}", file=sys.stderr)
    print(f"results in {out}")
    return EXIT_FAILED if failures else 0
