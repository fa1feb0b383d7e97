"""Teleoperation trials on disk, and their comparison with Table I and the controller.

Trials file: a CSV with :data:`TRIAL_COLUMNS` (the paper's ``trial,time_s`` first), one row
appended and flushed as each trial ends, so a crash or Ctrl-C keeps every finished trial.
Trajectories: ``<file stem>_episodes/<trial>.csv``, the columns of ``inspect-env eval``'s
episode CSVs (:data:`inspect_env.evaluation.report.CSV_COLUMNS`, same formatting: an empty cell
for NaN) followed by the wall clock [s], the operator's command and the measured camera twist,
both in the camera frame [m/s, rad/s].
"""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import numpy as np

from inspect_env.core.errors import ConfigError, InspectEnvError
from inspect_env.evaluation import report as R

TRIAL_COLUMNS = (
    "trial",
    "time_s",
    "sim_time_s",
    "final_error_deg",
    "success",
    "mode",
    "practice",
    "seed",
    "outcome",
    "reason",
    "realtime_factor",
    "behind_real_time",
)
_AXES = ("vx", "vy", "vz", "wx", "wy", "wz")
TRAJECTORY_COLUMNS = (
    *R.CSV_COLUMNS,
    "wall_s",
    *(f"cmd_{a}" for a in _AXES),
    *(f"twist_{a}" for a in _AXES),
)
_VALID_COLUMN = R.CSV_COLUMNS.index("perception_valid")


def _cell(x: float) -> str:
    return f"{x:.6g}" if math.isfinite(x) else ""


class TrialLog:
    """Appends trials to ``path`` (created with its header) and writes their trajectories.

    Raises ``InspectEnvError`` at construction if the file has other columns or the folder
    cannot be written, so a session never starts on a file it cannot keep.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.episodes = self.path.with_name(self.path.stem + "_episodes")
        self.next_trial = 1
        if self.path.exists():
            rows = _read_rows(self.path)
            header = rows[0] if rows else []
            if header and tuple(header) != TRIAL_COLUMNS:
                raise InspectEnvError(
                    f"{self.path} has the columns {','.join(header)}, not this version's "
                    f"{','.join(TRIAL_COLUMNS)}; give --out a new file"
                )
            trials = [int(r[0]) for r in rows[1:] if r and r[0].isdigit()]
            self.next_trial = max(trials, default=0) + 1
        try:  # proven writable now; the files themselves appear with the first trial
            R.prepare_out_dir(self.path.parent)
        except ConfigError as exc:
            raise InspectEnvError(f"cannot write the trials file {self.path}: {exc}") from None

    def append(self, record, rows: list[list[float]]) -> None:
        """Write one trial's trajectory, then its row in the trials file (flushed)."""
        self.episodes.mkdir(parents=True, exist_ok=True)
        self._write_trajectory(self.episodes / f"{record.trial}.csv", rows)
        with self.path.open("a", newline="") as f:
            if f.tell() == 0:
                csv.writer(f).writerow(TRIAL_COLUMNS)
            csv.writer(f).writerow(
                [
                    record.trial,
                    f"{record.time_s:.2f}",
                    f"{record.sim_time_s:.3f}",
                    _cell(record.final_error_deg),
                    int(record.success),
                    record.mode,
                    int(record.practice),
                    record.seed,
                    "done" if not record.reason else "failed",
                    record.reason,
                    f"{record.realtime_factor:.3f}",
                    int(record.behind_real_time),
                ]
            )

    @staticmethod
    def _write_trajectory(path: Path, rows: list[list[float]]) -> None:
        tmp = path.with_name(path.name + ".tmp")
        with tmp.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(TRAJECTORY_COLUMNS)
            for row in rows:
                cells = [_cell(float(x)) for x in row]
                cells[_VALID_COLUMN] = str(int(row[_VALID_COLUMN] > 0.5))
                w.writerow(cells)
        tmp.replace(path)


