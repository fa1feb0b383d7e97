"""``inspect-env replay DIR --policy P``: a policy run offline on a recording of a bridge run.

A new estimator or policy is tried on real frames before it moves the arm. The recording
(``bridge --record DIR``, format in ``inspect_env.real.recording``) is served cycle by cycle to
the bridge's own ``RealInspectEnv`` through a replay arm and camera: each cycle's raw uint16
frame goes through the camera's perception path (``estimate_normal_from_realsense`` with the
recorded depth scale, intrinsics and perception settings), the recorded RTDE state and operator
command through the env's observation path (``build_observation``, and the base-frame fusion
with ``--estimator fused``), on the recorded clock; the policy (``resolve_policy``, reset once,
cycles in order) answers, and the env supervises its answer in dry-run mode (nothing is sent).

Cycles the bridge held on an old frame (no new frame: the same capture stamp again) are not
replayed; cycles where the recorded policy answered late (the bridge then commanded zero) are
replayed but left out of the comparison.

Output (``--out``, default ``results/replay-<timestamp>/``), written only once the replay has
run: ``replay.csv`` (one row per replayed cycle: ``t_s``; the sent twist ``sent_*``, the
recorded policy's command before the supervisor ``recorded_*``, the replayed command
``replayed_*`` and what the supervisor would have let through ``replayed_sent_*``, each
camera frame [m/s, rad/s]; ``perception_valid``; ``error_est_deg``, the replayed estimate of the
orientation error; ``truth_error_deg`` (twin recordings); ``obs_max_diff``, the largest
difference of the rebuilt observation from the recorded one; ``compared``), ``summary.json``
(per axis RMS and max of replayed - recorded and of replayed-sent - sent, correlation, cycles,
cycles where perception failed, the largest observation difference per key, the policy and the
recording) and ``replay.png`` (sent, recorded and replayed commands per axis over time).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from dataclasses import dataclass, fields
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from inspect_env.core.cli_help import HelpFormatter
from inspect_env.core.errors import InspectEnvError
from inspect_env.core.intrinsics import Intrinsics
from inspect_env.envs.cli_options import add_env_options
from inspect_env.perception.estimator import PerceptionConfig, estimate_normal_from_realsense
from inspect_env.real.arm import ArmBackend, ArmReading
from inspect_env.real.bridge import check_action
from inspect_env.real.camera import CameraBackend, DepthFrame
from inspect_env.real.env import RealInspectEnv
from inspect_env.real.operator_input import ProgrammaticOperator
from inspect_env.real.recording import Cycle, Recording, RecordingError, read_recording
from inspect_env.real.supervisor import Supervisor, SupervisorConfig

F = NDArray[np.float64]
AXES = ("vx", "vy", "vz", "wx", "wy", "wz")
CAMERA_MODELS = ("D405", "D405 (twin)")  # cameras whose perception path the replay runs
_INTRINSICS = ("fx", "fy", "cx", "cy", "width", "height")


class ReplayError(RecordingError):
    """A recording that cannot be replayed (another camera, mismatched intrinsics, ...)."""


class ReplayArm(ArmBackend):
    """The recorded RTDE state of the current cycle; sends nothing (the env runs dry)."""

    def __init__(self, model: str) -> None:
        self.model = model
        self.reading: ArmReading | None = None

    def serve(self, rtde: dict[str, Any]) -> None:
        self.reading = ArmReading(
            stamp_s=float(rtde["stamp_s"]),
            tcp_pose_base=np.asarray(rtde["tcp_pose_base"], dtype=float),
            tcp_twist_base=np.asarray(rtde["tcp_twist_base"], dtype=float),
            q=np.asarray(rtde["q"], dtype=float),
            safety_mode=int(rtde["safety_mode"]),
            link_ok=bool(rtde["link_ok"]),
            program_running=bool(rtde["program_running"]),
            data_age_s=float(rtde.get("data_age_s", 0.0)),
        )

    def read(self) -> ArmReading:
        if self.reading is None:
            raise ReplayError("the replay arm was read before a cycle was served")
        return self.reading

    def speed_l_cam(self, twist_cam: ArrayLike, tcp_pose_base: ArrayLike) -> None:
        raise ReplayError("a replay never commands the arm (the env runs dry)")

    def kick(self) -> None:
        pass

    def speed_stop(self) -> bool:
        return True

    def close(self) -> None:
        pass


class ReplayCamera(CameraBackend):
    """The recorded raw frame of the current cycle, through the RealSense perception path."""

    def __init__(self, meta_camera: dict[str, Any], fps: int, perception: PerceptionConfig):
        self.model = str(meta_camera["model"])
        self.intrinsics = Intrinsics(
            float(meta_camera["fx"]),
            float(meta_camera["fy"]),
            float(meta_camera["cx"]),
            float(meta_camera["cy"]),
            int(meta_camera["width"]),
            int(meta_camera["height"]),
        )
        self.depth_scale = float(meta_camera["depth_scale"])
        self.fps = fps
        self.perception = perception
        self.cycle: Cycle | None = None

    def start(self) -> ReplayCamera:
        return self

    def frame(self, timeout_s: float = 1.0) -> DepthFrame:
        if self.cycle is None:
            raise ReplayError("the replay camera was asked for a frame before a cycle")
        raw = self.cycle.depth
        est = estimate_normal_from_realsense(
            raw, self.depth_scale, self.intrinsics, self.perception
        )
        stamp = float(self.cycle["frame"]["stamp_s"])
        return DepthFrame(self.cycle.depth_m(self.depth_scale), est, stamp, depth_raw=raw)

    def close(self) -> None:
        pass


def twist(value: Any) -> F:
    """A recorded twist (6 numbers, or strings for NaN) as floats; NaN where absent."""
    if value is None:
        return np.full(6, np.nan)
    out = np.asarray([float(v) for v in value], dtype=float)
    return out if out.shape == (6,) else np.full(6, np.nan)


def sent_twist(sent: dict[str, Any] | None) -> F:
    """The camera twist a cycle's ``sent`` record put (or, dry, would have put) on the arm:
    zero for a stop."""
    if not sent:
        return np.full(6, np.nan)
    if "twist_cam" in sent:
        return twist(sent["twist_cam"])
    if "would_send_twist_cam" in sent:
        return twist(sent["would_send_twist_cam"])
    return np.zeros(6)


def _tuples(x: Any) -> Any:
    return tuple(_tuples(v) for v in x) if isinstance(x, list) else x


def supervisor_config(limits: dict[str, Any] | None) -> SupervisorConfig:
    """The recorded run's supervisor limits (the defaults where none were recorded)."""
    names = {f.name for f in fields(SupervisorConfig)}
    return SupervisorConfig(**{k: _tuples(v) for k, v in (limits or {}).items() if k in names})


