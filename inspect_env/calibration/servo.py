"""Fit the arm's speedL response per camera axis: dead time, gain, first-order time constant.

Model, per axis ``j`` of the camera twist (the TCP is the camera; linear [m/s], angular
[rad/s]): the simulated arm with its nominal servo (``robot/servo.py``: speedL ramp at the
acceleration the bridge sent, damped IK, joint speed and acceleration limits, joint servos) is
driven with the recorded commands at their recorded times, from the recorded start pose: its
camera twist is the reference ``r(t)`` (:func:`reference_response`). The arm's measured
response is fitted as::

    y(t) = K * lag_tau(r)(t - L)

``L`` the dead time [s] the arm adds to the sim (network, controller, servo), ``K`` its gain
(executed / commanded), ``tau`` its extra first-order time constant [s]: exactly what
``ServoConfig``'s ``latency_s``, ``velocity_gain`` and ``time_constant_s`` add to the sim, so
the fit is what the sim and the twin must play to respond as the arm did. (A model of the
ramp alone left the sim's own dynamics in the fit: docs/deploy.md.)

Data (:func:`load_servo_data`): a recording (``--record DIR``: the dense RTDE samples, about
250 Hz, are the response) or a bridge log (JSON lines: one state per cycle, 30 Hz, coarser).
Command times are turned into the controller's clock with the offset ``min(monotonic -
controller stamp)`` over the samples within ``OFFSET_WINDOW_S`` of each command (a sample is
never older than its stamp; the minimum is the offset plus the shortest transport, which
belongs to the dead time anyway), over the samples read in the ``OFFSET_WINDOW_S`` before
each command. A local minimum, not one for the whole run: the twin's clock skips ticks when
its host is starved, so its offset to ours creeps, in steps; a real controller's clock does
not.

Fit (:func:`fit_axis`): a grid over ``(L, tau)`` with ``K`` solved in closed form, then
Gauss-Newton on all three; standard errors from the Jacobian, widened for the residual's
lag-1 autocorrelation ``rho`` by ``sqrt((1 + rho) / (1 - rho))`` (the samples are not
independent). An axis whose command hardly changes, or whose fit leaves the parameters
undetermined, raises :class:`ServoCalibrationError`: no numbers from a fit that cannot
identify the response.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from inspect_env.core.errors import InspectEnvError
from inspect_env.core.frames import pose_to_T

F = NDArray[np.float64]
AXES = ("vx", "vy", "vz", "wx", "wy", "wz")
MIN_EDGES = 8  # command steps of at least a quarter of the axis' largest level
MIN_LEVEL = (0.002, 0.002)  # smallest useful excitation [m/s], [rad/s]
MAX_LATENCY_S, MAX_TAU_S = 0.25, 0.25
OFFSET_WINDOW_S = 0.05
# ServoConfig.latency_s takes effect one servo step late (its queue is read after the step's
# clock advances: latency_s = 0.002 acts as 0): the fitted delay plus this is its latency_s.
SERVO_QUEUE_S = 0.002


class ServoCalibrationError(InspectEnvError):
    """The data cannot identify the servo's response (no excitation, too little, no motion)."""


@dataclass(frozen=True)
class ServoData:
    """Commands ``u`` (n, 6) from times ``t_cmd_s`` and measured camera twists ``y`` (m, 6) at
    ``t_s``, both on our monotonic clock [s], in the camera frame; ``accel`` the
    speedL acceleration [m/s^2, rad/s^2]; ``q0`` the joint angles at the start [rad];
    ``source`` what it was read from."""

    t_cmd_s: F
    u: F
    t_s: F
    y: F
    accel: float
    source: str
    q0: F | None = None


@dataclass(frozen=True)
class AxisFit:
    """One axis' fit: values, standard errors, the residual's RMS and its ratio to the
    response's RMS, and how many samples and command edges it used."""

    axis: str
    latency_s: float
    gain: float
    time_constant_s: float
    latency_std_s: float
    gain_std: float
    time_constant_std_s: float
    residual_rms: float
    residual_ratio: float
    n_samples: int
    n_edges: int

    def as_dict(self) -> dict[str, Any]:
        return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


