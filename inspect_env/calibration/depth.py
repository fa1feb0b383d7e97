"""Fit the D405 error model (``sensing/depth_noise.py``) to frames of a flat target.

Input: a static camera looking at a flat target (fronto-parallel is best), ``N >= 10`` frames
at each of several distances (a *stage*). Frames come from a ``.npz`` (``depth`` (N, H, W)
uint16, ``depth_scale`` [m/unit], ``fx, fy, cx, cy`` [px]; optional ``stage`` (N,) labels or
``distance_m`` (N,) true distances), a recording (``bridge --record DIR``) or a RealSense
recording (pyrealsense2 playback: a ROS1 ``.bag``, or the ROS2 ``.db3`` that librealsense
>= 2.56 records); frames are grouped into stages by their median depth where
no labels are given. Everything is done in disparity, where the model's terms live: with
``fB`` the focal length (848-wide pixels) times the baseline, a depth ``Z`` has the
disparity error ``e = fB (1/Z - 1/Z_ref)`` [px].

Per stage, on the target (pixels within 5 % of the stage's median depth, two pixels in from
its border), with ``k_mean`` each pixel's mean inverse depth over the frames:

- axial (i.i.d.) ``subpixel_px``: the variance of the difference of horizontal neighbours'
  residuals is ``2 s_a^2`` (the correlated term is smooth over 64 px: it cancels), less the
  depth unit's quantisation;
- correlated ``correlated_sigma_px``: the variance of 16 x 16 block means of the residuals is
  ``s_c^2 W_b + s_a^2 / 256``, ``W_b`` from the term's own bilinear weights
  (``depth_noise.correlated_weights``);
- bias ``bias_px`` (only with true distances): the mean of ``fB (1/Z - 1/Z_true)``; the
  sim's term is the spread of a per-episode offset, so the file's ``bias_sigma_px`` is this
  camera's ``|bias_px|``;
- holes: ``random_hole_fraction`` from isolated zero pixels (``f_iso / (1 - h)^4``, ``h`` the
  hole fraction), ``low_texture_fraction`` from the rest (``1 - (1 - h) / (1 - p)``);
- flying pixels ``flying_probability`` (only where the target's edge is in view): of the
  neighbour pairs across the edge (a jump > 2 %), the share with a pixel between the two sides
  (by more than the noise), divided by the chance a mixture lands there.

Residual statistics use every frame of a stage, corrected by ``N / (N - 1)`` for the mean taken
out. Terms not identified by the data are left out of the file and named in ``not_fitted``.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from inspect_env.core.constants import D405_BASELINE_M, D405_FX_848_PX
from inspect_env.core.errors import InspectEnvError
from inspect_env.core.intrinsics import Intrinsics
from inspect_env.sensing.depth_noise import NOISE_PRESETS, correlated_weights

F = NDArray[np.float64]
FB_PX_M = D405_FX_848_PX * D405_BASELINE_M  # disparity [848-wide px] times depth [m]
MIN_FRAMES = 10
BLOCK_PX = 16
TARGET_REL = 0.05  # the target: within 5 % of the stage's median depth
FLAT_REL = 0.01  # a flat target: plane-fit RMS residual below 1 % of the depth
# RealSense recordings (pyrealsense2 playback): ROS1 .bag (librealsense < 2.56 and the older
# RealSense Viewer) and ROS2 rosbag2 .db3 (what librealsense >= 2.56 records)
REALSENSE_SUFFIXES = (".bag", ".db3")
FOCAL_REL = 0.15  # a D405's focal length, within 15 % (units differ by a few %)


class DepthCalibrationError(InspectEnvError):
    """Frames that cannot calibrate the depth model (empty, truncated, no flat target,
    intrinsics that do not fit the frames, too few frames at a distance)."""


@dataclass(frozen=True)
class Stage:
    """Frames of one distance: ``depth`` (N, H, W) uint16, its ``depth_scale`` [m/unit],
    ``intrinsics``, the true distance ``distance_m`` (None: unknown)."""

    depth: NDArray[np.uint16]
    depth_scale: float
    intrinsics: Intrinsics
    distance_m: float | None = None


def parse_distances(text: str | None) -> list[float] | None:
    """``--distances 0.15,0.25`` as metres; ``DepthCalibrationError`` for anything else."""
    if not text:
        return None
    try:
        values = [float(x) for x in text.split(",")]
    except ValueError as exc:
        raise DepthCalibrationError(
            f"--distances must be metres, comma separated: {text!r}"
        ) from exc
    if not all(0 < v < 5 for v in values):
        raise DepthCalibrationError(f"--distances must lie in (0, 5) m, got {values}")
    return values


def _intrinsics(fx: float, fy: float, cx: float, cy: float, shape: tuple[int, ...]) -> Intrinsics:
    """The frames' intrinsics, refused where they cannot be a D405 stream of the frames' size:
    the principal point off the middle 40 % of the frame, or a focal length more than
    ``FOCAL_REL`` from the D405's at that width (``D405_FX_848_PX * w / 848``; the fit reads
    the disparity's scale from it). The usual cause: intrinsics of another resolution."""
    h, w = int(shape[-2]), int(shape[-1])
    fx_d405 = D405_FX_848_PX * w / 848
    centred = 0.3 * w <= cx <= 0.7 * w and 0.3 * h <= cy <= 0.7 * h
    focal = all(abs(f / fx_d405 - 1) <= FOCAL_REL for f in (fx, fy))
    if not (centred and focal):
        raise DepthCalibrationError(
            f"the intrinsics do not fit the {w}x{h} frames (fx={fx:g}, fy={fy:g}, cx={cx:g}, "
            f"cy={cy:g} px; a D405 at {w} px wide has fx about {fx_d405:.1f} px and the "
            "principal point near the centre): frames and intrinsics from different streams "
            "or resolutions?"
        )
    return Intrinsics(float(fx), float(fy), float(cx), float(cy), w, h)


