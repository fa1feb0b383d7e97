"""The camera backend of the real-arm loop: ``RealSenseCamera`` (a D405) and ``TwinCamera``.

A ``CameraBackend`` delivers one :class:`DepthFrame` per call of ``frame()``, paced by the
camera (the loop runs at the camera rate): the metric depth (planar z [m], cam frame, 0 = no
data), the perception result of the same path as in simulation, and the capture time.

``RealSenseCamera``: a pyrealsense2 pipeline with the depth stream at the chosen resolution
and rate; intrinsics and depth scale are read from the device, every frame goes through
``perception.estimate_normal_from_realsense``. No device -> ``BridgeError``.

``TwinCamera``: the simulated D405 of the twin's scene. Design: the bridge-side camera builds
its own copy of the twin's scene from the same (scenario, seed) (``twin_scene``) and renders
it at the joint angles RTDE reports (``getActualQ``, 500 Hz). Why not have the twin child
render and serve frames: the surface is static, so a frame is a pure function of (scene, q)
and the copy is exact; the twin's 2 ms clock thread stays free of rendering (on two cores a
5 ms render would stall it); no extra port or protocol; the GL context lives in the process
that uses it. The match is checked at start (``check_scene``): a twin of (scenario, seed)
reports ``twin_serial(scene)`` as its serial number on the dashboard.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from inspect_env.camera import Intrinsics, apply_depth_noise, sample_episode_error
from inspect_env.config import require
from inspect_env.errors import BridgeError
from inspect_env.frames import angle_between_deg, quat_to_matrix
from inspect_env.perception import (
    NormalEstimate,
    PerceptionConfig,
    estimate_normal,
    estimate_normal_from_realsense,
)
from inspect_env.raycast import RoiRaycaster
from inspect_env.robot import set_joint_positions
from inspect_env.surfaces import normal_local

F = NDArray[np.float64]


@dataclass(frozen=True)
class DepthFrame:
    """One frame: ``depth_m`` (H, W) float32 planar z [m]; ``estimate`` in the cam frame;
    ``stamp_s`` capture time (``time.monotonic``); ``truth`` ground truth (twin only)."""

    depth_m: NDArray[np.float32]
    estimate: NormalEstimate
    stamp_s: float
    truth: dict[str, float] = field(default_factory=dict)


class CameraBackend(ABC):
    """A depth camera at a fixed rate: ``fps`` [1/s], ``intrinsics`` of ``depth_m``."""

    fps: int
    intrinsics: Intrinsics

    @abstractmethod
    def start(self) -> CameraBackend:
        """Open the device; ``BridgeError`` with a fix if it cannot."""

    @abstractmethod
    def frame(self, timeout_s: float = 1.0) -> DepthFrame:
        """Block until the next frame (at most ``timeout_s``, else ``BridgeError``)."""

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
            raise BridgeError(
                f"no depth frame from the RealSense in {timeout_s} s ({exc})"
            ) from exc
        raw = np.asanyarray(frames.get_depth_frame().get_data()).copy()
        est = estimate_normal_from_realsense(
            raw, self.depth_scale, self.intrinsics, self.perception
        )
        depth_m = raw.astype(np.float32) * np.float32(self.depth_scale)
        return DepthFrame(depth_m, est, time.monotonic())

    def close(self) -> None:
        if self._pipe is not None:
            self._pipe.stop()
            self._pipe = None


class TwinCamera(CameraBackend):
    """The twin's D405, rendered from a copy of its scene at the RTDE-reported joint angles.

    ``q_source()`` returns the arm's joint angles (6,) [rad] (``RtdeArm.read().q``);
    ``scene`` a ``TwinSceneConfig`` (the twin's scenario and seed). ``full_frame``: render the
    whole image (EGL) instead of ray-casting only the perception ROI (the image-free env's path).
    """

    def __init__(
        self, scene: Any, q_source: Callable[[], F], fps: int = 30, full_frame: bool = False
    ) -> None:
        from inspect_env.real.mujoco_twin_backend import twin_scene

        self.scene = scene
        self.env = twin_scene(scene)
        self.q_source, self.fps, self.full_frame = q_source, int(fps), full_frame
        self._rng = np.random.default_rng(scene.seed + 1)
        self._noise_state = sample_episode_error(self.env.episode.noise, self._rng)
        self._raycaster = RoiRaycaster(self.env.model, self.env.intrinsics, self.env.perception_cfg)
        self._renderer: Any = None
        self.intrinsics = self.env.intrinsics if full_frame else self._raycaster.intrinsics
        self._next_s = 0.0

    def start(self) -> TwinCamera:
        self._next_s = time.monotonic()
        return self

    def check_scene(self, host: str, timeout_s: float = 2.0) -> None:
        """``BridgeError`` unless the controller at ``host`` is a twin of this camera's scene
        (its dashboard serial number is ``twin_serial(scene)``)."""
        from inspect_env.real.arm import dashboard_query
        from inspect_env.real.mujoco_twin_backend import twin_serial

        try:
            (serial,) = dashboard_query(host, ["get serial number"], timeout_s)
        except OSError as exc:
            raise BridgeError(f"cannot ask {host} for its serial number ({exc})") from exc
        if serial != twin_serial(self.scene):
            s = self.scene
            raise BridgeError(
                f"the controller at {host} (serial {serial}) is not a twin of scenario "
                f"{s.scenario!r} seed {s.seed}: start it with `inspect-env twin --scenario "
                f"{s.scenario} --seed {s.seed}`, or give the bridge the twin's --scenario/--seed"
            )

    def _pose_at(self, q: F) -> None:
        sim = self.env.sim
        set_joint_positions(sim.model, sim.data, sim.idx, q)

    def frame(self, timeout_s: float = 1.0) -> DepthFrame:
        self._next_s += 1.0 / self.fps
        wait = self._next_s - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        else:
            self._next_s = time.monotonic()  # late: no burst to catch up
        stamp = time.monotonic()
        self._pose_at(self.q_source())
        depth = self._depth()
        noisy = apply_depth_noise(
            depth, self.intrinsics, self.env.episode.noise, self._rng, self._noise_state
        )
        cfg = self.env.perception_cfg if self.full_frame else self._raycaster.perception_config
        return DepthFrame(noisy, estimate_normal(noisy, self.intrinsics, cfg), stamp, self.truth())

    def _depth(self) -> NDArray[np.float32]:
        env = self.env
        if not self.full_frame:
            return self._raycaster.capture(env.data, env.sim.idx.site_camera)
        if self._renderer is None:
            from inspect_env.camera import DepthRenderer

            self._renderer = DepthRenderer(env.model, env.intrinsics)
        return self._renderer.render(env.data)

    def truth(self) -> dict[str, float]:
        """Ground truth at the current pose: ``error_deg`` (optical axis vs -n), ``standoff_m``."""
        env, idx = self.env, self.env.sim.idx
        R_wc = env.data.site_xmat[idx.site_camera].reshape(3, 3)
        p_wc, z = env.data.site_xpos[idx.site_camera].copy(), R_wc[:, 2].copy()
        group = np.zeros(6, dtype=np.uint8)
        group[0] = 1
        gid = np.zeros(1, dtype=np.int32)
        dist = mujoco.mj_ray(env.model, env.data, p_wc, z, group, 1, -1, gid)
        if dist < 0 or int(gid[0]) not in env.scene.geoms.values():
            return {"error_deg": float("nan"), "standoff_m": float("nan")}
        R_ws = quat_to_matrix(env.data.mocap_quat[env.scene.mocap_id])
        p_local = R_ws.T @ (p_wc + dist * z - env.data.mocap_pos[env.scene.mocap_id])
        n_world = R_ws @ normal_local(env.episode.surface, p_local)
        return {"error_deg": angle_between_deg(z, -n_world), "standoff_m": float(dist)}

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
