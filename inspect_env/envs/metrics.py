"""Episode metrics as pure functions of recorded series, and summaries.

Samples: ``t_s[k]`` [s] from the episode start, ``error_deg[k]`` the true error (sim ground
truth: the angle between the optical axis and -n at the optical-axis hit point) [deg]; a sample
is NaN when the optical axis misses the surface.

Definitions (used everywhere: harness, report, tests):

- ``final_error_deg``: mean of the last ``FINAL_SAMPLES`` = 10 samples (the paper's measure);
  NaN if any of them is NaN (the axis left the surface: the episode failed).
- ``convergence_time_s``: the first sample time after which every sample stays <= 1.0 deg to the
  end of the episode. A NaN sample counts as outside the band. ``t_s[0]`` if all samples are in
  the band; ``inf`` if the last sample is outside (never converged; JSON ``null``).
- ``overshoot_deg``: ``max(0, -min_t e(t) . e0_hat)`` [deg], with ``e(t)`` the error rotation
  vector in the BASE frame (it does not roll with the camera; :func:`error_vector_base`) and
  ``e0_hat`` the unit axis of the first non-zero sample. 0 if the episode starts aligned.
- ``peak_linear_speed_mps``, ``peak_angular_speed_radps``: maxima of the camera's measured speeds.
- ``saturated_time_s``: number of control steps with ``|tau| = tau_max`` times ``ctrl_dt_s``
  (NaN when the policy has no torque, a pure learned policy).
- ``success``: not terminated (no collision, lost view, joint limit, workspace exit),
  ``final_error_deg <= SUCCESS_ERROR_DEG`` (1.0 deg, the convergence band) and
  ``peak_linear_speed_mps <= v_max * (1 + SPEED_TOLERANCE)`` (5 %: the servo's tracking ripple).
  A scenario may judge a different error (scan: the tracking error, see :func:`tracking_error_deg`)
  and may also ask the camera to follow the operator: ``follow_ratio >= min_follow_ratio``
  (scan*: 0.5, part-scan: 0.25, ``scene.scenarios``; judge version 2, :data:`JUDGE_VERSION`).

While tracking (scanning: the window of :func:`tracking_start`, from the end of the initial
convergence): ``tracking_p95_error_deg`` the 95th percentile of the error (a NaN sample counts
as 90 deg), ``within_1deg_share`` / ``within_2deg_share`` the share of samples within 1 / 2 deg,
``standoff_error_mm`` the mean of ``|s(t) - s(0)|`` (``s`` the distance along the optical axis
to the surface, ``s(0)`` the episode's start standoff), ``operator_tracking_mps`` the mean of
the env's ``operator_tracking`` reward term, ``|v_xy - u_xy| + |w_z - u_wz| s(0)`` between the
operator's command ``u`` at ``t_k`` and the camera twist measured at ``t_{k+1}`` (that command
executed), camera frame.

Following (scanning, the same window): ``follow_ratio`` the share of the operator's commanded
lateral path that the camera travelled along the command,
``sum_k v_{k+1,xy} . u_hat_{k,xy} / sum_k |u_{k,xy}|`` (the camera's measured velocity at
``t_{k+1}`` projected on the direction of the command at ``t_k``, camera frame): 1 when the
camera goes with the operator, 0 when it holds still or moves across the command, negative
against it. Roll is left out. NaN when the operator commanded less than
``FOLLOW_MIN_PATH_M`` (1 cm) of lateral path in the window (nothing to follow) or the trace
lacks the twists; a NaN ratio is not judged.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from inspect_env.core.errors import ConfigError

F = NDArray[np.float64]
FINAL_SAMPLES = 10
BAND_DEG = 1.0
SUCCESS_ERROR_DEG = 1.0
SPEED_TOLERANCE = 0.05
FOLLOW_MIN_PATH_M = 0.01
# the success rule's version, recorded in results.json: 1 (no key) judged scanning on the
# tracking error, the speed and termination; 2 adds the following condition (follow_ratio)
JUDGE_VERSION = 2


def _series(x: ArrayLike, name: str) -> F:
    arr = np.asarray(x, dtype=float).reshape(-1)
    if arr.size == 0:
        raise ConfigError(f"{name} is empty: an episode needs at least one sample")
    return arr


def final_error_deg(error_deg: ArrayLike, n: int = FINAL_SAMPLES) -> float:
    """Mean of the last ``n`` samples [deg] (fewer if shorter); NaN if any of them is NaN."""
    e = _series(error_deg, "error_deg")
    return float(np.mean(e[-n:]))


def convergence_time_s(t_s: ArrayLike, error_deg: ArrayLike, band_deg: float = BAND_DEG) -> float:
    """First time [s] after which ``error_deg`` stays <= ``band_deg`` to the end (module doc)."""
    t, e = _series(t_s, "t_s"), _series(error_deg, "error_deg")
    if t.shape != e.shape:
        raise ConfigError(f"t_s and error_deg differ in length: {t.size} vs {e.size}")
    outside = np.nonzero(~(e <= band_deg))[0]  # NaN is outside
    if outside.size == 0:
        return float(t[0])
    if outside[-1] == e.size - 1:
        return math.inf
    return float(t[outside[-1] + 1])


def error_vector_base(z_base: ArrayLike, n_base: ArrayLike) -> F:
    """Error rotation vectors (k, 3) [rad] in the base frame: ``angle * unit(z x (-n))``.

    ``z_base`` (k, 3): the true optical axis; ``n_base`` (k, 3): the true surface normal (toward
    the camera), both in base. Rows with a NaN normal give NaN; an exactly aligned row gives 0.
    """
    z = np.atleast_2d(np.asarray(z_base, dtype=float))
    n = np.atleast_2d(np.asarray(n_base, dtype=float))
    z = z / np.linalg.norm(z, axis=1, keepdims=True)
    target = -n / np.linalg.norm(n, axis=1, keepdims=True)
    axis = np.cross(z, target)
    s = np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.arctan2(s, np.sum(z * target, axis=1, keepdims=True))
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = np.where(s > 1e-12, axis / s, 0.0)
    return np.where(np.isnan(angle), np.nan, unit * angle)


def overshoot_deg(error_base: ArrayLike) -> float:
    """``max(0, -min_t e(t) . e0_hat)`` [deg] of base-frame error vectors (k, 3) [rad]."""
    e = np.atleast_2d(np.asarray(error_base, dtype=float))
    norms = np.linalg.norm(e, axis=1)
    first = np.nonzero(np.isfinite(norms) & (norms > 1e-12))[0]
    if first.size == 0:
        return 0.0
    e0_hat = e[first[0]] / norms[first[0]]
    proj = e @ e0_hat
    if not np.any(np.isfinite(proj)):
        return 0.0
    return float(np.degrees(max(0.0, -float(np.nanmin(proj)))))


def peak(values: ArrayLike) -> float:
    """Largest finite value (NaN if there is none)."""
    v = np.asarray(values, dtype=float)
    finite = v[np.isfinite(v)]
    return float(finite.max()) if finite.size else math.nan


def saturated_time_s(saturated: ArrayLike, ctrl_dt_s: float) -> float:
    """Time [s] the torque was at ``tau_max``: saturated control steps times ``ctrl_dt_s``."""
    return float(np.count_nonzero(np.asarray(saturated, dtype=bool)) * ctrl_dt_s)


def tracking_start(t_s: ArrayLike, error_deg: ArrayLike, band_deg: float = BAND_DEG) -> int:
    """Index of the first sample while tracking: the first in the band (the initial
    convergence), or the middle of the episode if it never enters the band."""
    t, e = _series(t_s, "t_s"), _series(error_deg, "error_deg")
    inside = np.nonzero(e <= band_deg)[0]
    return int(inside[0]) if inside.size else int(np.searchsorted(t, 0.5 * (t[0] + t[-1])))


def tracking_error_deg(t_s: ArrayLike, error_deg: ArrayLike, band_deg: float = BAND_DEG) -> float:
    """Mean error [deg] while tracking: from the first sample in the band (the initial
    convergence) to the end; over the second half of the episode if it never enters the band.
    NaN samples count as missing (``nanmean``); NaN if no sample is finite."""
    window = _series(error_deg, "error_deg")[tracking_start(t_s, error_deg, band_deg) :]
    return float(np.nanmean(window)) if np.any(np.isfinite(window)) else math.nan


MISSING_ERROR_DEG = 90.0  # a sample whose optical axis misses the surface, in percentiles


def tracking_metrics(trace: EpisodeTrace) -> dict[str, float]:
    """The while-tracking metrics of the module docstring (NaN where the trace lacks the
    standoff or the twists)."""
    k0 = tracking_start(trace.t_s, trace.error_deg)
    e = trace.error_deg[k0:]
    e_full = np.where(np.isfinite(e), e, MISSING_ERROR_DEG)
    out = {
        "tracking_p95_error_deg": float(np.percentile(e_full, 95)),
        "within_1deg_share": float(np.mean(e <= 1.0)),
        "within_2deg_share": float(np.mean(e <= 2.0)),
        "standoff_error_mm": math.nan,
        "operator_tracking_mps": math.nan,
    }
    s = trace.standoff_m
    if s.size == trace.t_s.size and math.isfinite(s[0]):
        dev = np.abs(s[k0:] - s[0])
        if np.any(np.isfinite(dev)):
            out["standoff_error_mm"] = 1e3 * float(np.nanmean(dev))
    n = trace.t_s.size
    if trace.twist_cam.shape == (n, 6) and trace.operator_cmd.shape == (n, 6) and n > k0 + 1:
        u, tw = trace.operator_cmd[k0:-1], trace.twist_cam[k0 + 1 :]
        lateral = np.linalg.norm(tw[:, :2] - u[:, :2], axis=1)
        ref = s[0] if s.size == n and math.isfinite(s[0]) else 0.0
        out["operator_tracking_mps"] = float(np.mean(lateral + np.abs(tw[:, 5] - u[:, 5]) * ref))
    return out


def follow_ratio(trace: EpisodeTrace, ctrl_dt_s: float) -> float:
    """Share of the operator's commanded lateral path the camera travelled along it, while
    tracking (module docstring); NaN with under ``FOLLOW_MIN_PATH_M`` commanded or no twists."""
    n = trace.t_s.size
    k0 = tracking_start(trace.t_s, trace.error_deg)
    if trace.twist_cam.shape != (n, 6) or trace.operator_cmd.shape != (n, 6) or n <= k0 + 1:
        return math.nan
    u, v = trace.operator_cmd[k0:-1, :2], trace.twist_cam[k0 + 1 :, :2]
    speed = np.linalg.norm(u, axis=1)
    moving = speed > 0.0
    if ctrl_dt_s * speed.sum() < FOLLOW_MIN_PATH_M:
        return math.nan
    along = np.sum(v[moving] * u[moving], axis=1) / speed[moving]
    return float(np.nan_to_num(along, nan=0.0).sum() / speed.sum())  # unmeasured: no travel


def speed_limit_mps(v_max_mps: float) -> float:
    """The success rule's bound on the peak linear speed [m/s]: ``v_max (1 + SPEED_TOLERANCE)``."""
    return v_max_mps * (1.0 + SPEED_TOLERANCE)