def _from_npz(
    path: Path,
) -> tuple[NDArray[np.uint16], float, Intrinsics, NDArray | None, NDArray | None]:
    try:
        with np.load(path) as z:
            missing = [k for k in ("depth", "depth_scale", "fx", "fy", "cx", "cy") if k not in z]
            if missing:
                raise DepthCalibrationError(f"{path}: missing {missing} (see --help)")
            depth = np.asarray(z["depth"])
            labels = np.asarray(z["stage"]) if "stage" in z else None
            dist = np.asarray(z["distance_m"], dtype=float) if "distance_m" in z else None
            scale = float(z["depth_scale"])
            intr = [float(z[k]) for k in ("fx", "fy", "cx", "cy")]
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:  # truncated, not an npz
        raise DepthCalibrationError(f"{path}: not a readable .npz ({exc})") from exc
    if depth.ndim != 3 or depth.shape[0] == 0 or depth.dtype != np.uint16:
        raise DepthCalibrationError(
            f"{path}: depth must be (N, H, W) uint16 with N >= 1, got {depth.dtype} {depth.shape}"
        )
    return depth, scale, _intrinsics(*intr, depth.shape), labels, dist


def _from_recording(d: Path) -> tuple[NDArray[np.uint16], float, Intrinsics, None, None]:
    from inspect_env.real.recording import read_recording

    rec = read_recording(d)
    cam = rec.meta["camera"]
    if "D405" not in str(cam.get("model")):
        raise DepthCalibrationError(f"{d}: recorded with camera {cam.get('model')!r}, not a D405")
    for c in rec.cycles:
        if c["intrinsics"] != {k: cam[k] for k in c["intrinsics"]}:
            raise DepthCalibrationError(
                f"{d}: cycle {c['cycle']}'s intrinsics differ from meta.json"
            )
    depth = np.stack([c.depth for c in rec.cycles])
    intr = _intrinsics(cam["fx"], cam["fy"], cam["cx"], cam["cy"], depth.shape)
    return depth, rec.depth_scale, intr, None, None


