"""Learning curves over training seeds: ``eval.csv`` of several runs -> one CSV and one PNG.

Each run folder holds the ``eval.csv`` of :class:`inspect_env.training.callbacks.Harness` (one row
per evaluation: env steps, wall time [s], the harness metrics on the selection seeds). The curves
are the mean and the min-max spread over the runs of the success rate and the median
convergence time [s] (an evaluation in which some episode never converged counts as the
episode length, ``never_s``), against env steps and against wall time (the runs' mean wall
time at each evaluation, which includes the evaluations themselves).

``python -m inspect_env.training.curves RUN_DIR [RUN_DIR ...] --out PREFIX`` writes ``PREFIX.csv``
and ``PREFIX.png`` (``inspect-env train --config`` calls it for its seeds).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

METRICS = (("success_rate", "success rate (selection seeds)"),
           ("median_convergence_s", "median convergence time [s]"))  # fmt: skip


def read_runs(runs: list[Path], never_s: float) -> dict[str, np.ndarray]:
    """Rows common to all runs (the shortest run's evaluations), stacked: shape (runs, evals)."""
    tables = [np.atleast_1d(np.genfromtxt(Path(r) / "eval.csv", delimiter=",", names=True))
              for r in runs]  # fmt: skip
    n = min(t.size for t in tables)
    out = {k: np.stack([t[k][:n] for t in tables]) for k in ("timesteps", "wall_s")}
    for key, _ in METRICS:
        v = np.stack([t[key][:n] for t in tables]).astype(float)
        out[key] = np.where(np.isfinite(v), v, never_s) if key.endswith("_s") else v
    return out


def write_curves(
    runs: list[Path],
    prefix: Path,
    title: str = "",
    never_s: float = 15.0,
    baseline: dict[str, float] | None = None,
) -> Path:
    """``prefix.csv`` (mean, min, max per metric per evaluation) and ``prefix.png``;
    ``baseline``: the admittance law's metrics on the same seeds, drawn dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = read_runs(runs, never_s)
    steps, wall = d["timesteps"].mean(axis=0), d["wall_s"].mean(axis=0)
    cols = {"timesteps": steps, "wall_s_mean": wall}
    for key, _ in METRICS:
        cols |= {f"{key}_mean": d[key].mean(0), f"{key}_min": d[key].min(0),
                 f"{key}_max": d[key].max(0)}  # fmt: skip
    prefix.parent.mkdir(parents=True, exist_ok=True)
    csv = prefix.with_suffix(".csv")
    lines = [",".join(cols)] + [",".join(f"{c[i]:.6g}" for c in cols.values())
                                for i in range(steps.size)]  # fmt: skip
    csv.write_text(
        f"# {len(runs)} runs: {', '.join(str(r) for r in runs)}\n" + "\n".join(lines) + "\n"
    )
    fig = curves_figure(d, title, baseline)
    png = prefix.with_suffix(".png")
    fig.savefig(png, dpi=80)
    plt.close(fig)
    return png


def curves_figure(d: dict[str, np.ndarray], title: str = "", baseline: dict | None = None) -> Any:
    """The 2 x 2 figure of :func:`read_runs`' table ``d``: the mean over the runs with their
    min-max band, or, for a single run, that run's curve alone (no mean, no band, to claim)."""
    import matplotlib.pyplot as plt

    n_runs = d["timesteps"].shape[0]
    steps, wall = d["timesteps"].mean(axis=0), d["wall_s"].mean(axis=0)
    fig, ax = plt.subplots(2, 2, figsize=(10, 6), layout="constrained")
    for row, (key, label) in enumerate(METRICS):
        for col, (x, xlabel) in enumerate(((steps, "env steps"), (wall / 60, "wall time [min]"))):
            a = ax[row, col]
            if n_runs > 1:
                a.plot(x, d[key].mean(0), "o-", label=f"mean of {n_runs} seeds")
                a.fill_between(x, d[key].min(0), d[key].max(0), alpha=0.25, label="min-max")
            else:
                a.plot(x, d[key][0], "o-", label="1 seed (no spread to show)")
            a.set(xlabel=xlabel, ylabel=label)
            if baseline is not None and np.isfinite(baseline.get(key, np.nan)):
                a.axhline(baseline[key], ls="--", c="k", label="admittance law")
            if key == "success_rate":
                a.set_ylim(-0.05, 1.05)
    ax[0, 0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return fig


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m inspect_env.training.curves", description=__doc__.split("\n")[0]
    )
    p.add_argument("runs", nargs="+", type=Path, help="run folders with eval.csv")
    p.add_argument("--out", type=Path, required=True, help="output prefix (PREFIX.csv, PREFIX.png)")
    p.add_argument("--title", default="")
    p.add_argument("--never-s", type=float, default=15.0, help="value of a never-converged eval")
    p.add_argument(
        "--baseline", type=Path, help="a run config (.json) whose baseline_eval is drawn dashed"
    )
    args = p.parse_args(argv)
    base = None
    if args.baseline is not None:
        base = json.loads(args.baseline.read_text()).get("baseline_eval")
    png = write_curves(args.runs, args.out, args.title, args.never_s, base)
    print(f"wrote {png} and {png.with_suffix('.csv')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
