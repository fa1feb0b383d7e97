"""``inspect-env eval``: run policies over named scenarios and write metrics, CSVs, plots, report.

Usage::

    inspect-env eval [--scenario NAME ...] [--episodes N] [--seed BASE] [--noise ideal|d405]
                     [--policy admittance|PATH ...] [--out DIR [--overwrite]] [--image]
                     [--duration S] [--no-plots] [--workers N] [--ray [ADDRESS]] [--retries K]

Episode ``i`` of every scenario uses ``reset(seed=BASE + i)``; the policy is deterministic, so the
same command gives the same numbers, with any ``--workers`` or ``--ray``
(:mod:`inspect_env.evaluation.parallel`). The env is image-free by default (``include_depth=False``:
the depth is ray-cast over the perception ROI only, with the same noise model and the same
estimator, several times faster); ``--image`` renders the full depth frame instead (needed by
image policies, and chosen automatically for a saved model that observes ``depth``). Saved
models are loaded and checked by :mod:`inspect_env.training.policies`.

Output (``results/<timestamp>/`` unless ``--out``; a non-empty folder is refused unless
``--overwrite``, which replaces an earlier output folder whole): per scenario
``<scenario>/results.json`` and ``<scenario>/episodes/<seed>.csv``, both rewritten as each
episode ends (an interrupted run keeps every finished episode, valid), PNG plots, and
``report.md`` (it says whether the run is complete or partial); every results.json and report
carries the run's provenance (:mod:`inspect_env.core.provenance`). With ``--policy`` given more
than once, each policy runs the same seeds into ``<out>/<policy>/`` and ``<out>/comparison.md``
compares them (:mod:`inspect_env.evaluation.compare`). Bad input (unknown scenario, missing or
corrupt policy file, a seed out of range, output folder not writable or not empty) exits with
code 2 and a message before any episode runs or any folder is made. Every ``--workers`` runs
through the one runner, :func:`inspect_env.evaluation.parallel.run_eval` (1: in this process),
so the files and the handling of a failing episode never depend on it: an episode that raises
or whose worker dies is retried ``--retries`` times, then recorded by seed while the others go
on (exit 1, a PARTIAL report naming it, one line per distinct error on stderr). Ctrl-C exits
with 130 and SIGTERM with 143, both after writing the report of what finished (PARTIAL).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from inspect_env.controllers.admittance import scenario_controller
from inspect_env.controllers.policy import Policy
from inspect_env.controllers.reference_1dof import simulate_1dof
from inspect_env.core.cli_help import HelpFormatter
from inspect_env.core.errors import InspectEnvError
from inspect_env.core.provenance import Provenance
from inspect_env.core.tasks import Terminated, terminate_as_interrupt
from inspect_env.envs import metrics as M
from inspect_env.envs.calibration_file import resolve_calibration
from inspect_env.envs.cli_options import (
    add_depth_obs_argument,
    add_env_options,
    add_part_arguments,
    check_duration,
)
from inspect_env.envs.env import InspectSurfaceEnv
from inspect_env.envs.rollout import rollout
from inspect_env.evaluation import report as R
from inspect_env.scene.part_cli import check_parts, part_overrides, with_parts
from inspect_env.scene.scenarios import DEFAULT_SCENARIOS, SCENARIOS, Scenario, get_scenario
from inspect_env.sensing.raycast import RAYCAST_METHODS

EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED, EXIT_TERMINATED = 1, 2, 130, 143
# a part episode's reset info kept in its record: the part (path, sha256, units, scale), its
# pose in the world, the start draws refused by reason and (part-scan) the operator's speed
PART_INFO_KEYS = ("part", "T_world_part", "start_rejections", "operator_speed_mps")
SEED_MAX = 2**32 - 1  # numpy's SeedSequence takes 0 .. 2**32 - 1 through gymnasium


# --- one episode -------------------------------------------------------------------------------
def reference_comparison(trace: M.EpisodeTrace, scenario: Scenario, ctrl_dt_s: float) -> dict:
    """MuJoCo vs the 1-DOF reference from the same start error: RMS difference of the error
    [deg] over the run, the reference's convergence time [s] and the relative difference."""
    ref = simulate_1dof(
        math.radians(float(trace.error_deg[0])),
        scenario_controller(scenario),
        ctrl_dt_s,
        trace.t_s.size * ctrl_dt_s,
    )
    ref_deg = np.degrees(ref.theta_rad)
    tc_ref = M.convergence_time_s(ref.t_s, ref_deg)
    tc = M.convergence_time_s(trace.t_s - trace.t_s[0], trace.error_deg)
    return {
        "rms_vs_1dof_deg": M.rms_difference_deg(trace.error_deg, ref_deg),
        "convergence_time_1dof_s": tc_ref,
        "convergence_rel_diff_1dof": abs(tc - tc_ref) / tc_ref if tc_ref > 0 else math.nan,
    }