def _from_bag(path: Path) -> tuple[NDArray[np.uint16], float, Intrinsics, None, None]:
    """The depth frames of a RealSense recording (``.bag`` or ``.db3``), its depth unit and
    intrinsics, played back by pyrealsense2 as fast as it reads; ``DepthCalibrationError`` for
    a file it cannot play (empty, cut short, not a recording), one without a depth stream or
    frames, or one of another camera than a D405."""
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        raise DepthCalibrationError(
            f"reading {path} needs pyrealsense2: pip install 'inspect-env[real]'"
        ) from exc
    kind = f"RealSense {path.suffix.lower()} recording"
    cfg, pipe = rs.config(), rs.pipeline()
    try:
        cfg.enable_device_from_file(str(path), repeat_playback=False)
        # Not in real time, before it starts: a playback started in real time drops the frames
        # its reader is late for, and set after pipe.start it came too late for the first ones
        # (a loaded CI machine read 8 of the first 10). resolve() opens the device start uses.
        cfg.resolve(rs.pipeline_wrapper(pipe)).get_device().as_playback().set_real_time(False)
        profile = pipe.start(cfg)
    except RuntimeError as exc:
        raise DepthCalibrationError(f"{path}: not a readable {kind} ({exc})") from exc
    try:
        device = profile.get_device()
        name = rs.camera_info.name
        model = device.get_info(name) if device.supports(name) else None
        if model is not None and "D405" not in model:
            raise DepthCalibrationError(f"{path}: recorded with camera {model!r}, not a D405")
        if device.as_playback().is_real_time():  # the device start opened is not resolve's
            raise DepthCalibrationError(f"{path}: the {kind} could not be played frame by frame")
        try:
            stream = profile.get_stream(rs.stream.depth).as_video_stream_profile()
        except RuntimeError as exc:
            raise DepthCalibrationError(f"{path}: no depth stream in the {kind}") from exc
        i = stream.get_intrinsics()
        scale = float(device.first_depth_sensor().get_depth_scale())
        frames = []
        while True:
            ok, fs = pipe.try_wait_for_frames(1000)
            if not ok:
                break
            frames.append(np.asanyarray(fs.get_depth_frame().get_data()).copy())
    finally:
        pipe.stop()
    if not frames:
        raise DepthCalibrationError(f"{path}: no depth frames in the {kind}")
    depth = np.stack(frames).astype(np.uint16)
    return depth, scale, _intrinsics(i.fx, i.fy, i.ppx, i.ppy, depth.shape), None, None


def load_frames(source: str | Path, distances_m: list[float] | None = None) -> list[Stage]:
    """The stages of ``source`` (module docstring), nearest first; ``distances_m`` (one per
    stage, nearest first) gives the true distances."""
    p = Path(source)
    if p.is_dir():
        depth, scale, intr, labels, dist = _from_recording(p)
    elif p.suffix == ".npz" and p.is_file():
        depth, scale, intr, labels, dist = _from_npz(p)
    elif p.suffix.lower() in REALSENSE_SUFFIXES and p.is_file():
        depth, scale, intr, labels, dist = _from_bag(p)
    else:
        raise DepthCalibrationError(
            f"{p}: not a recording directory, a .npz, or a RealSense .bag / .db3 file"
        )
    if not (0 < scale < 0.01):
        raise DepthCalibrationError(f"depth_scale {scale!r} m per unit is not a depth unit")
    if labels is None:
        labels = _group(depth, dist)
    stages = []
    for lab in np.unique(labels):
        sel = labels == lab
        truth = float(np.median(dist[sel])) if dist is not None else None
        stages.append(Stage(depth[sel], scale, intr, truth))
    stages.sort(key=lambda s: float(np.median(s.depth[s.depth > 0])) if (s.depth > 0).any() else 0)
    if distances_m is not None:
        if len(distances_m) != len(stages):
            raise DepthCalibrationError(
                f"{len(distances_m)} --distances for {len(stages)} distances found in the frames"
            )
        stages = [
            replace(s, distance_m=d) for s, d in zip(stages, sorted(distances_m), strict=True)
        ]
    return stages


