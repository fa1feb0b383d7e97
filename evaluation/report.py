"""The evaluation's text outputs: results.json, per-episode CSVs, and the comparison report.

``results.json`` (strict JSON: NaN and inf are written as ``null``; an episode's
``convergence_time_s`` is ``null`` when it never converged) has the keys ``scenario``, ``policy``,
``controller`` (``inspect_env.controllers.admittance.derived``: every parameter and derived
constant),
``episodes`` (one object per finished episode), ``summary`` (``metrics.summarise_episodes``),
and the context: ``description``, ``env`` (options, error model), ``duration_s``, ``seed_base``,
``episodes_planned``, ``complete``, ``success_rule``, ``policy_name`` (readable), ``judge``
(``final`` or ``tracking``) and ``provenance`` (:mod:`inspect_env.core.provenance`: commit,
command, versions, machine, start and wall time). A scanning scenario's (judge ``tracking``) also
has ``judge_version`` (``metrics.JUDGE_VERSION``; none: version 1, before the following
condition), ``success_error_deg`` and ``min_follow_ratio``; a static scene's has none of these.

``report.md``: the policy by name, whether the run is complete or partial, the summary table,
the policy against the human baseline (paper Table I, ``evaluation/data/human_trials.csv``) and
against the paper's 6 s and 0.4 deg (not for scan, which the paper has no number for), the MuJoCo
run against the 1-DOF reference (the paper's controller only), the error-model terms that were
on, the failed episodes (each line names every part of the success rule it missed, with the
figure, e.g. "peak speed 0.112 m/s > 0.105 m/s": :func:`_why`), and the provenance.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import fields
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from inspect_env.core.errors import ConfigError, ModelError
from inspect_env.core.provenance import summary_lines
from inspect_env.core.task import TASK
from inspect_env.envs import metrics as M
from inspect_env.scene.scenarios import Scenario
from inspect_env.sensing.depth_noise import NOISE_PRESETS

CSV_COLUMNS = (
    "t_s",
    "error_deg",
    "torque_Nm",
    "linear_speed_mps",
    "angular_speed_radps",
    "perception_valid",
)
# the true camera pose in the world (sim ground truth), after CSV_COLUMNS where recorded
POSE_COLUMNS = (
    "p_world_cam_x",
    "p_world_cam_y",
    "p_world_cam_z",
    "q_world_cam_w",
    "q_world_cam_x",
    "q_world_cam_y",
    "q_world_cam_z",
)
PAPER_CONVERGENCE_S = 6.0  # paper IV/V: "repeatable convergence of 6 s" from 30 deg
PAPER_FINAL_ERROR_DEG = 0.4  # paper IV: mean of the last 10 samples, on hardware
LOWER_BOUND_30_S = math.radians(30.0) / TASK.w_tilt_max_radps  # v_max / d caps the tilt rate
MIN_N_SD_RATIO = 5  # converged episodes before the report divides sds (see _sd_ratio)
RMS_LIMIT_DEG, CONVERGENCE_REL_LIMIT = 1.0, 0.15  # the MuJoCo-vs-1-DOF acceptance check


# --- files -------------------------------------------------------------------------------------
def jsonable(x: Any) -> Any:
    """NaN and inf become ``None`` (strict JSON); numpy scalars become Python numbers."""
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def num(x: Any) -> float:
    """A JSON number back as a float (``None`` -> NaN)."""
    return math.nan if x is None else float(x)


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def prepare_out_dir(path: Path) -> Path:
    """Create ``path`` and prove it writable, or ``ConfigError`` (checked before long work)."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write-probe"
        probe.write_text("ok")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(f"output folder {path} is not writable: {exc}") from None
    return path


OUTPUT_MARKERS = ("report.md", "comparison.md")  # a folder holding one of these is ours


def _looks_like_output(path: Path) -> bool:
    return any((path / m).is_file() for m in OUTPUT_MARKERS) or any(path.glob("*/results.json"))