MISSES = ("terminated", "error", "speed", "follow")  # the parts of the rule, in its order


@dataclass(frozen=True)
class Judgement:
    """The success rule's verdict on one episode: ``missed``, the parts of the rule it missed
    (of ``MISSES``, in that order: terminated, the judged error over the threshold, the peak
    speed over the limit, not following the operator); a success misses none."""

    missed: tuple[str, ...]

    @property
    def success(self) -> bool:
        return not self.missed


def judgement(
    terminated: bool,
    error_deg: float,
    peak_linear_mps: float,
    v_max_mps: float,
    threshold_deg: float = SUCCESS_ERROR_DEG,
    follow: float = math.nan,
    min_follow: float | None = None,
) -> Judgement:
    """The success rule of the module docstring with what it missed (``error_deg``: the
    judged error [deg]; ``follow``: the episode's ``follow_ratio``, judged against
    ``min_follow`` where given and not NaN). The one judgement: an episode's ``success``
    (:func:`episode_metrics`) and the report's reasons (``evaluation.report``) both read it."""
    within = math.isfinite(error_deg) and error_deg <= threshold_deg
    slow = not peak_linear_mps > speed_limit_mps(v_max_mps)
    followed = min_follow is None or math.isnan(follow) or follow >= min_follow
    met = (not terminated, within, slow, followed)
    return Judgement(tuple(name for name, ok in zip(MISSES, met, strict=True) if not ok))