def _group(depth: NDArray[np.uint16], dist: NDArray | None) -> NDArray[np.int64]:
    """Stage labels: frames whose median depth is within 3 % of the previous frame's."""
    if dist is not None:
        return np.unique(np.round(dist, 4), return_inverse=True)[1]
    med = np.array([np.median(f[f > 0]) if (f > 0).any() else 0.0 for f in depth])
    labels = np.zeros(len(depth), dtype=np.int64)
    for i in range(1, len(depth)):
        same = abs(med[i] - med[i - 1]) <= 0.03 * max(med[i - 1], 1.0)
        labels[i] = labels[i - 1] if same else labels[i - 1] + 1
    return labels


@dataclass(frozen=True)
class StageStats:
    """What one stage measured (module docstring); disparities in 848-wide px."""

    distance_m: float
    n_frames: int
    axial_var_px2: float
    block_var_px2: float
    block_weight: float
    quant_var_px2: float
    temporal_std_m: float
    hole_fraction: float
    isolated_hole_fraction: float
    bias_px: float | None
    flying_share: float | None
    n_edge_pairs: int


def _target(stage: Stage) -> tuple[NDArray[np.bool_], float]:
    """The target's pixels (valid in most frames, near the median depth, eroded by 2 px)."""
    z = stage.depth.astype(np.float64) * stage.depth_scale
    valid = z > 0
    if valid.sum() == 0:
        raise DepthCalibrationError("a stage with no valid depth at all (an empty frame?)")
    z_med = float(np.median(z[valid]))
    zm = np.where(valid, z, np.nan)
    with np.errstate(all="ignore"):
        center = np.nanmedian(zm, axis=0)
    mask = (np.abs(center - z_med) < TARGET_REL * z_med) & (valid.mean(axis=0) > 0.5)
    for _ in range(2):  # erode: keep away from the target's border and holes' rims
        m = mask.copy()
        m[1:, :] &= mask[:-1, :]
        m[:-1, :] &= mask[1:, :]
        m[:, 1:] &= mask[:, :-1]
        m[:, :-1] &= mask[:, 1:]
        mask = m
    return mask, z_med


def _check_flat(center_m: F, mask: NDArray[np.bool_], z_med: float) -> None:
    if mask.mean() < 0.2:
        raise DepthCalibrationError(
            f"no flat target in view at {z_med:.3f} m: only {mask.mean():.0%} of the frame is "
            "a surface at one distance (the target must fill most of the view)"
        )
    v, u = np.nonzero(mask)
    A = np.column_stack([u, v, np.ones_like(u)]).astype(float)
    coef, *_ = np.linalg.lstsq(A, center_m[mask], rcond=None)
    rms = float(np.sqrt(np.mean((center_m[mask] - A @ coef) ** 2)))
    if rms > FLAT_REL * z_med:
        raise DepthCalibrationError(
            f"no flat target in view at {z_med:.3f} m: a plane fits the frame with "
            f"{rms * 1e3:.1f} mm RMS (> {FLAT_REL:.0%} of the depth)"
        )