def perception_config(meta_camera: dict[str, Any]) -> PerceptionConfig:
    """The settings the recorded frames' estimates were made with (``meta.json``); the
    defaults (those of ``RealSenseCamera``) for a recording that does not name them."""
    names = {f.name for f in fields(PerceptionConfig)}
    given = meta_camera.get("perception") or {}
    return PerceptionConfig(**{k: _tuples(v) for k, v in given.items() if k in names})


def check_recording(rec: Recording) -> None:
    """``ReplayError`` for a recording from another camera, or whose cycles carry other
    intrinsics than its ``meta.json`` (the frames would be unprojected wrongly)."""
    cam = rec.meta["camera"]
    if cam.get("model") not in CAMERA_MODELS:
        raise ReplayError(
            f"{rec.path} was recorded with camera {cam.get('model')!r}; replay runs the "
            f"perception of {', '.join(CAMERA_MODELS)}"
        )
    for c in rec.cycles:
        intr = c.record.get("intrinsics", {})
        bad = [k for k in _INTRINSICS if k in intr and float(intr[k]) != float(cam[k])]
        if bad:
            k = bad[0]
            raise ReplayError(
                f"{rec.path}: cycle {c.record.get('cycle')} has intrinsics {k}={intr[k]}, "
                f"meta.json says {cam[k]}: mismatched intrinsics"
            )


@dataclass(frozen=True)
class ReplayRow:
    """One replayed cycle (the CSV row; module docstring)."""

    t_s: float
    sent: F
    recorded: F
    replayed: F
    replayed_sent: F
    perception_valid: bool
    error_est_deg: float
    truth_error_deg: float
    obs_max_diff: float
    compared: bool


@dataclass(frozen=True)
class ReplayResult:
    rows: list[ReplayRow]
    obs_diff: dict[str, float]  # the largest |rebuilt - recorded| per observation key
    held: int  # cycles on an old frame, not replayed
    late: int  # cycles where the recorded policy answered late, not compared
    recording: Recording