def _cam(R_base_cam: F, twist_base: F) -> F:
    return np.concatenate([R_base_cam.T @ twist_base[:3], R_base_cam.T @ twist_base[3:]])


def forward_min(mono_s: F, offset_s: F, window_s: float = OFFSET_WINDOW_S) -> F:
    """For each sample (sorted by ``mono_s``), the smallest ``offset_s`` of the samples read
    in the ``window_s`` after it, itself included (module docstring)."""
    hi = np.searchsorted(mono_s, mono_s + window_s, side="right")
    return np.array([offset_s[i:j].min() for i, j in enumerate(hi)])


def _commands(cycles: list[dict[str, Any]]) -> tuple[F, F]:
    """The speedL (and speedStop: zero) commands as sent: times (our monotonic clock) [s] and
    camera twists (n, 6)."""
    t, u = [], []
    for c in cycles:
        sent = c.get("sent") or c.get("command", {}).get("sent") or {}
        if sent.get("kind") == "speedL":
            t.append(sent["t_s"])
            u.append(sent["twist_cam"])
        elif sent.get("kind") == "speedStop":
            t.append(sent["t_s"])
            u.append([0.0] * 6)
    if not t:
        raise ServoCalibrationError(
            "nothing was sent in this run (a dry run, or stopped before its first command): "
            "record a run of `inspect-env bridge --policy excitation`"
        )
    return np.asarray(t), np.asarray(u, dtype=float)


def _check_arm(model: Any, where: Path) -> None:
    """Refuse a run recorded on another robot model than the sim's UR5e (the fit drives the
    UR5e's kinematics and servo from the recorded joints); a run that does not name its model
    (an older recording, an arm whose dashboard does not say) is taken as one."""
    from inspect_env.real.arm import robot_model

    named = robot_model(str(model or ""))
    if named is not None and named not in ("UR5", "UR5e"):
        raise ServoCalibrationError(
            f"{where}: recorded on a {named}, and the sim is a UR5e: its servo cannot be "
            "fitted to another arm"
        )


def load_servo_data(path: str | Path) -> ServoData:
    """Commands and response from a recording directory or a bridge log (JSON lines)."""
    p = Path(path)
    if p.is_dir():
        return _from_recording(p)
    if p.is_file():
        return _from_log(p)
    raise ServoCalibrationError(f"{p}: no such recording directory or log file")


def _from_recording(d: Path) -> ServoData:
    from inspect_env.real.recording import read_recording

    rec = read_recording(d)
    _check_arm(rec.meta.get("arm", {}).get("model"), d)
    samples = np.array([s for c in rec.cycles for s in c["samples"]], dtype=float)
    if samples.size == 0:
        raise ServoCalibrationError(f"{d}: the recording holds no RTDE samples")
    samples = samples[np.argsort(samples[:, 0])]
    t_s = samples[:, 1] + forward_min(samples[:, 0], samples[:, 0] - samples[:, 1])
    read_s = rec.column("rtde", "read_s")
    poses = rec.column("rtde", "tcp_pose_base")
    k = np.clip(np.searchsorted(read_s, samples[:, 0]), 0, len(poses) - 1)
    Rs = [pose_to_T(poses[i])[:3, :3] for i in range(len(poses))]
    y = np.array([_cam(Rs[i], row[2:]) for i, row in zip(k, samples, strict=True)])
    t_cmd, u = _commands([c.record for c in rec.cycles])
    accel = float(rec.meta.get("accel") or rec.meta.get("limits", {}).get("accel_max", 1.0))
    return ServoData(t_cmd, u, t_s, y, accel, str(d), rec.column("rtde", "q")[0])


