"""The scanning benchmark's tables and figures, from ``inspect-env eval`` results.

Usage::

    python -m inspect_env.evaluation.scan_bench table POLICY=DIR [POLICY=DIR ...] [--out DIR]
    python -m inspect_env.evaluation.scan_bench trace [--policy P ...] [--seed S] [--out DIR]

The figures go to ``--out`` (default ``results/scan_bench/``); a figure already there is not
replaced unless ``--overwrite`` (so ``--out docs`` cannot silently replace the shipped ones:
regenerating those is a deliberate ``--out docs --overwrite``). Exit 2 with a message when
refused, before anything runs.

``table``: each ``DIR`` an ``inspect-env eval --out DIR`` folder of one policy (any of the scan
scenarios: ``scan``, ``scan-slow``, ``scan-fast``, ``scan-r<R>``); prints one markdown table
of the while-tracking metrics (``inspect_env.envs.metrics``) per scenario and policy, one per
surface kind, and writes ``error_vs_speed.png`` and ``error_vs_radius.png``.

``trace``: one ``scan`` episode per curved surface kind (the first seed from ``--seed`` on
that draws it) for each policy, recording the true normal, the observed estimate and the
optical axis; writes ``scan_trace.png``: their angles from the start's true normal, and the
error, along the scan.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from inspect_env.core.frames import rotvec_to_matrix  # noqa: E402
from inspect_env.scene.scenarios import (  # noqa: E402
    CURVED_KINDS,
    SWEEP_RADII_M,
    SWEEP_SPEEDS_MPS,
    get_scenario,
)

DPI = 110
COLUMNS = (
    ("success", "success"),
    ("tracking_error_deg", "mean err [deg]"),
    ("tracking_p95_error_deg", "p95 err [deg]"),
    ("within_1deg_share", "<= 1 deg"),
    ("within_2deg_share", "<= 2 deg"),
    ("standoff_error_mm", "standoff err [mm]"),
    ("operator_tracking_mps", "operator err [mm/s]"),
    ("follow_ratio", "follow ratio"),
    ("peak_linear_speed_mps", "peak speed [m/s]"),
)


def _load(folder: Path) -> dict[str, list[dict]]:
    """Episode records per scenario name in one eval folder."""
    out = {}
    for path in sorted(folder.glob("*/results.json")):
        data = json.loads(path.read_text())
        out[data["scenario"]] = data["episodes"]
    return out


def _cell(episodes: list[dict], key: str) -> str:
    if key == "success":
        return f"{sum(bool(e['success']) for e in episodes)}/{len(episodes)}"
    v = np.array([e.get(key, math.nan) for e in episodes], dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return "-"
    if key == "peak_linear_speed_mps":
        return f"{v.max():.3f}"
    if key == "operator_tracking_mps":
        return f"{1e3 * v.mean():.1f}"
    if key.startswith("within"):
        return f"{100 * v.mean():.0f} %"
    return f"{v.mean():.2f}"


def table(runs: dict[str, dict[str, list[dict]]], by_kind: bool) -> str:
    """Markdown table: one row per (scenario[, kind], policy); means over episodes (peak speed:
    the largest)."""
    head = ["scenario", *(["kind"] if by_kind else []), "policy", "n", *(c for _, c in COLUMNS)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    scenarios = sorted({s for r in runs.values() for s in r}, key=_scenario_order)
    for sc in scenarios:
        kinds = sorted({e["surface_kind"] for r in runs.values() for e in r.get(sc, [])})
        for kind in kinds if by_kind else [None]:
            for policy, r in runs.items():
                eps = [e for e in r.get(sc, []) if kind is None or e["surface_kind"] == kind]
                if not eps:
                    continue
                row = [sc, *([kind] if by_kind else []), policy, str(len(eps))]
                lines.append("| " + " | ".join(row + [_cell(eps, k) for k, _ in COLUMNS]) + " |")
    return "\n".join(lines)


def _scenario_order(name: str) -> tuple[int, float]:
    if name in SWEEP_SPEEDS_MPS:
        return 0, SWEEP_SPEEDS_MPS[name]
    return 1, float(name.removeprefix("scan-r")) if name.startswith("scan-r") else math.inf


def _mean(eps: list[dict], key: str = "tracking_error_deg") -> float:
    v = np.array([e.get(key, math.nan) for e in eps], dtype=float)
    return float(np.nanmean(v)) if np.any(np.isfinite(v)) else math.nan


def plot_speed(runs: dict[str, dict[str, list[dict]]], path: Path) -> Path:
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for policy, r in runs.items():
        names = [n for n in SWEEP_SPEEDS_MPS if n in r]
        names.sort(key=lambda n: SWEEP_SPEEDS_MPS[n])
        v = [SWEEP_SPEEDS_MPS[n] for n in names]
        axes[0].plot(v, [_mean(r[n]) for n in names], "o-", label=policy)
        axes[1].plot(v, [_mean(r[n], "within_2deg_share") for n in names], "o-", label=policy)
    axes[0].set(xlabel="operator speed [m/s]", ylabel="mean error while tracking [deg]")
    axes[1].set(xlabel="operator speed [m/s]", ylabel="share of time within 2 deg")
    axes[0].set_yscale("log")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle("scan: error against operator speed (curved surfaces, held-out seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def plot_radius(runs: dict[str, dict[str, list[dict]]], path: Path) -> Path:
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), sharey=True)
    kinds = ("cyl_convex", "cyl_concave", "sphere")
    for ax, kind in zip(axes, kinds, strict=True):
        for policy, r in runs.items():
            pts = []
            for radius in SWEEP_RADII_M:
                eps = [e for e in r.get(f"scan-r{radius:g}", []) if e["surface_kind"] == kind]
                if eps:
                    pts.append((radius, _mean(eps)))
            if pts:
                ax.plot(*zip(*pts, strict=True), "o-", label=policy)
        ax.set(xscale="log", yscale="log", xlabel="radius [m]", title=kind)
        ax.set_xticks(SWEEP_RADII_M, [f"{r:g}" for r in SWEEP_RADII_M])
        ax.minorticks_off()
        ax.grid(alpha=0.3, which="both")
    axes[0].set_ylabel("mean error while tracking [deg]")
    labelled = [ax for ax in axes if ax.get_legend_handles_labels()[0]]
    if labelled:
        labelled[0].legend()
    fig.suptitle("scan at 0.02 m/s: error against surface radius (standoff 0.3 m)")
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


# --- one traced episode per kind ---------------------------------------------------------------


def _traced_episode(policy: Any, env: Any, seed: int, n_steps: int) -> dict[str, np.ndarray]:
    """Base-frame true normal, estimated normal (NaN when invalid) and -optical axis per step."""
    obs, info = env.reset(seed=seed)
    policy.reset()
    rows = []
    for _ in range(n_steps):
        R = rotvec_to_matrix(np.asarray(info["T_base_cam_true"])[3:6])
        R_tcp = rotvec_to_matrix(np.asarray(obs["tcp_pose_base"], dtype=float)[3:6])
        est = R_tcp @ np.asarray(obs["normal_cam"], dtype=float)
        if obs["perception_valid"][0] < 0.5:
            est = np.full(3, np.nan)
        rows.append([info["t_s"], *(R @ info["n_true_cam"]), *est, *(-R[:, 2]), info["error_deg"]])
        obs, _, terminated, _, info = env.step(policy.act(obs))
        if terminated:
            break
    a = np.asarray(rows, dtype=float)
    return {"t": a[:, 0], "true": a[:, 1:4], "est": a[:, 4:7], "axis": a[:, 7:10], "err": a[:, 10]}


def _angle_from(v: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(v @ ref / np.linalg.norm(v, axis=1), -1.0, 1.0)))


def trace_plot(policies: list[str], seed: int, path: Path) -> Path:
    from inspect_env.envs.env import InspectSurfaceEnv
    from inspect_env.training.policies import resolve_policy

    sc = get_scenario("scan")
    env = InspectSurfaceEnv(**sc.env_kwargs("d405", include_depth=False))
    n_steps = sc.n_steps(env.cfg.ctrl_dt_s)
    seeds = {}
    s = seed
    while len(seeds) < len(CURVED_KINDS):
        env.reset(seed=s)
        seeds.setdefault(env.episode.surface.kind, s)
        s += 1
    fig, axes = plt.subplots(2, len(CURVED_KINDS), figsize=(16, 6.5), sharex=True)
    for col, kind in enumerate(CURVED_KINDS):
        for row, name in enumerate(policies):
            make = resolve_policy(name).make
            tr = _traced_episode(make(None, env.cfg.ctrl_dt_s), env, seeds[kind], n_steps)
            ref = tr["true"][0]
            ax = axes[row, col] if len(policies) > 1 else axes[0, col]
            ax.plot(tr["t"], _angle_from(tr["true"], ref), "k-", label="true normal")
            ax.plot(tr["t"], _angle_from(tr["est"], ref), ".", ms=2, label="estimated normal")
            ax.plot(tr["t"], _angle_from(tr["axis"], ref), "-", label="-optical axis")
            ax.plot(tr["t"], tr["err"], "r-", lw=1, label="error")
            ax.set_title(f"{kind} (seed {seeds[kind]}): {name}", fontsize=9)
            ax.grid(alpha=0.3)
    for ax in axes[:, 0]:
        ax.set_ylabel("angle from start normal [deg]")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    env.close()
    return path


DEFAULT_OUT = Path("results") / "scan_bench"
FIGURES = {"table": ("error_vs_speed.png", "error_vs_radius.png"), "trace": ("scan_trace.png",)}


def _claim_figures(out: Path, names: tuple[str, ...], overwrite: bool) -> None:
    """``ConfigError`` if a figure to be written already exists and ``overwrite`` is off."""
    from inspect_env.core.errors import ConfigError

    there = [name for name in names if (out / name).exists()]
    if there and not overwrite:
        verb = "exists" if len(there) == 1 else "exist"
        raise ConfigError(
            f"{', '.join(str(out / n) for n in there)} already {verb} (shipped figures, or an "
            "earlier run's); choose another --out, or add --overwrite to replace them"
        )
    out.mkdir(parents=True, exist_ok=True)


def main(argv: list[str] | None = None) -> int:
    from inspect_env.core.errors import InspectEnvError

    p = argparse.ArgumentParser(prog="scan_bench", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="what", required=True)
    t = sub.add_parser("table")
    t.add_argument("runs", nargs="+", metavar="POLICY=DIR")
    tr = sub.add_parser("trace")
    tr.add_argument("--policy", nargs="+", default=["admittance", "admittance-curvature"])
    tr.add_argument("--seed", type=int, default=40000)
    for q in (t, tr):
        q.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"default {DEFAULT_OUT}")
        q.add_argument("--overwrite", action="store_true", help="replace figures already there")
    args = p.parse_args(argv)
    try:
        _claim_figures(args.out, FIGURES[args.what], args.overwrite)
    except InspectEnvError as exc:
        print(f"scan_bench: error: {exc}", file=sys.stderr)
        return 2
    if args.what == "trace":
        print(trace_plot(args.policy, args.seed, args.out / "scan_trace.png"))
        return 0
    runs: dict[str, dict[str, list[dict]]] = {}
    for spec in args.runs:
        policy, _, folder = spec.partition("=")
        runs.setdefault(policy, {}).update(_load(Path(folder)))
    print(table(runs, by_kind=False), "\n")
    print(table(runs, by_kind=True), "\n")
    print(plot_speed(runs, args.out / "error_vs_speed.png"))
    print(plot_radius(runs, args.out / "error_vs_radius.png"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