def claim_out_dir(path: Path, overwrite: bool) -> None:
    """Refuse a non-empty output folder unless ``overwrite``; with it, remove an earlier
    inspect-env output folder whole (never a folder that holds no report or results, so a
    mistyped ``--out`` cannot delete unrelated files). ``ConfigError`` says what to do."""
    if not path.exists():
        return
    if not path.is_dir():
        raise ConfigError(f"output folder {path} is a file; choose another --out")
    if not any(path.iterdir()):
        return
    if not overwrite:
        raise ConfigError(
            f"output folder {path} is not empty; choose another --out, or add --overwrite to "
            "replace it whole (old results and plots would otherwise stay beside the new ones)"
        )
    if not _looks_like_output(path):
        raise ConfigError(
            f"--overwrite refused: {path} holds no report.md or <scenario>/results.json, so it "
            "is not an earlier inspect-env output; remove it yourself or choose another --out"
        )
    shutil.rmtree(path)


def scenario_folder(out: Path, name: str) -> Path:
    """``<out>/<name>/episodes/`` created, stale episode CSVs of an earlier run removed."""
    episodes = out / name / "episodes"
    episodes.mkdir(parents=True, exist_ok=True)
    for old in episodes.glob("*.csv"):
        old.unlink()
    return out / name


def error_model(cfg: Any) -> dict[str, Any]:
    """The camera and execution error terms of an ``EnvConfig``."""
    noise = NOISE_PRESETS[cfg.noise]
    on = [f.name[:-3] for f in fields(noise) if f.name.endswith("_on") and getattr(noise, f.name)]
    return {
        "depth_noise": cfg.noise,
        "depth_terms_on": on,
        "randomise_noise_scales": cfg.randomise_noise,
        "servo_latency_s": list(cfg.servo_latency_s),
        "servo_gain": list(cfg.servo_gain),
        "mount_error_deg": cfg.mount_error_deg,
        "mount_error_m": cfg.mount_error_m,
        "perception_latency_frames": cfg.perception_latency_frames,
        "estimator": cfg.estimator,
        "perception_model": cfg.perception_model,
    }


def results_header(
    scenario: Scenario,
    policy: Any,
    controller: dict,
    env: Any,
    episodes: int,
    seed: int,
    duration_s: float,
    image: bool,
) -> dict[str, Any]:
    """The scenario-level part of results.json."""
    rule = (
        f"not terminated, {scenario.judge} error <= {scenario.success_error_deg} deg, "
        f"peak linear speed <= v_max * (1 + {M.SPEED_TOLERANCE})"
    )
    # a scanning scenario's judge: its version and following condition (metrics.JUDGE_VERSION;
    # results without the keys were judged by version 1, no following condition)
    judged: dict[str, Any] = {}
    if scenario.judge == "tracking":
        judged = {
            "judge_version": M.JUDGE_VERSION,
            "success_error_deg": scenario.success_error_deg,
            "min_follow_ratio": scenario.min_follow_ratio,
        }
        if scenario.min_follow_ratio is not None:
            rule += f", follow ratio >= {scenario.min_follow_ratio:g} (NaN: not judged)"
    return {
        "scenario": scenario.name,
        "description": scenario.description,
        "policy": policy,
        "policy_name": policy_name(policy),
        "judge": scenario.judge,
        **judged,
        "controller": controller,
        "env": {
            "preset": scenario.preset,
            "options": dict(scenario.env_kwargs("", image)),
            "image": image,
            "ctrl_dt_s": env.cfg.ctrl_dt_s,
            "error_model": error_model(env.cfg),
        },
        # the calibration file the env played (inspect_env.envs.calibration_file), or None
        "calibration": None if env.calibration is None else env.calibration.record(),
        "duration_s": duration_s,
        "seed_base": seed,
        "episodes_planned": episodes,
        "success_rule": rule,
    }