def _stage_stats(stage: Stage) -> StageStats:
    n = stage.depth.shape[0]
    if n < MIN_FRAMES:
        z = stage.depth[stage.depth > 0]
        at = f" at {float(np.median(z)) * stage.depth_scale:.3f} m" if z.size else ""
        raise DepthCalibrationError(
            f"{n} frames{at}: need >= {MIN_FRAMES} frames of a still camera at each distance "
            "(a recording of a moving camera has none)"
        )
    mask, z_med = _target(stage)
    z = stage.depth.astype(np.float64) * stage.depth_scale
    valid = z > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.where(valid, 1.0 / z, np.nan)
        k_mean = np.nanmean(k, axis=0)
        center = 1.0 / k_mean
    _check_flat(np.nan_to_num(center), mask, z_med)
    e = FB_PX_M * (k - k_mean)  # (N, H, W) disparity residuals [px], NaN = no data
    corr = n / (n - 1)
    both = mask[:, 1:] & mask[:, :-1]
    d = (e[:, :, 1:] - e[:, :, :-1])[:, both]
    d = d[np.isfinite(d)]
    unit_px = FB_PX_M * stage.depth_scale / z_med**2
    quant = unit_px**2 / 12
    axial = max(float(np.var(d)) / 2 * corr - quant, 0.0)
    block_var, block_w = _blocks(e, mask, stage.intrinsics)
    t_std = float(np.nanmedian(np.nanstd(np.where(valid, z, np.nan)[:, mask], axis=0))) * np.sqrt(
        corr
    )
    on = valid[:, mask]
    holes = 1.0 - float(on.mean())
    iso = _isolated_holes(valid, mask)
    bias = None
    if stage.distance_m is not None:
        bias = float(np.nanmean(FB_PX_M * (k[:, mask] - 1.0 / stage.distance_m)))
    flying, pairs = _flying(z, valid, stage, axial)
    return StageStats(
        z_med, n, axial, block_var * corr, block_w, quant, t_std, holes, iso, bias, flying, pairs
    )


def _blocks(e: F, mask: NDArray[np.bool_], intr: Intrinsics) -> tuple[float, float]:
    """Mean variance of complete BLOCK_PX blocks' residual means, and their mean weight of the
    correlated term's node variance."""
    Wy, Wx = correlated_weights(intr, NOISE_PRESETS["d405"])
    h, w = mask.shape
    vars_, weights = [], []
    for r in range(0, h - BLOCK_PX + 1, BLOCK_PX):
        for c in range(0, w - BLOCK_PX + 1, BLOCK_PX):
            if not mask[r : r + BLOCK_PX, c : c + BLOCK_PX].all():
                continue
            block = e[:, r : r + BLOCK_PX, c : c + BLOCK_PX].reshape(len(e), -1)
            full = np.isfinite(block).mean(axis=1) >= 0.9  # frames with few holes in it
            if full.sum() < MIN_FRAMES:
                continue
            means = np.nanmean(block[full], axis=1)
            vars_.append(float(np.var(means)) * full.sum() / max(full.sum() - 1, 1))
            a = Wy[r : r + BLOCK_PX].mean(axis=0)
            b = Wx[c : c + BLOCK_PX].mean(axis=0)
            weights.append(float(a @ a) * float(b @ b))
    if not vars_:
        return float("nan"), float("nan")
    return float(np.mean(vars_)), float(np.mean(weights))


def _isolated_holes(valid: NDArray[np.bool_], mask: NDArray[np.bool_]) -> float:
    hole = ~valid
    iso = hole.copy()
    iso[:, 1:, :] &= valid[:, :-1, :]
    iso[:, :-1, :] &= valid[:, 1:, :]
    iso[:, :, 1:] &= valid[:, :, :-1]
    iso[:, :, :-1] &= valid[:, :, 1:]
    return float(iso[:, mask].mean())


def _flying(z: F, valid, stage: Stage, axial_px2: float) -> tuple[float | None, int]:
    """Share of the horizontal neighbour pairs across the target's border (a jump > 5 % in the
    pixels' median depths: a mixed pixel is mixed in a quarter of the frames, so the median
    keeps its side) with a pixel between the two sides, over the chance a mixture lands there;
    and the number of pairs (None: no edge in view)."""
    with np.errstate(all="ignore"):
        ref = np.nan_to_num(np.nanmedian(np.where(valid, z, np.nan), axis=0))
    near, far = ref[:, :-1], ref[:, 1:]
    lo, hi = np.minimum(near, far), np.maximum(near, far)
    edge = (lo > 0) & (hi - lo > 0.05 * lo)
    if edge.sum() < 20:
        return None, 0
    rows, cols = np.nonzero(edge)
    lo_e, hi_e = lo[rows, cols], hi[rows, cols]
    margin = 6 * np.sqrt(max(axial_px2, 1e-6)) * hi_e**2 / FB_PX_M + 3 * stage.depth_scale
    a, b = z[:, rows, cols], z[:, rows, cols + 1]

    def inside(x: F) -> NDArray[np.bool_]:
        return (x > lo_e + margin) & (x < hi_e - margin)

    hit = (inside(a) & valid[:, rows, cols]) | (inside(b) & valid[:, rows, cols + 1])
    chance = np.clip(1 - 2 * margin / (hi_e - lo_e), 0.05, 1)
    return float(np.mean(hit / chance)), int(edge.sum())