def episode_record(
    trace: M.EpisodeTrace,
    first_info: dict,
    seed: int,
    scenario: Scenario,
    ctrl_dt_s: float,
    reference: bool = True,
) -> dict[str, Any]:
    """The results.json entry of one episode (the issue's keys first, then extras); with
    ``reference`` (the paper's controller only) and a flat-plane scenario, the 1-DOF check."""
    m = M.episode_metrics(
        trace,
        ctrl_dt_s,
        scenario_controller(scenario).v_max_mps,
        scenario.judge,
        scenario.success_error_deg,
        scenario.min_follow_ratio,
    )
    rec: dict[str, Any] = {
        "seed": seed,
        "initial_error_deg": float(first_info["initial_error_deg"]),
    }
    rec.update(m)
    rec.update(
        {
            "termination_reason": trace.termination_reason,
            "surface_kind": first_info["surface_kind"],
            "n_samples": int(trace.t_s.size),
        }
    )
    rec.update({k: first_info[k] for k in PART_INFO_KEYS if k in first_info})
    if reference and scenario.reference_1dof:
        rec.update(reference_comparison(trace, scenario, ctrl_dt_s))
    return rec


def run_episode(
    env: InspectSurfaceEnv,
    policy: Policy,
    scenario: Scenario,
    seed: int,
    n_steps: int,
    reference: bool = True,
) -> tuple[dict[str, Any], M.EpisodeTrace]:
    """One episode (``reset(seed=seed)``, at most ``n_steps`` steps): its results.json record
    and its trace. The serial loop below and the parallel workers
    (:mod:`inspect_env.evaluation.parallel`) both call this."""
    trace, info0 = rollout(env, policy, seed, n_steps)
    record = episode_record(trace, info0, seed, scenario, env.cfg.ctrl_dt_s, reference)
    if scenario.coverage_incidence_deg is not None and "part" in info0:
        from inspect_env.evaluation.part_coverage import episode_coverage

        record.update(episode_coverage(trace, info0, env.intrinsics, env.cfg.ctrl_dt_s,
                                       scenario.coverage_incidence_deg))  # fmt: skip
    return record, trace


