"""``inspect-env compare``: finished eval runs side by side, with paired differences.

A *run* is a folder of ``<scenario>/results.json`` (what one ``inspect-env eval`` writes for one
policy); a folder of runs (``inspect-env eval --policy A --policy B`` writes one subfolder per
policy) counts as each of its runs. The first run is the baseline. Per scenario that two runs
share: each run's harness metrics, and for every other run the paired difference against the
baseline on the seeds both ran (the same seed is the same scene, start and noise draw):

    d_i = x_run(seed_i) - x_base(seed_i),   mean(d) and its 95 % bootstrap interval

for the convergence time [s] (seeds where both converged; the count that did not is shown) and
the final error [deg] (tracking error for the scan scenario). The interval resamples the seeds
(``N_BOOT`` resamples, fixed RNG seed, percentile method), so the same runs give the same text;
the relative change is ``mean(d) / mean(x_base)`` over the same seeds with the interval scaled
alike. Fewer than ``MIN_PAIRS`` shared seeds give no interval. Runs of a scenario judged by
different success rules (a scan run from before the following condition, judge version 1, beside
a version 2 one) are named in its section, with each run's rule.

Output (``--out``, default ``results/compare-<timestamp>/``): ``comparison.md`` (also printed)
and, per shared scenario, ``<scenario>_compare.png``: the median error against time of each run
with its 10-90 % band (from the episode CSVs) and each seed's convergence time joined across runs.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from inspect_env.core.cli_help import HelpFormatter
from inspect_env.core.errors import ConfigError, InspectEnvError
from inspect_env.evaluation import report as R

N_BOOT = 10_000
MIN_PAIRS = 3
FEW_PAIRS = 10  # below this a percentile bootstrap interval covers less than it says
BOOT_SEED = 0
DPI = 110


# --- finding and reading runs ------------------------------------------------------------------
def _is_run(path: Path) -> bool:
    return any(path.glob("*/results.json"))


def expand_runs(paths: Sequence[Path]) -> dict[str, Path]:
    """Label -> run folder for ``paths`` (a run, or a folder of runs); ``ConfigError`` for a
    path that is neither. Labels are the policy names where those are unique, else folders."""
    found: list[Path] = []
    for path in paths:
        path = Path(path)
        if not path.is_dir():
            raise ConfigError(f"{path} is not a folder (expected an inspect-env eval output)")
        if _is_run(path):
            found.append(path)
            continue
        subs = sorted(p for p in path.iterdir() if p.is_dir() and _is_run(p))
        if not subs:
            raise ConfigError(
                f"{path} holds no <scenario>/results.json, directly or one folder down "
                "(expected an inspect-env eval output)"
            )
        found.extend(subs)
    found = list(dict.fromkeys(p.resolve() for p in found))
    names = [_policy_label(p) for p in found]
    if len(set(names)) < len(names):  # same policy, other settings: the folders tell them apart
        names = [str(p.name) for p in found]
    if len(set(names)) < len(names):
        names = [f"{k + 1}:{p.name}" for k, p in enumerate(found)]
    return dict(zip(names, found, strict=True))


def _policy_label(run: Path) -> str:
    first = next(iter(sorted(run.glob("*/results.json"))))
    policy = json.loads(first.read_text()).get("policy")
    if isinstance(policy, dict):
        return Path(str(policy.get("path", run.name))).stem
    return str(policy)


def load_run(run: Path) -> dict[str, dict]:
    """Scenario name -> results.json contents of one run folder."""
    out = {}
    for path in sorted(run.glob("*/results.json")):
        try:
            out[path.parent.name] = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise ConfigError(f"{path} is not readable JSON: {exc}") from None
    return out


# --- statistics --------------------------------------------------------------------------------
def paired_difference(
    base: dict[int, float], other: dict[int, float], n_boot: int = N_BOOT
) -> dict[str, Any]:
    """Paired difference ``other - base`` on the seeds both have a finite value for:
    ``n`` pairs, ``n_dropped`` seeds shared but not finite in both, ``mean``, ``ci`` (95 %
    bootstrap of the mean, None under ``MIN_PAIRS``), ``rel`` and ``rel_ci`` (over the base
    mean of the same seeds)."""
    shared = sorted(set(base) & set(other))
    pairs = [
        (base[s], other[s]) for s in shared if math.isfinite(base[s]) and math.isfinite(other[s])
    ]
    res: dict[str, Any] = {"n": len(pairs), "n_dropped": len(shared) - len(pairs)}
    if not pairs:
        return {**res, "mean": math.nan, "ci": None, "rel": math.nan, "rel_ci": None}
    a, b = np.array(pairs).T
    d = b - a
    mean, base_mean = float(d.mean()), float(a.mean())
    res.update(mean=mean, rel=mean / base_mean if base_mean else math.nan, ci=None, rel_ci=None)
    if d.size >= MIN_PAIRS:
        rng = np.random.default_rng(BOOT_SEED)
        idx = rng.integers(0, d.size, (n_boot, d.size))
        lo, hi = np.percentile(d[idx].mean(axis=1), [2.5, 97.5])
        res["ci"] = (float(lo), float(hi))
        if base_mean:
            res["rel_ci"] = (float(lo) / base_mean, float(hi) / base_mean)
    return res


def _by_seed(results: dict, key: str) -> dict[int, float]:
    return {int(e["seed"]): R.num(e.get(key)) for e in results["episodes"]}


def _error_key(results: dict) -> str:
    return "tracking_error_deg" if results.get("judge") == "tracking" else "final_error_deg"


# --- the text ----------------------------------------------------------------------------------
def _fmt_diff(p: dict[str, Any], unit: str, spec: str) -> str:
    if p["n"] == 0:
        return "no shared seeds with a value"
    text = f"{p['mean']:+{spec}} {unit}"
    if p["ci"] is not None:
        text += f" [{p['ci'][0]:+{spec}}, {p['ci'][1]:+{spec}}]"
    if math.isfinite(p["rel"]):
        text += f" ({p['rel']:+.0%}"
        text += f" [{p['rel_ci'][0]:+.0%}, {p['rel_ci'][1]:+.0%}])" if p["rel_ci"] else ")"
    dropped = f", {p['n_dropped']} dropped" if p["n_dropped"] else ""
    return f"{text}, n = {p['n']}{dropped}"


def _metrics_row(label: str, r: dict) -> str:
    s, key = r["summary"], _error_key(r)
    conv = s.get("convergence_time_s", {})
    never = f" ({conv.get('n_missing')} never)" if conv.get("n_missing") else ""
    seeds = [e["seed"] for e in r["episodes"]]
    span = f"{min(seeds)}-{max(seeds)}" if seeds else "-"
    return (
        f"| {label} | {span} | {sum(bool(e['success']) for e in r['episodes'])}/"
        f"{len(r['episodes'])} | {R.fmt(R._s(s, key, 'mean'))} / "
        f"{R.fmt(R._s(s, key, 'median'))} | "
        f"{R.fmt(R._s(s, 'convergence_time_s', 'median'))} / "
        f"{R.fmt(R._s(s, 'convergence_time_s', 'p90'))}{never} | "
        f"{R.fmt(_peak(r), '.3f')} |"
    )


def _peak(r: dict) -> float:
    speeds = [R.num(e.get("peak_linear_speed_mps")) for e in r["episodes"]]
    return max((v for v in speeds if math.isfinite(v)), default=math.nan)


def scenario_section(name: str, runs: dict[str, dict[str, dict]]) -> list[str]:
    """The table and paired differences of scenario ``name`` across ``runs`` (label -> run)."""
    have = {label: run[name] for label, run in runs.items() if name in run}
    first = next(iter(have.values()))
    err = "tracking error" if _error_key(first) == "tracking_error_deg" else "final error"
    lines = [
        f"## {name}",
        "",
        f"| run | seeds | success | {err} mean / median [deg] | convergence median / p90 [s] "
        "| peak speed max [m/s] |",
        "|---|---|---|---|---|---|",
        *(_metrics_row(label, r) for label, r in have.items()),
        "",
    ]
    rules = {label: r.get("success_rule") for label, r in have.items()}
    if len(set(rules.values())) > 1:  # e.g. a scan run from before the following condition
        judged = ", ".join(
            f"{label} version {r.get('judge_version', 1)} ({rules[label]})"
            for label, r in have.items()
        )
        lines += [f"- Judged by different success rules, so the success counts differ in "
                  f"meaning: {judged}.", ""]  # fmt: skip
    labels = list(have)
    base = have[labels[0]]
    for label in labels[1:]:
        other = have[label]
        tc = paired_difference(
            _by_seed(base, "convergence_time_s"), _by_seed(other, "convergence_time_s")
        )
        fe = paired_difference(_by_seed(base, _error_key(base)), _by_seed(other, _error_key(base)))
        lines += [
            f"- {label} - {labels[0]}, paired on shared seeds, mean [95 % bootstrap interval]:",
            f"  - convergence time: {_fmt_diff(tc, 's', '.2f')}",
            f"  - {err}: {_fmt_diff(fe, 'deg', '.3f')}",
        ]
        if min(tc["n"], fe["n"]) < FEW_PAIRS:
            lines.append(
                f"  - few seeds (< {FEW_PAIRS}): the bootstrap interval is optimistic; run more "
                "episodes before quoting it."
            )
    return lines


def _image(env: dict) -> str:
    if not env["image"]:
        return "image-free"
    return "image (depth image ray-cast)" if R.ray_cast_image(env) else "image"


def _setting(r: dict) -> str:
    e, m = r["env"], r["env"]["error_model"]
    return (
        f"noise {m['depth_noise']}, {_image(e)}, "
        f"estimator {m['estimator']}, perception {m['perception_model']}"
        f", {R.fmt(R.num(r.get('duration_s')), '.1f')} s episodes"
    )


def build_comparison(runs: dict[str, dict[str, dict]], folders: dict[str, Path]) -> str:
    """comparison.md for ``runs`` (label -> scenario -> results.json), baseline first."""
    lines = ["# inspect-env comparison", ""]
    for label, run in runs.items():
        first = next(iter(run.values()), None)
        name = (first or {}).get("policy_name") or R.policy_name((first or {}).get("policy"))
        commit = ((first or {}).get("provenance") or {}).get("code", {}).get("commit") or "unknown"
        partial = "" if all(r.get("complete") for r in run.values()) else "; **PARTIAL**"
        setting = _setting(first) if first else "no results"
        lines.append(
            f"- **{label}**: {name} ({folders[label]}; {setting}; commit {commit[:12]}{partial})"
        )
    base = next(iter(runs))
    lines += ["", f"Baseline: {base}. Differences are run - baseline on the same seeds.", ""]
    names = [n for n in dict.fromkeys(n for run in runs.values() for n in run)]
    shared = [n for n in names if sum(n in run for run in runs.values()) >= 2]
    for name in shared:
        lines += [*scenario_section(name, runs), ""]
    if only := [n for n in names if n not in shared]:
        lines.append(f"In one run only, not compared: {', '.join(only)}.")
    if not shared:
        lines.append("No scenario is in two runs: nothing to compare.")
    return "\n".join(lines).rstrip() + "\n"


# --- the plots ---------------------------------------------------------------------------------
def _error_series(folder: Path, seeds: list[int]) -> list[tuple[np.ndarray, np.ndarray]]:
    series = []
    for seed in seeds:
        path = folder / "episodes" / f"{seed}.csv"
        if not path.is_file():
            continue
        with path.open() as f:
            rows = list(csv.DictReader(f))
        t = np.array([float(r["t_s"]) for r in rows])
        e = np.array([float(r["error_deg"]) if r["error_deg"] else math.nan for r in rows])
        series.append((t, e))
    return series


def _band(series: list[tuple[np.ndarray, np.ndarray]]):
    n = min(t.size for t, _ in series)
    t = series[0][0][:n]
    e = np.vstack([s[1][:n] for s in series])
    return t, np.nanpercentile(e, [10, 50, 90], axis=0)


def plot_scenario(name: str, runs: dict[str, Path], data: dict[str, dict], path: Path) -> Path:
    """``<scenario>_compare.png``: error median and 10-90 % band per run; convergence per seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4), layout="constrained")
    tc_by_run = {}
    for k, (label, r) in enumerate(data.items()):
        seeds = [int(e["seed"]) for e in r["episodes"]]
        series = _error_series(runs[label] / name, seeds)
        if series:
            t, (lo, mid, hi) = _band(series)
            ax0.plot(t, mid, color=f"C{k}", label=f"{label} (median of {len(series)})")
            ax0.fill_between(t, lo, hi, color=f"C{k}", alpha=0.2, linewidth=0)
        tc_by_run[label] = _by_seed(r, "convergence_time_s")
    ax0.set(xlabel="time [s]", ylabel="orientation error [deg]", title=name)
    ax0.legend(fontsize=8)
    labels = list(tc_by_run)
    seeds = sorted(set().union(*tc_by_run.values()))
    for seed in seeds:
        y = [tc_by_run[lab].get(seed, math.nan) for lab in labels]
        ax1.plot(range(len(labels)), y, "o-", color="0.5", alpha=0.5, markersize=3)
    ax1.set_xticks(range(len(labels)), labels)
    ax1.set_xlim(-0.5, len(labels) - 0.5)
    ax1.set(ylabel="convergence time [s] (one line per seed)")
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def write_comparison(folders: dict[str, Path], out: Path, plots: bool = True) -> str:
    """Read the runs in ``folders`` (label -> run folder), write comparison.md and the plots
    into ``out``, print and return the text."""
    runs = {label: load_run(folder) for label, folder in folders.items()}
    text = build_comparison(runs, folders)
    out.mkdir(parents=True, exist_ok=True)
    (out / "comparison.md").write_text(text)
    if plots:
        for name in dict.fromkeys(n for run in runs.values() for n in run):
            data = {label: run[name] for label, run in runs.items() if name in run}
            if len(data) >= 2:
                plot_scenario(name, folders, data, out / f"{name}_compare.png")
    print(text, flush=True)
    return text


