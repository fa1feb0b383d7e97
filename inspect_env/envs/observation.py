"""The observation: one builder shared by the simulated env and the real-arm env.

Only what a real robot has goes in: the depth frame, the perception result computed from it,
the TCP pose and twist as RTDE reports them, the operator's command and the previous action.
Ground truth goes in ``info``, never here.

Layout (a ``gymnasium.spaces.Dict``; every entry float32 unless stated):

=================== ========= =================================================================
key                 shape     meaning [units, frame]
=================== ========= =================================================================
depth (image env)   (h, w, 1) uint8 depth image, decimated: ``round(z / depth_max_m * 255)``,
                              0 = no data (z [m], planar, cam frame); for CNN policies. The
                              same pixels either from the rendered frame (default) or ray-cast
                              alone (``EnvConfig.depth_obs_source="raycast"``: no render)
normal_cam          (3,)      estimated unit surface normal, toward the camera [cam]
pivot_cam           (3,)      estimated pivot (optical-axis hit point) [m, cam]
perception_valid    (1,)      1.0 if the estimate is valid, else 0.0
perception_quality  (3,)      inlier ratio [0-1], plane-fit rms [mm], points used / 1000
error_cam           (3,)      orientation error rotation vector [rad, cam] from ``normal_cam``
                              (``frames.alignment_error``); zeros when not valid
tcp_pose_base       (6,)      camera TCP pose (x, y, z [m], rx, ry, rz [rad]) [base]
tcp_twist_base      (6,)      camera TCP twist (v [m/s], w [rad/s]) [base]
operator_cmd        (6,)      operator's command, camera-frame twist (v [m/s], w [rad/s]) [cam]
prev_action         (6,)      the previous action, in [-1, 1]
=================== ========= =================================================================
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from inspect_env.core.config import require
from inspect_env.core.frames import alignment_error
from inspect_env.perception.estimator import NormalEstimate

ObsDict = dict[str, NDArray]

_BOUNDS: dict[str, tuple[float, float, int]] = {
    "normal_cam": (-1.0, 1.0, 3),
    "pivot_cam": (-2.0, 2.0, 3),
    "perception_valid": (0.0, 1.0, 1),
    "perception_quality": (0.0, 1000.0, 3),
    "error_cam": (-np.pi, np.pi, 3),
    "tcp_pose_base": (-10.0, 10.0, 6),
    "tcp_twist_base": (-10.0, 10.0, 6),
    "operator_cmd": (-10.0, 10.0, 6),
    "prev_action": (-1.0, 1.0, 6),
}

_SIZES = {key: n for key, (_, _, n) in _BOUNDS.items()}
_LO = np.concatenate([np.full(n, lo) for lo, _, n in _BOUNDS.values()])
_HI = np.concatenate([np.full(n, hi) for _, hi, n in _BOUNDS.values()])
_ENDS = np.cumsum(list(_SIZES.values())).tolist()
_SLICES = {key: slice(end - n, end) for (key, n), end in zip(_SIZES.items(), _ENDS, strict=True)}


@dataclass(frozen=True)
class ObservationConfig:
    """Which entries the observation has, and the depth image's encoding."""

    include_depth: bool = True
    depth_shape: tuple[int, int] = (60, 106)  # (h, w) after decimation of the sensor frame
    depth_max_m: float = 0.6  # encodes [0, depth_max_m] into 1-255 (2.4 mm a level)

    def __post_init__(self) -> None:
        require(
            len(self.depth_shape) == 2 and min(self.depth_shape) >= 36,
            f"depth_shape must be (h, w) with both >= 36 (CNN minimum), got {self.depth_shape}",
        )
        require(self.depth_max_m > 0, f"depth_max_m must be > 0, got {self.depth_max_m}")


def observation_space(config: ObservationConfig) -> spaces.Dict:
    """The Dict space of :func:`build_observation` for ``config``."""
    entries: dict[str, spaces.Space] = {}
    if config.include_depth:
        h, w = config.depth_shape
        entries["depth"] = spaces.Box(0, 255, (h, w, 1), np.uint8)
    for key, (lo, hi, n) in _BOUNDS.items():
        entries[key] = spaces.Box(lo, hi, (n,), np.float32)
    return spaces.Dict(entries)


def flat_layout() -> tuple[dict[str, slice], NDArray[np.float64], NDArray[np.float64]]:
    """The vector entries as :func:`build_observation` lays them out before splitting them:
    each key's slice of the flat row, and the float64 bounds it clips the row into (for a
    caller that builds many observations as one ``(N, D)`` array)."""
    return dict(_SLICES), _LO.copy(), _HI.copy()


def encode_depth(depth_m: NDArray, config: ObservationConfig) -> NDArray[np.uint8]:
    """Decimate a metric depth frame to ``config.depth_shape`` and encode it as uint8."""
    h, w = config.depth_shape
    H, W = depth_m.shape
    rows = (np.arange(h) * H) // h
    cols = (np.arange(w) * W) // w
    z = np.nan_to_num(np.asarray(depth_m, dtype=np.float32)[np.ix_(rows, cols)], nan=0.0)
    code = np.clip(np.rint(z * (255.0 / config.depth_max_m)), 0, 255).astype(np.uint8)
    return code[:, :, None]


def build_observation(
    config: ObservationConfig,
    estimate: NormalEstimate,
    tcp_pose_base: NDArray,
    tcp_twist_base: NDArray,
    operator_cmd_cam: NDArray,
    prev_action: NDArray,
    depth_m: NDArray | None = None,
) -> ObsDict:
    """The observation dict (layout in the module docstring), clipped into its space."""
    valid = bool(estimate.valid)
    error = alignment_error(estimate.normal) if valid else np.zeros(3)
    quality = [estimate.inlier_ratio, 1e3 * estimate.rms_m, estimate.n_points / 1000.0]
    raw = {
        "normal_cam": estimate.normal,
        "pivot_cam": estimate.point,
        "perception_valid": [1.0 if valid else 0.0],
        "perception_quality": quality,
        "error_cam": error,
        "tcp_pose_base": tcp_pose_base,
        "tcp_twist_base": tcp_twist_base,
        "operator_cmd": operator_cmd_cam,
        "prev_action": prev_action,
    }
    obs: ObsDict = {}
    if config.include_depth:
        if depth_m is None:
            raise ValueError("include_depth is set but no depth frame was given")
        obs["depth"] = encode_depth(depth_m, config)
    # One pass over all vector entries (NaN -> 0, clipped into the bounds, float32).
    flat = np.concatenate([np.asarray(raw[key], dtype=np.float64).ravel() for key in _BOUNDS])
    if flat.shape != _LO.shape:
        sizes = {key: np.size(raw[key]) for key in _BOUNDS}
        raise ValueError(f"observation entries have sizes {sizes}, expected {_SIZES}")
    flat[np.isnan(flat)] = 0.0
    values = np.minimum(np.maximum(flat, _LO), _HI).astype(np.float32)
    for key, part in _SLICES.items():
        obs[key] = values[part]
    return obs
