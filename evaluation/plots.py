"""PNG plots of an evaluation (matplotlib, Agg backend: no display needed).

Per flat-plane scenario (``reference_1dof``: paper-15, paper-40, human-30), mirroring the paper's
figures 5-8 (simulation vs experiment), with the MuJoCo episodes in colour and the 1-DOF
reference model (``inspect_env.controllers.reference_1dof.simulate_1dof``, same start error) dashed
black:

- ``<scenario>/error_torque.png``: orientation error [deg] and torque norm [N m] vs time [s];
- ``<scenario>/velocity.png``: camera linear [m/s] and angular [rad/s] speed vs time [s].

Other scenarios: ``<scenario>/distributions.png``, histograms of final error and convergence time.
With human-30: ``convergence_vs_human.png``, the controller's convergence times against the ten
human trials of the paper's Table I (means and sd bars, the paper's 6 s, the v_max / d bound).
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from inspect_env.controllers.admittance import derived, scenario_controller  # noqa: E402
from inspect_env.controllers.reference_1dof import Trajectory1Dof, simulate_1dof  # noqa: E402
from inspect_env.envs.metrics import EpisodeTrace  # noqa: E402
from inspect_env.evaluation import report as R  # noqa: E402
from inspect_env.scene.scenarios import Scenario  # noqa: E402

DPI = 110
BAR_STYLE = {"color": "C0", "edgecolor": "black", "linewidth": 0.6}  # edges: adjacent bins apart
FINAL_ERROR_AXIS_DEG = 3.0  # the histogram's range; larger errors pile up in the last bin
REF_STYLE = {
    "color": "black",
    "linestyle": "--",
    "linewidth": 1.6,
    "label": "1-DOF reference (the paper's law)",  # whichever policy the episodes ran
}


def _reference(sc: Scenario, trace: EpisodeTrace) -> Trajectory1Dof:
    dt = float(np.median(np.diff(trace.t_s))) if trace.t_s.size > 1 else 1.0 / 30.0
    return simulate_1dof(
        math.radians(float(trace.error_deg[0])),
        scenario_controller(sc),
        dt,
        max(trace.t_s.size, 2) * dt,
    )


def _episodes(ax, traces: list[EpisodeTrace], field: str, label: str) -> None:
    for i, tr in enumerate(traces):
        ax.plot(
            tr.t_s,
            getattr(tr, field),
            linewidth=1.0,
            alpha=0.8,
            label=f"{label} ({len(traces)} episodes)" if i == 0 else None,
            color=f"C{i % 10}",
        )


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def error_torque(sc: Scenario, traces: list[EpisodeTrace], noise: str, path: Path) -> Path:
    """Orientation error and torque vs time, MuJoCo episodes and the 1-DOF reference."""
    ref, tau_max = _reference(sc, traces[0]), float(derived(scenario_controller(sc))["tau_max"])
    fig, (a, b) = plt.subplots(2, 1, figsize=(7.5, 6.0), sharex=True)
    _episodes(a, traces, "error_deg", f"MuJoCo, noise {noise}")
    a.plot(ref.t_s, np.degrees(ref.theta_rad), **REF_STYLE)
    a.axhline(1.0, color="grey", linewidth=0.8, linestyle=":", label="1 deg band")
    a.set_ylabel("orientation error [deg]")
    a.set_title(f"{sc.name}: {sc.description}", fontsize=9)
    a.legend(fontsize=8)
    _episodes(b, traces, "torque_nm", "MuJoCo |tau|")
    b.plot(ref.t_s, np.abs(ref.torque_nm), **REF_STYLE)
    b.axhline(tau_max, color="red", linewidth=0.8, linestyle=":", label=f"tau_max {tau_max:.3f}")
    b.set_xlabel("time [s]")
    b.set_ylabel("torque [N m]")
    b.legend(fontsize=8)
    return _save(fig, path)


def velocity(sc: Scenario, traces: list[EpisodeTrace], noise: str, path: Path) -> Path:
    """Camera linear and angular speed vs time, MuJoCo episodes and the 1-DOF reference."""
    ref, v_max = _reference(sc, traces[0]), scenario_controller(sc).v_max_mps
    fig, (a, b) = plt.subplots(2, 1, figsize=(7.5, 6.0), sharex=True)
    _episodes(a, traces, "linear_speed_mps", f"MuJoCo, noise {noise}")
    a.plot(ref.t_s, ref.linear_speed_mps, **REF_STYLE)
    a.axhline(v_max, color="red", linewidth=0.8, linestyle=":", label=f"v_max {v_max} m/s")
    a.set_ylabel("linear speed [m/s]")
    a.set_title(f"{sc.name}: camera speeds", fontsize=9)
    a.legend(fontsize=8)
    _episodes(b, traces, "angular_speed_radps", "MuJoCo")
    b.plot(ref.t_s, ref.angular_speed_radps, **REF_STYLE)
    b.axhline(
        v_max / scenario_controller(sc).d_m,
        color="red",
        linewidth=0.8,
        linestyle=":",
        label="v_max / d",
    )
    b.set_xlabel("time [s]")
    b.set_ylabel("angular speed [rad/s]")
    b.legend(fontsize=8)
    return _save(fig, path)


def distributions(name: str, results: dict, path: Path) -> Path:
    """Histograms of the final error and the convergence time over a scenario's episodes."""
    eps = results["episodes"]
    final = np.array([R.num(e["final_error_deg"]) for e in eps])
    conv = np.array([R.num(e["convergence_time_s"]) for e in eps])
    fig, (a, b) = plt.subplots(1, 2, figsize=(9.0, 3.6))
    top = FINAL_ERROR_AXIS_DEG
    a.hist(
        np.clip(final[np.isfinite(final)], 0.0, top), bins=np.linspace(0.0, top, 31), **BAR_STYLE
    )
    a.axvline(1.0, color="red", linestyle=":", label="success threshold 1 deg")
    a.set_xlabel(
        f"final error [deg] (last bin: >= {top:g}; {int(np.sum(~np.isfinite(final)))} NaN)"
    )
    a.set_ylabel("episodes")
    a.legend(fontsize=8)
    b.hist(conv[np.isfinite(conv)], bins=20, **{**BAR_STYLE, "color": "C1"})
    b.set_xlabel(f"convergence time [s] ({int(np.sum(~np.isfinite(conv)))} never converged)")
    fig.suptitle(f"{name}: {len(eps)} episodes", fontsize=9)
    return _save(fig, path)