# --- CLI ---------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="inspect-env compare",
        description="Compare finished inspect-env eval runs: per scenario the metrics of each "
        "and the paired difference against the first run on shared seeds, with a 95 % "
        "bootstrap interval; overlaid plots.",
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "runs",
        nargs="+",
        type=Path,
        metavar="RUN_DIR",
        help="eval output folders (a folder of <scenario>/results.json, or one holding "
        "such folders, as eval --policy A --policy B writes); the first is the baseline",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="output folder (default results/compare-<timestamp>/); a non-empty one is "
        "refused unless --overwrite",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace a non-empty --out whole (only an earlier inspect-env output folder)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    return p


def _check_overlap(runs: dict[str, dict[str, dict]]) -> None:
    """``ConfigError`` naming each run's scenarios when no scenario is in two of them."""
    names = dict.fromkeys(n for run in runs.values() for n in run)
    if not any(sum(n in run for run in runs.values()) >= 2 for n in names):
        each = "; ".join(f"{label}: {', '.join(run) or 'none'}" for label, run in runs.items())
        raise ConfigError(f"no scenario is in two of the runs ({each}): nothing to compare")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``inspect-env compare``: 0, or 2 on bad input, including runs with no
    scenario in common (nothing written)."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    try:
        folders = expand_runs(args.runs)
        if len(folders) < 2:
            raise ConfigError(f"need at least two runs to compare, found {len(folders)}")
        _check_overlap({label: load_run(folder) for label, folder in folders.items()})
        out = args.out or Path("results") / time.strftime("compare-%Y%m%d-%H%M%S")
        target = out.resolve()
        if any(target == f or target in f.parents for f in folders.values()):
            raise ConfigError(f"--out {out} holds one of the runs; choose another folder")
        R.claim_out_dir(out, args.overwrite)
        R.prepare_out_dir(out)
    except InspectEnvError as exc:
        print(f"inspect-env compare: error: {exc}", file=sys.stderr)
        return 2
    write_comparison(folders, out, plots=not args.no_plots)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