def replay(
    rec: Recording, policy: Any, estimator: str = "raw", include_depth: bool = False
) -> ReplayResult:
    """Run ``policy`` on ``rec`` through the bridge's env path (module docstring)."""
    check_recording(rec)
    fps = int(rec.meta.get("fps") or 30)
    cam = ReplayCamera(rec.meta["camera"], fps, perception_config(rec.meta["camera"]))
    arm = ReplayArm(str(rec.meta.get("arm", {}).get("model", "UR e-Series")))
    operator = ProgrammaticOperator()
    sup = Supervisor(supervisor_config(rec.meta.get("limits")))
    now = [0.0]
    env = RealInspectEnv(
        arm, cam, operator, sup, include_depth, dry_run=True, estimator=estimator,
        clock=lambda: now[0],
    )  # fmt: skip
    deadline = sup.config.policy_deadline_s
    rows: list[ReplayRow] = []
    obs_diff: dict[str, float] = {}
    held = late = 0
    last_stamp: float | None = None
    policy.reset()
    for c in rec.cycles:
        r = c.record
        stamp = float(r["frame"]["stamp_s"])
        if stamp == last_stamp:
            held += 1
            continue
        now[0] = float(r["rtde"].get("read_s", stamp))
        arm.serve(r["rtde"])
        cam.cycle = c
        recorded_obs = r.get("obs") or {}
        operator.set(np.asarray(recorded_obs.get("operator_cmd", np.zeros(6)), float), now[0])
        obs = env.reset()[0] if last_stamp is None else env.observe()
        last_stamp = stamp
        diffs = {
            k: float(np.max(np.abs(np.asarray(v, float) - np.asarray(obs[k], float).ravel())))
            for k, v in recorded_obs.items()
            if k in obs and np.size(v) == np.size(obs[k])
        }
        for k, d in diffs.items():
            obs_diff[k] = max(obs_diff.get(k, 0.0), d)
        action = policy.act(obs)
        if not rows:
            check_action(action)  # a policy for another env: refused, as the bridge does
        sent_rec = r["command"].get("sent") or {}
        now[0] = float(sent_rec.get("t_s", now[0]))
        out = env.apply(action)
        policy_s = float((r.get("safety") or {}).get("policy_s", 0.0))
        is_late = policy_s > deadline
        late += is_late
        valid = bool(obs["perception_valid"][0] > 0.5)
        truth = (r.get("truth") or {}).get("error_deg")
        rows.append(
            ReplayRow(
                t_s=float(r.get("t_s", now[0])),
                sent=sent_twist(sent_rec),
                recorded=twist(r["command"].get("commanded_twist_cam")),
                replayed=twist(out["commanded_twist_cam"]),
                replayed_sent=sent_twist(out["sent"]),
                perception_valid=valid,
                error_est_deg=float(np.degrees(np.linalg.norm(obs["error_cam"]))),
                truth_error_deg=float("nan") if truth is None else float(truth),
                obs_max_diff=max(diffs.values(), default=float("nan")),
                compared=not is_late,
            )
        )
    return ReplayResult(rows, obs_diff, held, late, rec)


def _axis_stats(a: F, b: F) -> dict[str, dict[str, float | None]]:
    """Per axis RMS and max of ``a - b`` and their correlation, over rows finite in both."""
    out: dict[str, dict[str, float | None]] = {}
    for i, name in enumerate(AXES):
        ok = np.isfinite(a[:, i]) & np.isfinite(b[:, i])
        d = a[ok, i] - b[ok, i]
        corr = None
        if ok.sum() > 2 and np.std(a[ok, i]) > 1e-12 and np.std(b[ok, i]) > 1e-12:
            corr = round(float(np.corrcoef(a[ok, i], b[ok, i])[0, 1]), 4)
        out[name] = {
            "rms": round(float(np.sqrt(np.mean(d**2))), 6) if d.size else None,
            "max": round(float(np.max(np.abs(d))), 6) if d.size else None,
            "corr": corr,
        }
    return out


def summarize(result: ReplayResult, policy: dict[str, Any], estimator: str) -> dict[str, Any]:
    rows, rec = result.rows, result.recording
    use = [r for r in rows if r.compared]

    def stack(attr: str) -> F:
        return np.array([getattr(r, attr) for r in use]).reshape(-1, 6)

    return {
        "cycles": len(rows),
        "compared": len(use),
        "held_cycles_skipped": result.held,
        "late_cycles_not_compared": result.late,
        "perception_failed": sum(not r.perception_valid for r in rows),
        "replayed_vs_recorded": _axis_stats(stack("replayed"), stack("recorded")),
        "replayed_sent_vs_sent": _axis_stats(stack("replayed_sent"), stack("sent")),
        "obs_max_abs_diff": {k: round(v, 7) for k, v in sorted(result.obs_diff.items())},
        "policy": policy,
        "estimator": estimator,
        "recording": {
            "path": str(rec.path),
            "cycles": len(rec),
            "complete": rec.complete,
            "cut_bytes": rec.cut_bytes,
            "policy": rec.meta.get("policy"),
            "started_utc": rec.meta.get("started_utc"),
            "camera": rec.meta.get("camera"),
            "arm": rec.meta.get("arm"),
            "scene": rec.meta.get("scene"),
            "end": rec.end,
        },
    }