# --- CLI ---------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="inspect-env eval",
        description="Evaluate one or more policies over named scenarios, on the same seeds.",
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--scenario",
        nargs="+",
        metavar="NAME",
        default=list(DEFAULT_SCENARIOS),
        help=f"scenarios to run (default: {' '.join(DEFAULT_SCENARIOS)}); "
        f"valid: {', '.join(SCENARIOS)}",
    )
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        metavar="N",
        help="episodes per scenario (default: the scenario's: paper-* 3, human-30 10, "
        "randomised 50, scan 30)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        metavar="BASE",
        help=f"episode i uses seed BASE + i (default 0; BASE + i in 0..{SEED_MAX})",
    )
    add_env_options(p, "noise")
    p.add_argument(
        "--policy",
        action="append",
        default=None,
        metavar="NAME|PATH.zip|module:attr",
        help="a named policy: admittance (the paper's law, default), admittance-curvature (the "
        "curvature feed-forward for scanning), admittance-curvature-track (it with the tracking "
        "gain, docs/scanning.md), admittance-rangecal (experimental range "
        "calibration); a stable-baselines3 .zip (loading one "
        "runs pickled code: only files you trust) or any Policy object as module:attr. Give it "
        "more than once to evaluate several policies on the same seeds: each gets a subfolder "
        "<out>/<policy>/, and <out>/comparison.md compares them (as inspect-env compare does)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="output folder (default results/<timestamp>/); a non-empty one is refused "
        "unless --overwrite",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace a non-empty --out whole (only an earlier inspect-env output folder)",
    )
    p.add_argument(
        "--image",
        action="store_true",
        help="render the full depth image (slower; default: image-free ray-cast ROI)",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="episode length [s] (default: the scenario's, 15 s; scan 20 s)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    add_env_options(p, "estimator", "perception_model", "calibration")
    p.add_argument(
        "--raycast",
        choices=RAYCAST_METHODS,
        default="mujoco",
        help="the image-free ROI ray cast: mj_multiRay (default) or the analytic one "
        "(inspect_env.sensing.analytic_ray; faster on height fields, figures change slightly)",
    )
    add_depth_obs_argument(p)
    add_part_arguments(p)
    add_scale_out_arguments(p)
    add_stress_arguments(p)
    return p


def add_stress_arguments(p: argparse.ArgumentParser) -> None:
    """``--stress [AXIS ...]``, ``--stress-levels``, ``--stress-episodes``
    (:mod:`inspect_env.evaluation.stress`)."""
    from inspect_env.evaluation.stress import AXES, EPISODES_DEFAULT, LEVELS_DEFAULT

    p.add_argument(
        "--stress",
        nargs="*",
        default=None,
        metavar="AXIS",
        help="one-axis sweeps of the sim-to-real gaps for every policy (default: the admittance "
        "law, admittance-curvature and every models/policies/*.zip that loads), same seeds per "
        f"level; axes (default all): {', '.join(AXES)}; out: report.md with a table per axis, "
        "stress_<axis>.png, stress.csv",
    )
    p.add_argument(
        "--stress-levels",
        type=int,
        default=LEVELS_DEFAULT,
        metavar="N",
        help="levels per axis, from its low to its high end (default %(default)s)",
    )
    p.add_argument(
        "--stress-episodes",
        type=int,
        default=EPISODES_DEFAULT,
        metavar="N",
        help="episodes per level (default %(default)s)",
    )


def policy_label(spec: str) -> str:
    """A folder name for a policy spec: the name, a model file's stem, ``module-attr``."""
    if spec.endswith(".zip"):
        return Path(spec).stem
    return "".join(c if c.isalnum() or c in "-_." else "-" for c in spec)


def _labels(specs: list[str]) -> list[str]:
    labels: list[str] = []
    for spec in specs:
        label, k = policy_label(spec), 2
        while label in labels:  # two models with the same file name
            label, k = f"{policy_label(spec)}-{k}", k + 1
        labels.append(label)
    return labels


def add_scale_out_arguments(p: argparse.ArgumentParser) -> None:
    """``--workers``, ``--ray``, ``--retries`` (shared with ``inspect-env sweep``)."""
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="local worker processes (default: all cores; 1: in this process); results are "
        "identical for every N (with --ray: the CPUs of a local instance, else unused)",
    )
    p.add_argument(
        "--ray",
        nargs="?",
        const="",
        default=None,
        metavar="ADDRESS",
        help="run the episodes as Ray tasks on the cluster at ADDRESS (auto, HOST:PORT, "
        "ray://HOST:PORT, or local for a private instance; no value: $RAY_ADDRESS or auto); "
        "needs pip install 'inspect-env[ray]'",
    )
    p.add_argument(
        "--retries",
        type=int,
        default=2,
        metavar="K",
        help="re-run an episode whose worker died or that raised, up to K times (default 2), "
        "then report its seed and error",
    )


def _validate(args: argparse.Namespace) -> tuple[list[Scenario], dict[str, Any], Path]:
    """Everything that can fail on bad input, before any episode runs (and before the output
    folder is touched). Saved models are loaded and checked against the env layout here
    (``inspect_env.training.policies.load_model``). Returns the scenarios, the policies by
    folder label, and the output folder."""
    scenarios = [get_scenario(name) for name in dict.fromkeys(args.scenario)]
    check_parts(args, scenarios)
    scenarios = with_parts(scenarios, args)
    if args.episodes is not None and args.episodes < 1:
        raise InspectEnvError(f"--episodes must be >= 1, got {args.episodes}")
    check_duration(args.duration)
    last = args.seed + max(args.episodes or sc.default_episodes for sc in scenarios) - 1
    if args.seed < 0 or last > SEED_MAX:
        raise InspectEnvError(
            f"--seed must lie in 0..{SEED_MAX} for every episode (BASE + i), got {args.seed}"
        )
    from inspect_env.training.policies import resolve_policy

    args.calibration = resolve_calibration(args.calibration)  # absolute, for every worker
    specs = list(dict.fromkeys(args.policy or ["admittance"]))
    labels = _labels(specs)
    policies = {label: resolve_policy(spec) for label, spec in zip(labels, specs, strict=True)}
    for policy in policies.values():
        policy.episode_env(args.image, args.depth_obs, args.perception)  # refuses what it cannot
    out = args.out or Path("results") / time.strftime("%Y%m%d-%H%M%S")
    R.claim_out_dir(out, args.overwrite)
    return scenarios, policies, R.prepare_out_dir(out)


def raycast_override(args: argparse.Namespace) -> tuple[tuple[str, Any], ...]:
    """The env override of ``--raycast``: none for the default, so default jobs stay as they
    were (and so do their results)."""
    return () if args.raycast == "mujoco" else (("raycast_method", args.raycast),)


def calibration_override(args: argparse.Namespace) -> tuple[tuple[str, Any], ...]:
    """The env override of ``--calibration FILE`` (checked and made absolute by
    ``_validate``): none without one, so default jobs stay as they were."""
    return () if args.calibration is None else (("calibration", args.calibration),)