def rms_difference_deg(a_deg: ArrayLike, b_deg: ArrayLike) -> float:
    """RMS of ``a - b`` [deg] over the common length, NaN samples skipped."""
    a, b = np.asarray(a_deg, dtype=float), np.asarray(b_deg, dtype=float)
    n = min(a.size, b.size)
    d = a[:n] - b[:n]
    return float(np.sqrt(np.nanmean(d * d))) if n else math.nan


@dataclass(frozen=True)
class Summary:
    """Statistics over the finite values: mean, sample sd (ddof 1, as the paper's 1.5 s),
    median, 90th percentile (linear interpolation); ``n`` finite values, ``n_missing`` NaN/inf."""

    mean: float
    sd: float
    median: float
    p90: float
    n: int
    n_missing: int

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)


def summarise(values: ArrayLike) -> Summary:
    """:class:`Summary` of ``values`` (non-finite entries counted in ``n_missing``)."""
    v = np.asarray(values, dtype=float).reshape(-1)
    finite = v[np.isfinite(v)]
    n, missing = int(finite.size), int(v.size - finite.size)
    if n == 0:
        return Summary(math.nan, math.nan, math.nan, math.nan, 0, missing)
    sd = float(np.std(finite, ddof=1)) if n > 1 else math.nan
    return Summary(
        float(np.mean(finite)),
        sd,
        float(np.median(finite)),
        float(np.percentile(finite, 90)),
        n,
        missing,
    )