def _read_rows(path: Path) -> list[list[str]]:
    try:
        with path.open(newline="") as f:
            return list(csv.reader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InspectEnvError(f"cannot read {path}: {exc}") from None


def load_trials(path: Path) -> list[dict[str, str]]:
    """The rows of a trials file (this module's format or the paper's ``trial,time_s``)."""
    rows = _read_rows(Path(path))
    if not rows or rows[0][:2] != ["trial", "time_s"]:
        raise InspectEnvError(f"{path} is not a trials file (its header must start trial,time_s)")
    out = [dict(zip(rows[0], r, strict=False)) for r in rows[1:] if r]
    for r in out:
        try:
            float(r["time_s"])
        except (KeyError, ValueError):
            raise InspectEnvError(f"{path}: trial {r.get('trial')!r} has no time_s") from None
    return out


# --- the report --------------------------------------------------------------------------------
def _mean_sd(x: np.ndarray) -> tuple[float, float]:
    if x.size == 0:
        return math.nan, math.nan
    return float(x.mean()), (float(x.std(ddof=1)) if x.size > 1 else math.nan)


def controller_traces(seeds: list[int], noise: str) -> list:
    """The admittance controller's ``human-30`` episodes with these seeds (``EpisodeTrace``s,
    as ``inspect-env eval`` records them)."""
    from inspect_env.controllers.admittance import scenario_controller
    from inspect_env.controllers.policy import AdmittancePolicy
    from inspect_env.envs.env import InspectSurfaceEnv
    from inspect_env.envs.rollout import rollout
    from inspect_env.scene.scenarios import get_scenario

    sc = get_scenario("human-30")
    env = InspectSurfaceEnv(**sc.env_kwargs(noise, include_depth=False))
    try:
        policy = AdmittancePolicy(scenario_controller(sc), ctrl_dt_s=env.cfg.ctrl_dt_s)
        return [rollout(env, policy, seed, sc.n_steps(env.cfg.ctrl_dt_s))[0] for seed in seeds]
    finally:
        env.close()


def convergence_times_s(traces: list) -> np.ndarray:
    """Convergence time [s] of each trace (``inf``: never converged)."""
    from inspect_env.envs import metrics as M

    return np.array([M.convergence_time_s(t.t_s - t.t_s[0], t.error_deg) for t in traces])


def build_report(
    trials: list[dict[str, str]], controller_s: np.ndarray, name: str, same_seeds: bool = True
) -> str:
    """Markdown: the lab's trials against the paper's ten (Table I) and the controller.

    A file in the paper's own format (``trial,time_s`` only) holds times and nothing about
    accuracy: its trials are compared by time alone and no "within 1 deg" count is claimed.
    ``same_seeds``: the controller ran the trials' seeds (else the file had none)."""
    accuracy = any("success" in r for r in trials)
    done = [r for r in trials if r.get("outcome", "done") == "done"]
    failed = [r for r in trials if r.get("outcome", "done") != "done"]
    t_done = np.array([float(r["time_s"]) for r in done])
    ok = [r for r in done if r.get("success") == "1"]
    t_ok = np.array([float(r["time_s"]) for r in ok])
    human = R.load_human_trials()
    conv = controller_s[np.isfinite(controller_s)]
    who = "controller, same seeds" if same_seeds else f"controller, seeds 0-{controller_s.size - 1}"
    mine = [
        (f"{name}: done trials", t_done, f"{len(ok)}/{len(done)} within 1 deg"),
        (f"{name}: done and within 1 deg", t_ok, f"{len(ok)}/{len(done)}"),
    ]
    if not accuracy:
        mine = [(f"{name}: trials", t_done, "not recorded (times only)")]
    rows = [
        ("paper Table I (human)", human, "not reported"),
        *mine,
        (who, conv, f"{conv.size}/{controller_s.size} converged"),
    ]
    lines = [
        f"# Teleoperation trials: {name}",
        "",
        "| who | n | time mean [s] | sd [s] | min / max [s] | accuracy |",
        "|---|---|---|---|---|---|",
    ]
    for who, t, succ in rows:
        m, sd = _mean_sd(t)
        span = f"{t.min():.2f} / {t.max():.2f}" if t.size else "-"
        lines.append(f"| {who} | {t.size} | {R.fmt(m)} | {R.fmt(sd)} | {span} | {succ} |")
    lines.append("")
    errs = np.array([float(r["final_error_deg"] or "nan") for r in done if "final_error_deg" in r])
    if errs.size:
        lines.append(
            f"- True error at SPACE: median {R.fmt(float(np.nanmedian(errs)))} deg, "
            f"max {R.fmt(float(np.nanmax(errs)))} deg."
        )
    if failed:
        reasons: dict[str, int] = {}
        for r in failed:
            reasons[r.get("reason") or "unknown"] = reasons.get(r.get("reason") or "unknown", 0) + 1
        lines.append(
            f"- Failed trials: {len(failed)} ("
            + ", ".join(f"{k}: {v}" for k, v in sorted(reasons.items()))
            + ")."
        )
    behind = [r["trial"] for r in trials if r.get("behind_real_time") == "1"]
    if behind:
        lines.append(f"- Simulation behind real time in trials {', '.join(behind)}.")
    h_mean, c_mean = float(human.mean()), _mean_sd(conv)[0]
    if conv.size:
        if not accuracy:
            mine_ratio = (
                f"these trials (times only) / controller {t_done.mean() / c_mean:.2f}; "
                if t_done.size
                else ""
            )
        elif t_ok.size:
            mine_ratio = f"these trials (within 1 deg) / controller {t_ok.mean() / c_mean:.2f}; "
        else:
            mine_ratio = "no trial ended within 1 deg, so no ratio for these trials; "
        ratio = h_mean / c_mean
        lines.append(f"- Ratios of the means: {mine_ratio}paper human / controller {ratio:.2f}.")
    lines.append(
        "- Caveat: a human trial ends when the operator pressed SPACE; the controller's time is "
        "when the true error last entered the 1 deg band."
    )
    return "\n".join(lines) + "\n"


def report_main(path: Path, noise: str = "d405") -> int:
    """``inspect-env teleop --report FILE``: print the comparison and write the figure
    ``<stem>_vs_controller.png`` beside the file; exit 2 on a bad file."""
    path = Path(path)
    try:
        trials = load_trials(path)
        if not trials:
            raise InspectEnvError(f"{path} holds no trials")
        seeds = sorted({int(r["seed"]) for r in trials if r.get("seed", "").lstrip("-").isdigit()})
        # no seeds in the file (the paper's format): trial N as a session would draw it
        traces = controller_traces(seeds or list(range(len(trials))), noise)
    except (InspectEnvError, KeyError) as exc:
        print(f"inspect-env teleop: error: {exc}", file=sys.stderr)
        return 2
    controller_s = convergence_times_s(traces)
    print(build_report(trials, controller_s, path.name, same_seeds=bool(seeds)), end="")
    from inspect_env.evaluation.teleop_plot import write_plot

    png = path.with_name(path.stem + "_vs_controller.png")
    episodes = path.with_name(path.stem + "_episodes")
    try:
        print(f"\nfigure: {write_plot(png, trials, episodes, traces, controller_s)}")
    except OSError as exc:
        print(f"inspect-env teleop: could not write the figure {png}: {exc}", file=sys.stderr)
    return 0