def _log_lines(path: Path) -> list[Any]:
    """The records of a bridge log; a last line cut short (the bridge killed while writing
    it: no newline, not JSON) is dropped, as a recording reads to its last complete cycle."""
    try:
        text = path.read_text()
    except UnicodeDecodeError as exc:
        raise ServoCalibrationError(f"{path}: not a bridge log (JSON lines): {exc}") from exc
    rows = [x for x in text.splitlines() if x.strip()]
    if rows and not text.endswith("\n"):
        try:
            json.loads(rows[-1])
        except ValueError:
            rows.pop()
    try:
        return [json.loads(x) for x in rows]
    except ValueError as exc:
        raise ServoCalibrationError(f"{path}: not a bridge log (JSON lines): {exc}") from exc


def _from_log(path: Path) -> ServoData:
    lines = _log_lines(path)
    cycles = [r for r in lines if isinstance(r, dict) and "cycle" in r and "obs" in r]
    if not cycles:
        raise ServoCalibrationError(f"{path}: no cycle records (not a bridge log, or empty)")
    stamp = np.array([c["obs"]["stamp_s"] for c in cycles], dtype=float)
    mono = np.array([c["mono_s"] for c in cycles], dtype=float)
    y = np.array(
        [
            _cam(
                pose_to_T(c["obs"]["tcp_pose_base"])[:3, :3], np.asarray(c["obs"]["tcp_twist_base"])
            )
            for c in cycles
        ]
    )
    start = next((r for r in lines if isinstance(r, dict) and r.get("event") == "start"), {})
    _check_arm(start.get("arm"), path)
    accel = float(start.get("limits", {}).get("accel_max", 1.0))
    t_cmd, u = _commands(cycles)
    # one state per cycle, read before the policy ran: the cycle's end bounds its read time
    t_s = stamp + forward_min(mono, mono - stamp, 0.5)
    q0 = np.asarray(cycles[0]["obs"].get("q", []), dtype=float)
    return ServoData(t_cmd, u, t_s, y, accel, str(path), q0 if q0.size == 6 else None)


@dataclass(frozen=True)
class Reference:
    """The nominal sim's response: camera twists ``twist`` (m, 6) after steps ending at
    ``grid_s`` (our clock [s]); ``quantisation_s``: how much later than recorded the sim
    applied the commands on average (its 2 ms step), added back to the fitted dead time."""

    grid_s: F
    twist: F
    quantisation_s: float


def reference_response(data: ServoData, dt_s: float = 0.002) -> Reference:
    """The nominal simulated arm driven by ``data``'s commands (module docstring)."""
    from inspect_env.real.supervisor import twist_cam_to_base
    from inspect_env.robot.model import set_joint_positions
    from inspect_env.twin.mujoco_backend import MujocoTwinBackend, TwinSceneConfig

    arm = MujocoTwinBackend(TwinSceneConfig(servo_latency_s=0.0, servo_gain=1.0))
    sim = arm.sim
    for g in arm.env.scene.geoms.values():  # the arm alone: no surface to touch or stop at
        sim.model.geom_contype[g] = sim.model.geom_conaffinity[g] = 0
    if data.q0 is not None:
        set_joint_positions(sim.model, sim.data, sim.idx, data.q0)
    t0 = data.t_cmd_s[0] - 0.2
    n = int(np.ceil((max(data.t_s[-1], data.t_cmd_s[-1]) + 0.5 - t0) / dt_s))
    grid = t0 + dt_s * np.arange(1, n + 1)
    out = np.empty((n, 6))
    k, late = 0, []
    for i, t in enumerate(grid):
        while k < len(data.t_cmd_s) and data.t_cmd_s[k] <= t - dt_s + 1e-9:
            pose = arm.state().actual_TCP_pose
            arm.speed_l(twist_cam_to_base(data.u[k], pose), data.accel)
            late.append(t - dt_s - data.t_cmd_s[k])
            k += 1
        arm.step(dt_s)
        st = arm.state()
        out[i] = _cam(pose_to_T(st.actual_TCP_pose)[:3, :3], st.actual_TCP_speed)
    return Reference(grid, out, float(np.mean(late)) if late else 0.0)


