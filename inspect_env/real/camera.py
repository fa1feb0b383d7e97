"""The camera backend of the real-arm loop: the ``CameraBackend`` interface and ``RealSenseCamera``.

A ``CameraBackend`` delivers one :class:`DepthFrame` per call of ``frame()``, paced by the
camera (the loop runs at the camera rate): the metric depth (planar z [m], cam frame, 0 = no
data), the perception result of the same path as in simulation, and the capture time.

``RealSenseCamera``: a pyrealsense2 pipeline with the depth stream at the chosen resolution
and rate; intrinsics and depth scale are read from the device, every frame goes through
``inspect_env.perception.estimator.estimate_normal_from_realsense``. No device -> ``BridgeError``.

The twin's simulated D405 (``TwinCamera``) is in ``inspect_env.twin.camera``.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from inspect_env.core.config import require
from inspect_env.core.constants import D405_DEPTH_UNIT_M
from inspect_env.core.errors import BridgeError
from inspect_env.core.intrinsics import Intrinsics
from inspect_env.perception.estimator import (
    NormalEstimate,
    PerceptionConfig,
    estimate_normal_from_realsense,
)

F = NDArray[np.float64]


@dataclass(frozen=True)
class DepthFrame:
    """One frame: ``depth_m`` (H, W) float32 planar z [m]; ``estimate`` in the cam frame;
    ``stamp_s`` capture time (``time.monotonic``); ``truth`` ground truth (twin only: an
    ``inspect_env.scene.truth.AxisTruth``); ``depth_raw`` the frame as the camera gave it
    (uint16 units of the camera's ``depth_scale``; None where the camera is simulated)."""

    depth_m: NDArray[np.float32]
    estimate: NormalEstimate
    stamp_s: float
    truth: Any = None
    depth_raw: NDArray[np.uint16] | None = None


class FrameTimeout(BridgeError):
    """No frame arrived within the timeout of ``CameraBackend.frame``."""


class CameraBackend(ABC):
    """A depth camera at a fixed rate: ``fps`` [1/s], ``intrinsics`` of ``depth_m``,
    ``depth_scale`` [m per raw unit], ``model`` (what recordings name)."""

    fps: int
    intrinsics: Intrinsics
    depth_scale: float = D405_DEPTH_UNIT_M
    model: str = "D405"

    @abstractmethod
    def start(self) -> CameraBackend:
        """Open the device; ``BridgeError`` with a fix if it cannot."""

    @abstractmethod
    def frame(self, timeout_s: float = 1.0) -> DepthFrame:
        """Block until the next frame (at most ``timeout_s``, else ``FrameTimeout``)."""

    @abstractmethod
    def close(self) -> None:
        """Release the device. Idempotent."""


@dataclass(frozen=True)
class RealSenseConfig:
    """Depth stream of a D405: resolution (w, h) [px] and rate [fps] (D405 modes)."""

    width: int = 424
    height: int = 240
    fps: int = 30
    serial: str | None = None  # a particular device; None: the first one found

    def __post_init__(self) -> None:
        require(self.fps in (5, 15, 30, 60, 90), f"fps must be a D405 rate, got {self.fps}")
        require(self.width > 0 and self.height > 0, "width and height must be > 0")


class RealSenseCamera(CameraBackend):
    """An Intel RealSense D405 through pyrealsense2 (see the module docstring)."""

    def __init__(
        self, config: RealSenseConfig | None = None, perception: PerceptionConfig | None = None
    ) -> None:
        self.config = config or RealSenseConfig()
        self.perception = perception or PerceptionConfig()
        self.fps = self.config.fps
        self._pipe: Any = None

    def start(self) -> RealSenseCamera:
        import pyrealsense2 as rs

        cfg = self.config
        if len(rs.context().query_devices()) == 0:
            raise BridgeError(
                "no RealSense camera found: plug the D405 into a USB 3 port "
                "(check `rs-enumerate-devices`), or use --camera twin"
            )
        rs_cfg = rs.config()
        if cfg.serial:
            rs_cfg.enable_device(cfg.serial)
        rs_cfg.enable_stream(rs.stream.depth, cfg.width, cfg.height, rs.format.z16, cfg.fps)
        pipe = rs.pipeline()
        try:
            profile = pipe.start(rs_cfg)
        except RuntimeError as exc:
            raise BridgeError(
                f"RealSense refused depth {cfg.width}x{cfg.height} at {cfg.fps} "
                f"fps ({exc}): pick a mode the D405 supports"
            ) from exc
        stream = profile.get_stream(rs.stream.depth).as_video_stream_profile()
        self.intrinsics = Intrinsics.from_realsense(stream.get_intrinsics())
        self.depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        self._pipe = pipe
        return self

    def frame(self, timeout_s: float = 1.0) -> DepthFrame:
        if self._pipe is None:
            raise BridgeError("RealSenseCamera.frame() before start()")
        try:
            frames = self._pipe.wait_for_frames(int(timeout_s * 1000))
        except RuntimeError as exc:
            raise FrameTimeout(
                f"no depth frame from the RealSense in {timeout_s} s ({exc})"
            ) from exc
        raw = np.asanyarray(frames.get_depth_frame().get_data()).copy()
        est = estimate_normal_from_realsense(
            raw, self.depth_scale, self.intrinsics, self.perception
        )
        depth_m = raw.astype(np.float32) * np.float32(self.depth_scale)
        return DepthFrame(depth_m, est, time.monotonic(), depth_raw=raw)

    def close(self) -> None:
        if self._pipe is not None:
            self._pipe.stop()
            self._pipe = None