def write_csv(path: Path, rows: list[ReplayRow]) -> None:
    head = ["t_s"]
    for group in ("sent", "recorded", "replayed", "replayed_sent"):
        head += [f"{group}_{a}" for a in AXES]
    head += ["perception_valid", "error_est_deg", "truth_error_deg", "obs_max_diff", "compared"]
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(head)
        for r in rows:
            vec = np.concatenate([r.sent, r.recorded, r.replayed, r.replayed_sent])
            w.writerow(
                [f"{r.t_s:.4f}", *(f"{v:.6g}" for v in vec), int(r.perception_valid)]
                + [f"{r.error_est_deg:.4g}", f"{r.truth_error_deg:.4g}"]
                + [f"{r.obs_max_diff:.3g}", int(r.compared)]
            )


def plot(path: Path, rows: list[ReplayRow], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([r.t_s for r in rows])
    fig, axes = plt.subplots(6, 1, figsize=(9, 11), sharex=True)
    for i, (ax, name) in enumerate(zip(axes, AXES, strict=True)):
        unit = "m/s" if i < 3 else "rad/s"
        ax.plot(t, [r.sent[i] for r in rows], "k-", lw=1.6, label="sent")
        ax.plot(t, [r.recorded[i] for r in rows], "C0--", lw=1, label="recorded command")
        ax.plot(t, [r.replayed[i] for r in rows], "C3-", lw=1, label="replayed command")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8, ncol=3)
    axes[0].set_title(title, fontsize=9)
    axes[-1].set_xlabel("t [s] (recording)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def table(summary: dict[str, Any]) -> str:
    """The short summary table the command prints."""
    lines = [f"{'axis':<5} {'rms':>10} {'max':>10} {'corr':>7}   (replayed - recorded command)"]
    for name, s in summary["replayed_vs_recorded"].items():
        corr = "-" if s["corr"] is None else f"{s['corr']:.3f}"
        rms = "-" if s["rms"] is None else f"{s['rms']:.2e}"
        mx = "-" if s["max"] is None else f"{s['max']:.2e}"
        lines.append(f"{name:<5} {rms:>10} {mx:>10} {corr:>7}")
    lines.append(
        f"cycles {summary['cycles']} (compared {summary['compared']}), perception failed "
        f"{summary['perception_failed']}, held skipped {summary['held_cycles_skipped']}"
    )
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="inspect-env replay",
        formatter_class=HelpFormatter,
        description="Run a policy's perception and controller offline on a recording made by "
        "`inspect-env bridge ... --record DIR`; report what it would have commanded against "
        "what was sent (replay.csv, summary.json, replay.png; docs/deploy.md, Replay).",
    )
    p.add_argument("recording", metavar="DIR", help="the recording directory")
    p.add_argument(
        "--policy",
        required=True,
        help="admittance | admittance-rangecal | admittance-curvature | PATH.zip | module:attr",
    )
    add_env_options(p, "estimator")
    p.add_argument("--out", default=None, help="output folder (default results/replay-<time>/)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from inspect_env.training.policies import resolve_policy

    stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    out = Path(args.out or f"results/replay-{stamp}")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        print(
            f"inspect-env replay: {out} is not an empty folder: choose a new --out", file=sys.stderr
        )
        return 2
    try:
        resolved = resolve_policy(args.policy)
        if problem := resolved.camera_problem():  # the recording's frames are a camera's
            raise InspectEnvError(problem)
        rec = read_recording(args.recording)
        check_recording(rec)
        policy = resolved.make(None, 1.0 / int(rec.meta.get("fps") or 30))
        result = replay(rec, policy, args.estimator, resolved.needs_image)
    except InspectEnvError as exc:
        print(f"inspect-env replay: {exc}", file=sys.stderr)
        return 2
    if not result.rows:
        print(f"inspect-env replay: {rec.path}: no cycle with a new frame", file=sys.stderr)
        return 2
    prov = {"spec": resolved.spec, "description": resolved.description}
    summary = summarize(result, {**prov, "details": resolved.details}, args.estimator)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "replay.csv", result.rows)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    plot(out / "replay.png", result.rows, f"{args.policy} on {rec.path.name}")
    if not rec.complete:
        why = f"{rec.cut_bytes} bytes of a cycle cut short" if rec.cut_bytes else "no end.json"
        print(
            f"inspect-env replay: {rec.path} was cut short ({why}): replayed its {len(rec)} "
            "complete cycles",
            file=sys.stderr,
        )
    print(table(summary))
    print(f"wrote {out}/replay.csv, summary.json, replay.png")
    return 0