def episode_jobs(
    policy: Any, scenarios: list[Scenario], args: argparse.Namespace, image: bool
) -> list[tuple[Any, int]]:
    """``(EpisodeJob, episodes)`` per scenario for ``policy``: the run options and the env
    overrides of the flags (``--raycast``, ``--calibration``, the part flags) over the env
    options the policy records with ``--depth-obs`` over them (a pixels policy's depth
    observation: ``ResolvedPolicy.episode_env``, as every command builds it)."""
    from inspect_env.evaluation import parallel

    _, own = policy.episode_env(image, getattr(args, "depth_obs", None))
    flags = (*own, *raycast_override(args), *calibration_override(args))
    return [
        (
            parallel.EpisodeJob(
                sc.name,
                policy=policy.spec,
                noise=args.noise,
                image=image,
                duration_s=args.duration,
                estimator=args.estimator,
                perception_model=args.perception,
                env=tuple(sorted(dict((*flags, *part_overrides(args, sc))).items())),
                reference=policy.spec == "admittance",
            ),
            args.episodes or sc.default_episodes,
        )
        for sc in scenarios
    ]


def run_policy(
    policy: Any,
    scenarios: list[Scenario],
    out: Path,
    args: argparse.Namespace,
    backend: Any,
    prov: Provenance | None = None,
) -> int:
    """Every scenario for one resolved ``policy`` into ``out`` on ``backend`` (this process,
    the pool or Ray: :func:`inspect_env.evaluation.parallel.run_eval`, the one runner):
    results, plots, report.md. Returns the exit code (0, or 1 if an episode failed: the report
    says PARTIAL and lists it). Ctrl-C / SIGTERM: the report of what finished is written (it
    says partial), then the interrupt propagates."""
    from inspect_env.evaluation import parallel

    image, _ = policy.episode_env(args.image)
    jobs = episode_jobs(policy, scenarios, args, image)
    depth_obs = dict(jobs[0][0].env).get("depth_obs_source", "render") if jobs else "render"
    header = R.run_header(R.policy_name(policy.details), args.noise, image, out, depth_obs)
    print(
        f"{header}, estimator {args.estimator}, perception {args.perception}, on "
        f"{backend.describe()}",
        flush=True,
    )
    names = [sc.name for sc in scenarios]
    try:
        outcome = parallel.run_eval(jobs, args.seed, out, policy.details, backend, prov)
    except InspectEnvError:  # outside any episode (a scenario's env, the Ray cluster): partial
        R.finish(out, names, names, None if prov is None else prov.as_dict(complete=False))
        raise
    if outcome.interrupted is not None:
        R.finish(out, names, names, outcome.provenance)
        raise outcome.interrupted
    for line in outcome.failures:
        print(f"inspect-env eval: error: {line}", file=sys.stderr)
    if not args.no_plots and outcome.done:
        from inspect_env.evaluation import plots

        plots.write_all(out, {n: outcome.done[n] for n in names if n in outcome.done})
    R.finish(out, names, names, outcome.provenance)
    return EXIT_FAILED if outcome.failures else 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``inspect-env eval``; the exit code: 0, 1 an episode failed, 2 bad input
    (nothing ran, no folder made), 130 Ctrl-C and 143 SIGTERM (finished episodes kept, reports
    say partial)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse has printed its message
        return int(exc.code or 0)
    from inspect_env.evaluation import parallel

    if args.stress is not None:
        from inspect_env.evaluation import stress

        return stress.main(args, argv)
    try:
        backend = parallel.make_backend(args.workers, args.ray, args.retries)
        scenarios, policies, out = _validate(args)
    except InspectEnvError as exc:
        print(f"inspect-env eval: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    # the GL is recorded from the processes that render (parallel.gl_of_run), not probed here
    prov = Provenance(["inspect-env", "eval", *argv], gl=False)
    several = len(policies) > 1
    code = 0
    undo = terminate_as_interrupt()
    try:
        for label, policy in policies.items():
            folder = out / label if several else out
            code = max(code, run_policy(policy, scenarios, folder, args, backend, prov))
    except KeyboardInterrupt as exc:
        why = "terminated (SIGTERM)" if isinstance(exc, Terminated) else "interrupted"
        print(f"\n{why}: the finished episodes are in {out}", file=sys.stderr)
        code = EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED
    except InspectEnvError as exc:
        print(f"inspect-env eval: error: {exc}", file=sys.stderr)
        code = EXIT_FAILED
    finally:
        undo()
        parallel.close_backend(backend)
    if several:
        from inspect_env.evaluation import compare

        runs = {label: out / label for label in policies if (out / label).is_dir()}
        compare.write_comparison(runs, out, plots=not args.no_plots)
    return code


if __name__ == "__main__":
    raise SystemExit(main())