def write_results(
    folder: Path, header: dict, records: list[dict], complete: bool, failed: Sequence[dict] = ()
) -> None:
    """Rewrite ``results.json`` with the episodes so far, their summary and the episodes that
    failed to run (``failed_episodes``: seed, attempts, error), atomically."""
    data = {
        **header,
        "complete": complete,
        "episodes": records,
        "failed_episodes": list(failed),
        "summary": M.summarise_episodes(records),
    }
    _atomic_write(
        folder / "results.json",
        json.dumps(jsonable(data), indent=2, allow_nan=False, default=str) + "\n",
    )


def load_results(folder: Path) -> dict[str, Any]:
    return json.loads((folder / "results.json").read_text())


def write_episode_csv(path: Path, trace: M.EpisodeTrace) -> None:
    """One episode's samples in ``CSV_COLUMNS`` (an empty cell for NaN), then the true camera
    pose in ``POSE_COLUMNS`` where the trace has it, atomically."""
    tmp = path.with_name(path.name + ".tmp")
    pose = trace.pose_world_cam if len(trace.pose_world_cam) == trace.t_s.size else None
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CSV_COLUMNS + (POSE_COLUMNS if pose is not None else ()))
        cols = (
            trace.t_s,
            trace.error_deg,
            trace.torque_nm,
            trace.linear_speed_mps,
            trace.angular_speed_radps,
        )
        for k in range(trace.t_s.size):
            w.writerow(
                [f"{c[k]:.6g}" if math.isfinite(c[k]) else "" for c in cols]
                + [int(trace.perception_valid[k])]
                + _pose_cells(pose, k)
            )
    tmp.replace(path)


def _pose_cells(pose: np.ndarray | None, k: int) -> list[str]:
    """Row ``k`` of the camera poses (9 digits: the error recomputed from them is exact)."""
    return [] if pose is None else [f"{x:.9g}" if math.isfinite(x) else "" for x in pose[k]]


def load_human_trials() -> np.ndarray:
    """The ten reorientation times [s] of the paper's Table I (shipped with the package)."""
    try:
        text = (
            resources.files("inspect_env.evaluation").joinpath("data/human_trials.csv").read_text()
        )
        rows = list(csv.DictReader(text.splitlines()))
        return np.array([float(r["time_s"]) for r in rows])
    except (OSError, KeyError, ValueError) as exc:
        raise ModelError(
            f"evaluation/data/human_trials.csv is missing or malformed: {exc}"
        ) from None


# --- the report --------------------------------------------------------------------------------
NAMED_POLICY_TEXT = {
    "admittance": "admittance controller (the paper's law)",
    "admittance-rangecal": "admittance controller with range calibration (experimental)",
}


def policy_name(details: Any) -> str:
    """A readable name of a policy from its results.json ``policy`` entry (a name, a
    ``module:attr`` string or a saved model's facts)."""
    if isinstance(details, dict):
        algo, path = details.get("algorithm", "model"), details.get("path", "?")
        if details.get("residual"):
            return (
                f"residual {algo} on the admittance controller ({path}, residual scale "
                f"{details.get('residual_scale')})"
            )
        return f"{algo} model ({path})"
    return NAMED_POLICY_TEXT.get(str(details), f"policy {details}")


def ray_cast_image(env: Mapping[str, Any]) -> bool:
    """Whether a results.json's ``env`` is the image env with its depth image ray-cast
    (``depth_obs_source`` raycast: a pixels policy's run config, or ``--depth-obs``)."""
    return bool(env.get("image")) and env.get("options", {}).get("depth_obs_source") == "raycast"


def run_header(policy: Any, noise: str, image: bool, out: Path, depth_obs: str = "render") -> str:
    if not image:
        env = "image-free env (ray-cast ROI: same noise model, same estimator)"
    elif depth_obs == "raycast":
        env = "image env (depth image ray-cast, no render)"
    else:
        env = "image env (full depth render)"
    return f"inspect-env eval: policy {policy}, {env}, noise {noise}, output {out}"


def fmt(x: float, spec: str = ".2f") -> str:
    """``x`` formatted, "n/a" for NaN (an sd of one sample) and "never" for inf."""
    if math.isnan(x):
        return "n/a"
    return "never" if math.isinf(x) else format(x, spec)