def fit_depth(stages: list[Stage]) -> dict[str, Any]:
    """The ``depth`` block of a calibration file: ``terms``, ``measured`` extras, ``report``
    (per distance), ``not_fitted``, ``source``."""
    if len(stages) < 2:
        raise DepthCalibrationError(
            f"frames at {len(stages)} distance(s): need a flat target at >= 2 distances"
        )
    stats = [_stage_stats(s) for s in stages]
    subpixel = float(np.sqrt(np.mean([s.axial_var_px2 for s in stats])))
    corr_vals = [
        (s.block_var_px2 - (s.axial_var_px2 + s.quant_var_px2) / BLOCK_PX**2) / s.block_weight
        for s in stats
        if np.isfinite(s.block_var_px2)
    ]
    terms: dict[str, float] = {"subpixel_px": round(subpixel, 6)}
    not_fitted, measured = [], {}
    if corr_vals:
        terms["correlated_sigma_px"] = round(float(np.sqrt(max(np.mean(corr_vals), 0.0))), 6)
    else:
        not_fitted.append(f"correlated_sigma_px: the target has no {BLOCK_PX}x{BLOCK_PX} block")
    h = float(np.mean([s.hole_fraction for s in stats]))
    p = float(np.mean([s.isolated_hole_fraction for s in stats])) / (1 - h) ** 4
    terms["random_hole_fraction"] = round(p, 6)
    terms["low_texture_fraction"] = round(max(1 - (1 - h) / (1 - p), 0.0), 6)
    biases = [s.bias_px for s in stats if s.bias_px is not None]
    if biases:
        measured["bias_px"] = round(float(np.mean(biases)), 6)
        terms["bias_sigma_px"] = round(abs(measured["bias_px"]), 6)
    else:
        not_fitted.append("bias_sigma_px: no true distances (give --distances or distance_m)")
    flying = [(s.flying_share, s.n_edge_pairs) for s in stats if s.flying_share is not None]
    if flying:
        share = sum(f * n for f, n in flying) / sum(n for _, n in flying)
        terms["flying_probability"] = round(min(share / (1 - h), 1.0), 6)
    else:
        not_fitted.append("flying_probability: no edge of the target in view")
    return {
        "terms": terms,
        "measured": measured,
        "report": [_report(s, terms) for s in stats],
        "not_fitted": not_fitted,
        "source": "",
    }


def _report(s: StageStats, terms: dict[str, float]) -> dict[str, float]:
    """Measured against modelled at one distance: temporal axial std [m], hole fraction."""
    var_px = terms["subpixel_px"] ** 2 + terms.get("correlated_sigma_px", 0.0) ** 2 * _mean_w()
    model_std = np.sqrt(var_px) * s.distance_m**2 / FB_PX_M
    model_std = float(np.sqrt(model_std**2 + s.quant_var_px2 * (s.distance_m**2 / FB_PX_M) ** 2))
    p, q = terms["random_hole_fraction"], terms["low_texture_fraction"]
    return {
        "distance_m": round(float(s.distance_m), 4),
        "axial_std_m_measured": round(float(s.temporal_std_m), 7),
        "axial_std_m_model": round(model_std, 7),
        "hole_fraction_measured": round(s.hole_fraction, 5),
        "hole_fraction_model": round(1 - (1 - p) * (1 - q), 5),
    }


def _mean_w() -> float:
    """A pixel's mean weight of the correlated term's node variance (bilinear: 4/9)."""
    return 4.0 / 9.0