def _lag(x: F, tau: float, dt_s: float) -> F:
    """First-order lag of ``x`` sampled every ``dt_s`` (exact for a held input)."""
    if tau <= 1e-6:
        return x
    alpha = math.exp(-dt_s / tau)
    out = np.empty_like(x)
    y, b = 0.0, 1.0 - alpha
    for i, v in enumerate(x.tolist()):
        y = alpha * y + b * v
        out[i] = y
    return out


@dataclass(frozen=True)
class _Axis:
    grid_s: F
    base: F  # the reference response of this axis on grid_s
    t_s: F
    y: F

    def model(self, latency_s: float, tau_s: float) -> F:
        z = _lag(self.base, tau_s, self.grid_s[1] - self.grid_s[0])
        return np.interp(self.t_s - latency_s, self.grid_s, z, left=0.0)


def _prepare(data: ServoData, j: int, ref: Reference) -> tuple[_Axis, int]:
    u = data.u[:, j]
    level = float(np.max(np.abs(u)))
    floor = MIN_LEVEL[0] if j < 3 else MIN_LEVEL[1]
    edges = int(np.sum(np.abs(np.diff(u)) >= 0.25 * level)) if level > 0 else 0
    if level < floor or edges < MIN_EDGES:
        unit = "m/s" if j < 3 else "rad/s"
        raise ServoCalibrationError(
            f"axis {AXES[j]}: no excitation (largest command {level:.4f} {unit}, {edges} steps; "
            f"need >= {floor} {unit} and >= {MIN_EDGES} steps): record a run of "
            "`inspect-env bridge --policy excitation`, not a normal run"
        )
    active = np.flatnonzero(u != 0)
    t0 = data.t_cmd_s[active[0]] - 0.5
    t1 = data.t_cmd_s[min(active[-1] + 1, len(u) - 1)] + 1.0
    keep = (data.t_s >= t0) & (data.t_s <= t1)
    grid, r = ref.grid_s, ref.twist
    near = (grid >= t0 - MAX_LATENCY_S - 0.1) & (grid <= t1 + 0.01)
    return _Axis(grid[near], r[near, j], data.t_s[keep], data.y[keep, j]), edges


def _gain(m: F, y: F) -> float:
    mm = float(m @ m)
    return float(m @ y) / mm if mm > 0 else 0.0


def _grid_search(ax: _Axis) -> tuple[float, float]:
    best = (math.inf, 0.0, 0.0)
    taus = np.concatenate([[0.0], np.geomspace(0.002, MAX_TAU_S, 28)])
    lats = np.arange(0.0, MAX_LATENCY_S, 0.002)
    dt = ax.grid_s[1] - ax.grid_s[0]
    for tau in taus:
        z = _lag(ax.base, float(tau), dt)
        for lat in lats:
            m = np.interp(ax.t_s - lat, ax.grid_s, z, left=0.0)
            k = _gain(m, ax.y)
            sse = float(np.sum((ax.y - k * m) ** 2))
            if sse < best[0]:
                best = (sse, float(lat), float(tau))
    return best[1], best[2]