def strip(ax, x: int, values: np.ndarray, label: str, size: float = 24) -> None:
    """One column of times [s] at ``x``: the points (jittered), their mean and sd beside."""
    jitter = np.linspace(-0.12, 0.12, max(values.size, 1))[: values.size]
    ax.scatter(x + jitter, values, s=size, color=f"C{x}", zorder=3, label=label)
    if values.size:
        sd = float(np.std(values, ddof=1)) if values.size > 1 else 0.0
        ax.errorbar(x + 0.3, values.mean(), yerr=sd, fmt="s", color="black", capsize=4)
        ax.annotate(f"{values.mean():.1f} +- {sd:.1f} s", (x + 0.34, values.mean()), fontsize=8)


def convergence_vs_human(results: dict, path: Path) -> Path:
    """The controller's human-30 convergence times against the paper's ten human trials."""
    human = R.load_human_trials()
    conv = np.array([R.num(e["convergence_time_s"]) for e in results["episodes"]])
    ctrl = conv[np.isfinite(conv)]
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for x, vals, label in (
        (0, human, "human teleoperation\n(paper Table I)"),
        (1, ctrl, "admittance controller\n(MuJoCo, human-30)"),
    ):
        strip(ax, x, vals, label, size=28)
    ax.axhline(R.PAPER_CONVERGENCE_S, color="grey", linestyle="--", label="paper: about 6 s")
    ax.axhline(R.LOWER_BOUND_30_S, color="red", linestyle=":", label="v_max / d bound, 1.57 s")
    ax.set_xticks([0, 1], ["human", "controller"])
    ax.set_xlim(-0.5, 1.9)
    ax.set_ylim(0, max(12.0, float(np.max(ctrl, initial=0.0)) + 1.0))
    ax.set_ylabel("reorientation / convergence time from 30 deg [s]")
    ax.legend(fontsize=8, loc="lower right")
    return _save(fig, path)


def write_all(out: Path, done: dict[str, tuple[Scenario, dict, list[EpisodeTrace]]]) -> list[Path]:
    """Every plot of the finished scenarios in ``done`` (name -> scenario, results, traces)."""
    paths = []
    for name, (sc, results, traces) in done.items():
        if not traces:
            continue
        noise = results["env"]["error_model"]["depth_noise"]
        if sc.reference_1dof:
            paths.append(error_torque(sc, traces, noise, out / name / "error_torque.png"))
            paths.append(velocity(sc, traces, noise, out / name / "velocity.png"))
        else:
            paths.append(distributions(name, results, out / name / "distributions.png"))
        if sc.human_baseline:
            paths.append(convergence_vs_human(results, out / "convergence_vs_human.png"))
        if sc.coverage_incidence_deg is not None:
            paths += _coverage_picture(out / name, sc, results, traces)
    return paths


def _coverage_picture(folder: Path, sc: Scenario, results: dict, traces: list) -> list[Path]:
    """The part coloured by best incidence (``evaluation.part_coverage``), if it ran on one."""
    from inspect_env.core.intrinsics import Intrinsics
    from inspect_env.envs.config import EnvConfig
    from inspect_env.evaluation.part_coverage import scenario_picture

    resolution = results["env"]["options"].get("resolution", EnvConfig.resolution)
    return scenario_picture(folder, results["episodes"], traces, Intrinsics.d405(*resolution),
                            results["env"]["ctrl_dt_s"], sc.coverage_incidence_deg)  # fmt: skip