@dataclass(frozen=True)
class EpisodeTrace:
    """One episode's samples at ``t_k`` (state at ``t_k``, command issued at ``t_k``).

    Arrays (k,): ``t_s`` [s], ``error_deg`` [deg], ``torque_nm`` applied torque norm [N m] (NaN
    without an admittance controller, and on a terminal sample), ``saturated`` (bool),
    ``linear_speed_mps``, ``angular_speed_radps`` measured camera speeds, ``perception_valid``
    (bool); ``error_base`` (k, 3) [rad, base frame]. ``termination_reason``: "" if it ran to
    the end. Optional (empty if not recorded): ``standoff_m`` (k,) the distance along the
    optical axis to the surface [m] (NaN off the surface), ``twist_cam`` (k, 6) the measured
    camera twist and ``operator_cmd`` (k, 6) the operator's command [m/s, rad/s, cam frame],
    ``pose_world_cam`` (k, 7) the true camera pose in the world (``p`` [m], ``q`` w, x, y, z).
    """

    t_s: F
    error_deg: F
    torque_nm: F
    saturated: NDArray[np.bool_]
    linear_speed_mps: F
    angular_speed_radps: F
    perception_valid: NDArray[np.bool_]
    error_base: F
    termination_reason: str = ""
    standoff_m: F = field(default_factory=lambda: np.empty(0))
    twist_cam: F = field(default_factory=lambda: np.empty((0, 6)))
    operator_cmd: F = field(default_factory=lambda: np.empty((0, 6)))
    # (k, 7): the true camera pose in the world, position [m] and quaternion (w, x, y, z)
    pose_world_cam: F = field(default_factory=lambda: np.empty((0, 7)))

    @property
    def terminated(self) -> bool:
        return bool(self.termination_reason)


def episode_metrics(
    trace: EpisodeTrace,
    ctrl_dt_s: float,
    v_max_mps: float,
    judge: str = "final",
    threshold_deg: float = SUCCESS_ERROR_DEG,
    min_follow_ratio: float | None = None,
) -> dict:
    """The section-6 metrics of one episode and its success (``judge``: "final"/"tracking";
    ``min_follow_ratio``: the following condition, None: none). ``follow_ratio`` is recorded
    where the error judged is the tracking error (the static scenes' records are unchanged)."""
    final = final_error_deg(trace.error_deg)
    tracking = tracking_error_deg(trace.t_s, trace.error_deg)
    peak_v = peak(trace.linear_speed_mps)
    has_torque = bool(np.any(np.isfinite(trace.torque_nm)))
    judged = tracking if judge == "tracking" else final
    follow = follow_ratio(trace, ctrl_dt_s) if judge == "tracking" else math.nan
    ok = judgement(
        trace.terminated, judged, peak_v, v_max_mps, threshold_deg, follow, min_follow_ratio
    ).success
    return {
        "final_error_deg": final,
        "convergence_time_s": convergence_time_s(trace.t_s, trace.error_deg),
        "overshoot_deg": overshoot_deg(trace.error_base),
        "peak_linear_speed_mps": peak_v,
        "peak_angular_speed_radps": peak(trace.angular_speed_radps),
        "saturated_time_s": saturated_time_s(trace.saturated, ctrl_dt_s)
        if has_torque
        else math.nan,
        "tracking_error_deg": tracking,
        **tracking_metrics(trace),
        **({"follow_ratio": follow} if judge == "tracking" else {}),
        "success": ok,
    }


SUMMARY_KEYS = (
    "final_error_deg",
    "convergence_time_s",
    "overshoot_deg",
    "peak_linear_speed_mps",
    "peak_angular_speed_radps",
    "saturated_time_s",
    "tracking_error_deg",
    "tracking_p95_error_deg",
    "within_1deg_share",
    "within_2deg_share",
    "standoff_error_mm",
    "operator_tracking_mps",
    "follow_ratio",
    "rms_vs_1dof_deg",
    "convergence_rel_diff_1dof",
    "coverage_in_spec",  # part scans (evaluation.part_coverage); summarised where recorded
    "coverage_per_min",
)


def summarise_episodes(episodes: list[dict]) -> dict:
    """:class:`Summary` of every metric in ``SUMMARY_KEYS`` over episode records (dicts), the
    success count and rate (NaN with no episode)."""
    out: dict = {"n_episodes": len(episodes)}
    for key in SUMMARY_KEYS:
        if any(key in e for e in episodes):
            out[key] = summarise([e.get(key, math.nan) for e in episodes]).as_dict()
    n_ok = sum(bool(e["success"]) for e in episodes)
    out["n_success"] = n_ok
    out["success_rate"] = n_ok / len(episodes) if episodes else math.nan
    return out