def fit_axis(data: ServoData, j: int, ref: Reference | None = None) -> AxisFit:
    """Fit axis ``j`` (module docstring) against the reference response ``ref`` (computed if
    not given); ``ServoCalibrationError`` if it cannot be identified."""
    ref = ref if ref is not None else reference_response(data)
    ax, edges = _prepare(data, j, ref)
    lat, tau = _grid_search(ax)
    p = np.array([lat, tau, _gain(ax.model(lat, tau), ax.y)])

    def resid(q: F) -> F:
        return ax.y - q[2] * ax.model(q[0], max(q[1], 0.0))

    steps = np.array([2e-4, 2e-4, 1e-4])
    for _ in range(12):  # Gauss-Newton from the grid's best point
        r = resid(p)
        J = np.column_stack([(resid(p + e) - r) / e[i] for i, e in enumerate(np.diag(steps))])
        dp, *_ = np.linalg.lstsq(-J, r, rcond=None)
        p = p + dp
        p[0] = min(max(p[0], 0.0), MAX_LATENCY_S)
        p[1] = min(max(p[1], 0.0), MAX_TAU_S)
        if np.all(np.abs(dp) < steps * 0.05):
            break
    r = resid(p)
    J = np.column_stack([(resid(p + e) - r) / e[i] for i, e in enumerate(np.diag(steps))])
    n = len(r)
    s2 = float(r @ r) / max(n - 3, 1)
    rho = float(np.clip(np.corrcoef(r[:-1], r[1:])[0, 1], 0.0, 0.99)) if n > 3 else 0.0
    try:
        cov = np.linalg.inv(J.T @ J) * s2 * (1 + rho) / (1 - rho)
    except np.linalg.LinAlgError as exc:
        raise ServoCalibrationError(f"axis {AXES[j]}: the fit is singular ({exc})") from exc
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    y_rms = float(np.sqrt(np.mean(ax.y**2)))
    latency = float(p[0]) + ref.quantisation_s + SERVO_QUEUE_S
    fit = AxisFit(
        AXES[j], latency, float(p[2]), float(max(p[1], 0.0)), float(std[0]), float(std[2]),
        float(std[1]), float(np.sqrt(s2)), float(np.sqrt(s2)) / max(y_rms, 1e-12), n, edges,
    )  # fmt: skip
    _check_identified(fit)
    return fit


def _check_identified(fit: AxisFit) -> None:
    problems = []
    if not 0.3 < fit.gain < 2.0:
        problems.append(f"gain {fit.gain:.3f} (the arm hardly followed the command)")
    if fit.gain_std > 0.05 * abs(fit.gain):
        problems.append(f"gain uncertain ({fit.gain_std:.3f})")
    if fit.latency_std_s > 0.01:
        problems.append(f"dead time uncertain ({fit.latency_std_s * 1e3:.1f} ms)")
    if fit.residual_ratio > 0.5:
        problems.append(f"residual {fit.residual_ratio:.0%} of the response")
    if problems:
        raise ServoCalibrationError(
            f"axis {fit.axis}: the response cannot be identified: {'; '.join(problems)}"
        )


def fit_servo(data: ServoData) -> dict[str, Any]:
    """Every axis fitted, and the inverse-variance mean of each parameter over the axes that
    were identified: the ``servo`` block of a calibration file. An axis without excitation
    raises (the run was not an excitation run); an excited axis whose fit is undetermined (on a
    loaded PC the twin's timing jitters by tens of ms) is listed in ``not_identified`` and left
    out; none identified raises."""
    ref = reference_response(data)
    fits, failed = [], {}
    for j in range(6):
        try:
            fits.append(fit_axis(data, j, ref))
        except ServoCalibrationError as exc:
            if "no excitation" in str(exc):
                raise
            failed[AXES[j]] = str(exc)
    if not fits:
        raise ServoCalibrationError("no axis could be identified: " + "; ".join(failed.values()))
    out: dict[str, Any] = {}
    for name, std in (
        ("latency_s", "latency_std_s"),
        ("gain", "gain_std"),
        ("time_constant_s", "time_constant_std_s"),
    ):
        out[name], out[std] = _pooled(
            [getattr(f, name) for f in fits], [getattr(f, std) for f in fits]
        )
    out["residual_ratio"] = round(max(f.residual_ratio for f in fits), 4)
    out["per_axis"] = {f.axis: f.as_dict() for f in fits}
    out["not_identified"] = failed
    out["source"] = data.source
    return out


def _pooled(values: list[float], stds: list[float]) -> tuple[float, float]:
    w = 1.0 / np.maximum(np.asarray(stds), 1e-9) ** 2
    mean = float(np.sum(w * np.asarray(values)) / np.sum(w))
    # axes that disagree beyond their errors widen it (Birge ratio)
    chi2 = float(np.sum(w * (np.asarray(values) - mean) ** 2)) / max(len(values) - 1, 1)
    return round(mean, 6), round(float(1.0 / math.sqrt(np.sum(w))) * max(1.0, math.sqrt(chi2)), 6)