def _s(summary: dict, key: str, stat: str) -> float:
    return num(summary.get(key, {}).get(stat))


def _rate(x: float) -> str:
    return "n/a" if math.isnan(x) else f"{x:.0%}"  # n/a: no episode finished


def summary_table(results: dict[str, dict]) -> list[str]:
    lines = [
        "| scenario | episodes | success | final error median / p90 [deg] | "
        "convergence median / p90 [s] | overshoot p90 [deg] | peak speed p90 [m/s] |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        s = r["summary"]
        conv = s.get("convergence_time_s", {})
        never = f" ({conv.get('n_missing', 0)} never)" if conv.get("n_missing") else ""
        key, tag = (
            ("tracking_error_deg", " (while tracking)")
            if r.get("judge") == "tracking"
            else ("final_error_deg", "")
        )
        failed = len(r.get("failed_episodes", []))
        episodes = f"{s['n_episodes']} ({failed} failed to run)" if failed else s["n_episodes"]
        lines.append(
            f"| {name} | {episodes} | {_rate(num(s['success_rate']))} | "
            f"{fmt(_s(s, key, 'median'))} / {fmt(_s(s, key, 'p90'))}{tag} | "
            f"{fmt(_s(s, 'convergence_time_s', 'median'))} / "
            f"{fmt(_s(s, 'convergence_time_s', 'p90'))}{never} | "
            f"{fmt(_s(s, 'overshoot_deg', 'p90'))} | "
            f"{fmt(_s(s, 'peak_linear_speed_mps', 'p90'), '.3f')} |"
        )
    return lines


def _error_terms(r: dict) -> str:
    e = r["env"]["error_model"]
    depth = ", ".join(e["depth_terms_on"]) or "none (ideal depth)"
    scales = "; term scales U(0.5, 1.5) per episode" if e["randomise_noise_scales"] else ""
    servo = f"servo latency {e['servo_latency_s']} s, gain {e['servo_gain']}"
    cal = r.get("calibration")
    if cal:  # the file's servo replaces the scenario's draws, its depth terms the preset's
        played = ", ".join(f"{k} {v:g}" for k, v in (cal["servo"] or {}).items())
        terms = ", ".join(f"{k} {v:g}" for k, v in (cal["depth"] or {}).items())
        servo = (f"calibration {Path(cal['path']).name} (sha256 {cal['sha256'][:12]}): "
                 f"servo {played or servo}; depth terms {terms or 'of the preset'}")  # fmt: skip
    return (
        f"depth: {depth}{scales}; {servo}; mount error {e['mount_error_deg']} deg / "
        f"{e['mount_error_m']} m; perception latency {e['perception_latency_frames']} frame(s)"
    )


def _short_name(r: dict) -> str:
    return "controller" if r.get("policy") == "admittance" else "policy"


def _sd_ratio(h_sd: float, c_sd: float, n: int) -> str:
    """The ratio of the sds, where ``n`` converged episodes give an sd worth dividing by: the
    sample sd's relative standard error is about 1 / sqrt(2 (n - 1)), 71 % at n = 2 and 35 %
    at ``MIN_N_SD_RATIO``."""
    if n < MIN_N_SD_RATIO:
        return (
            f"no ratio of the sds ({n} converged episode{'s' if n > 1 else ''}: too few for an "
            f"sd; it needs >= {MIN_N_SD_RATIO})."
        )
    if c_sd == 0:
        return "controller sd 0 (identical episodes)."
    return f"{h_sd / c_sd:.1f} (sd)."


def human_section(r: dict) -> list[str]:
    human = load_human_trials()
    tc = np.array([num(e["convergence_time_s"]) for e in r["episodes"]])
    ok = tc[np.isfinite(tc)]
    if ok.size == 0:
        return ["- human-30: no episode converged; no comparison with the human trials."]
    h_mean, h_sd = float(human.mean()), float(human.std(ddof=1))
    c_mean, c_sd = float(ok.mean()), (float(ok.std(ddof=1)) if ok.size > 1 else math.nan)
    who = _short_name(r)
    return [
        f"- human-30, {who}: convergence {c_mean:.2f} s (sd {fmt(c_sd)} s, {ok.size}/{tc.size}"
        f" converged) vs the human mean {h_mean:.1f} s (sd {h_sd:.1f} s, n = {human.size}): "
        f"ratio human / {who} {h_mean / c_mean:.2f} (means), " + _sd_ratio(h_sd, c_sd, ok.size),
        f"- vs the paper's controller (about {PAPER_CONVERGENCE_S:.0f} s from 30 deg): "
        f"{c_mean - PAPER_CONVERGENCE_S:+.2f} s; the v_max / d rate limit allows no less than "
        f"{LOWER_BOUND_30_S:.2f} s.",
        "- Caveat: the human time ends when the operator judged the axis parallel; the "
        "controller's when the true error stays within 1 deg.",
    ]


def reference_section(name: str, r: dict) -> list[str]:
    s = r["summary"]
    rms = _s(s, "rms_vs_1dof_deg", "mean")
    worst = max((num(e.get("rms_vs_1dof_deg")) for e in r["episodes"]), default=math.nan)
    rel = max((num(e.get("convergence_rel_diff_1dof")) for e in r["episodes"]), default=math.nan)
    tc_ref = num(r["episodes"][0].get("convergence_time_1dof_s")) if r["episodes"] else math.nan
    verdict = "within" if worst <= RMS_LIMIT_DEG and rel <= CONVERGENCE_REL_LIMIT else "OUTSIDE"
    return [
        f"- {name}: error RMS vs 1-DOF mean {rms:.2f} deg, worst {worst:.2f} deg; convergence "
        f"{fmt(_s(s, 'convergence_time_s', 'mean'))} s vs 1-DOF {fmt(tc_ref)} s (worst relative "
        f"difference {fmt(100 * rel, '.1f')} %): {verdict} the check (RMS <= {RMS_LIMIT_DEG} deg, "
        f"<= {CONVERGENCE_REL_LIMIT:.0%})."
    ]


def paper_section(results: dict[str, dict]) -> list[str]:
    lines = []
    for name, r in results.items():
        s = r["summary"]
        if not r["episodes"]:
            lines.append(f"- {name}: no episode finished; nothing to compare.")
            continue
        if r.get("judge") == "tracking":
            bar = r.get("min_follow_ratio")
            follow = (
                f" and on following it (follow ratio >= {bar:g}, judge version "
                f"{r.get('judge_version')}; median follow ratio here "
                f"{fmt(_s(s, 'follow_ratio', 'median'))})"
                if bar is not None
                else ""
            )
            lines.append(
                f"- {name}: judged on the error while tracking a moving operator{follow}; the "
                f"paper reports no such number, so it is not compared with "
                f"{PAPER_FINAL_ERROR_DEG} deg."
            )
            continue
        lines.append(
            f"- {name}: final error mean {_s(s, 'final_error_deg', 'mean'):.2f} deg "
            f"(sd {fmt(_s(s, 'final_error_deg', 'sd'))}) vs the paper's "
            f"{PAPER_FINAL_ERROR_DEG} deg on hardware; error terms on: {_error_terms(r)}."
        )
    if any(not r["env"]["error_model"]["depth_terms_on"] for r in results.values()):
        lines.append(
            "- With ideal depth the final error holds no perception error: it is not "
            "comparable with the paper's 0.4 deg."
        )
    return lines


def _why(e: dict, r: dict) -> str:
    """Every part of the success rule an episode missed, judged from its record by the metric's
    own rule (:func:`inspect_env.envs.metrics.judgement`), so the reason and the episode's
    ``success`` never disagree. A static scene (``r``'s judge ``final``) judges the final error
    against ``metrics.SUCCESS_ERROR_DEG`` (its results.json records no threshold); a scanning
    one (judge ``tracking``) the tracking error against its ``success_error_deg``, and the
    following condition."""
    tracking = r.get("judge") == "tracking"
    limit = num(r.get("success_error_deg")) if tracking else M.SUCCESS_ERROR_DEG
    error = num(e.get("tracking_error_deg" if tracking else "final_error_deg"))
    bar = r.get("min_follow_ratio") if tracking else None
    v_max = num(r.get("controller", {}).get("v_max"))
    peak_v = num(e.get("peak_linear_speed_mps"))
    verdict = M.judgement(
        bool(e["termination_reason"]),
        error,
        peak_v,
        v_max,
        limit,
        num(e.get("follow_ratio")),
        bar,
    )
    if tracking:
        missed_error = f"tracking error over {limit:g} deg"
    elif math.isnan(error):
        missed_error = "optical axis off the surface at the end"
    else:  # the wording from before the other parts were named; the limit is in the rule line
        missed_error = f"final error {error:.2f} deg"
    words = {
        "terminated": lambda: f"terminated: {e['termination_reason']}",
        "error": lambda: missed_error,
        "speed": lambda: f"peak speed {_over(peak_v, M.speed_limit_mps(v_max), 'm/s')}",
        "follow": lambda: f"did not follow the operator (follow ratio under {bar:g})",
    }
    # a judge version 1 scan record has no threshold to judge its error by: that part is not said
    said = [p for p in verdict.missed if p != "error" or not math.isnan(limit)]
    return ", ".join(words[part]() for part in said) or "missed the success rule"


def _over(x: float, limit: float, unit: str) -> str:
    """``"x unit > limit unit"`` with 3 decimals, more (up to 6) where 3 would print the two
    alike (a peak of 0.10504 m/s over 0.105)."""
    digits = next((d for d in range(3, 7) if f"{x:.{d}f}" != f"{limit:.{d}f}"), 6)
    return f"{x:.{digits}f} {unit} > {limit:.{digits}f} {unit}"


def by_surface(episodes: list[dict]) -> str:
    """Successes per surface kind, e.g. "plane 9/10, sphere 4/5"."""
    kinds = sorted({e["surface_kind"] for e in episodes})
    counts = [(k, [e["success"] for e in episodes if e["surface_kind"] == k]) for k in kinds]
    return ", ".join(f"{k} {sum(ok)}/{len(ok)}" for k, ok in counts)


def failures_section(name: str, r: dict) -> list[str]:
    """What failed in one scenario: the episodes that did not run to their end (an error, a
    dead worker), then the finished ones that missed the success rule."""
    eps, crashed = r["episodes"], r.get("failed_episodes", [])
    lines = [
        f"- {name}: seed {f['seed']} failed to run ({f['attempts']} "
        f"{'try' if f['attempts'] == 1 else 'tries'}): {f['error']}"
        for f in crashed[:20]
    ]
    if len(crashed) > 20:
        lines.append(f"- {name}: ... and {len(crashed) - 20} more episodes failed to run")
    bad = [e for e in eps if not e["success"]]
    if not eps:
        return lines or [f"- {name}: no episode finished."]
    finished = " finished" if crashed else ""
    if not bad:
        return [*lines, f"- {name}: every{finished} episode succeeded ({r['success_rule']})."]
    lines.append(
        f"- {name}: {len(bad)} of {len(eps)}{finished and ' finished episodes'} failed "
        f"({r['success_rule']}); "
        f"successes by surface: {by_surface(eps)}"
    )
    for e in bad[:20]:
        # each part of the rule the episode missed (_why), then its tracking error (and a
        # scanning one's follow ratio)
        tail = (
            f"; tracking error {fmt(num(e.get('tracking_error_deg')))} deg, follow ratio "
            f"{fmt(num(e.get('follow_ratio')))}"
            if r.get("judge") == "tracking"
            else f", tracking error {fmt(num(e.get('tracking_error_deg')))} deg"
        )
        lines.append(
            f"  - seed {e['seed']}: {e['surface_kind']}, start "
            f"{num(e['initial_error_deg']):.1f} deg, {_why(e, r)}{tail}"
        )
    return lines


def run_status(
    results: dict[str, dict], planned: list[str] | None, provenance: dict | None
) -> tuple[bool, str]:
    """Whether the run is complete, and a line saying so (or what is missing)."""
    planned = list(results) if planned is None else planned
    short = [n for n, r in results.items() if not r.get("complete")]
    missing = [n for n in planned if n not in results]
    complete = not short and not missing and (provenance or {}).get("complete", True)
    if complete:
        return True, "Status: complete."
    parts = [
        f"{n} {len(results[n]['episodes'])} of {results[n]['episodes_planned']} episodes"
        + (f" ({k} failed to run)" if (k := len(results[n].get("failed_episodes", []))) else "")
        for n in short
    ]
    if missing:
        parts.append(f"not run: {', '.join(missing)}")
    detail = "; ".join(parts) or "stopped before its end"
    return False, f"Status: **PARTIAL** (interrupted or failed): {detail}."


def build_report(
    results: dict[str, dict],
    planned: list[str] | None = None,
    provenance: dict | None = None,
) -> str:
    """The comparison text of the scenarios in ``results`` (name -> results.json contents);
    ``planned``: the scenarios the run meant to do; ``provenance``: ``core.provenance``'s."""
    first = next(iter(results.values()), None)
    lines = ["# inspect-env evaluation report", ""]
    _, status = run_status(results, planned, provenance)
    tail = ["", "## Provenance", "", *summary_lines(provenance)] if provenance else []
    if first is None:
        return "\n".join([*lines, status, "", "No episode finished.", *tail]) + "\n"
    env = "image-free env (ray-cast ROI)"
    if first["env"]["image"]:
        env = "image env" + (" (depth image ray-cast)" if ray_cast_image(first["env"]) else "")
    lines += [
        f"Policy: {first.get('policy_name') or policy_name(first['policy'])}; {env}; noise "
        f"preset {first['env']['error_model']['depth_noise']}.",
        "",
        status,
        "",
        *summary_table(results),
        "",
        "## Against the paper (final error 0.4 deg, about 6 s from 30 deg)",
        "",
    ]
    lines += paper_section(results)
    if "human-30" in results:
        lines += ["", "## Against the human baseline (paper Table I)", ""]
        lines += human_section(results["human-30"])
    refs = [
        n for n, r in results.items() if r["episodes"] and "rms_vs_1dof_deg" in r["episodes"][0]
    ]
    if refs:
        lines += ["", "## MuJoCo run vs the 1-DOF reference model", ""]
        for name in refs:
            lines += reference_section(name, results[name])
    lines += ["", "## Success and failures", ""]
    for name, r in results.items():
        lines += failures_section(name, r)
        if r["scenario"] in ("scan", "part-scan"):
            lines.append(
                f"  - {r['scenario']}: mean error while tracking (after the initial convergence) "
                f"{_s(r['summary'], 'tracking_error_deg', 'mean'):.2f} deg, median "
                f"{_s(r['summary'], 'tracking_error_deg', 'median'):.2f} deg"
            )
        if "coverage_in_spec" in r["summary"]:
            limit = r["episodes"][0].get("coverage_incidence_limit_deg", math.nan)
            lines.append(
                f"  - {r['scenario']}: coverage in spec (incidence <= {limit:g} deg) mean "
                f"{100 * _s(r['summary'], 'coverage_in_spec', 'mean'):.1f} % of the "
                f"camera-facing surface, "
                f"{100 * _s(r['summary'], 'coverage_per_min', 'mean'):.1f} % per minute"
            )
    return "\n".join(lines + tail) + "\n"


def finish(
    out: Path,
    names: list[str],
    planned: list[str] | None = None,
    provenance: dict | None = None,
) -> str:
    """Write ``<out>/report.md`` from the results.json files of ``names`` on disk; print it.
    ``planned`` and ``provenance`` (see :func:`build_report`) make a partial run say so."""
    results = {n: load_results(out / n) for n in names if (out / n / "results.json").is_file()}
    text = build_report(results, planned or names, provenance)
    _atomic_write(out / "report.md", text)
    print(text, flush=True)
    return text
