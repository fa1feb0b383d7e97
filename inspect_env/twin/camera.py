"""``TwinCamera``: the twin's D405 for the bridge, rendered from a copy of the twin's scene.

Design: the bridge-side camera builds its own copy of the twin's scene from the same
(scenario, seed) (``twin_scene``) and renders it at the joint angles RTDE reports
(``getActualQ``, 500 Hz). Why not have the twin child render and serve frames: the surface is
static, so a frame is a pure function of (scene, q) and the copy is exact; the twin's 2 ms
clock thread stays free of rendering (on two cores a 5 ms render would stall it); no extra
port or protocol; the GL context lives in the process that uses it. The match is checked at
start (``check_scene``): a twin of (scenario, seed) reports ``twin_serial(scene)`` as its
serial number on the dashboard.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from inspect_env.core.errors import BridgeError
from inspect_env.real.camera import CameraBackend, DepthFrame, FrameTimeout
from inspect_env.robot.model import set_joint_positions
from inspect_env.scene.truth import AxisTruth, axis_truth
from inspect_env.sensing.sim_d405 import SimD405

F = NDArray[np.float64]
CAMERA_FAULTS = ("none", "stop", "late", "nan", "zero")


class TwinCamera(CameraBackend):
    """The twin's D405, rendered from a copy of its scene at the RTDE-reported joint angles.

    ``q_source()`` returns the arm's joint angles (6,) [rad] (``RtdeArm.read().q``);
    ``scene`` a ``TwinSceneConfig`` (the twin's scenario and seed). ``full_frame``: render the
    whole image (EGL) instead of ray-casting only the perception ROI (the image-free env's path).
    """

    model = "D405 (twin)"

    def __init__(
        self, scene: Any, q_source: Callable[[], F], fps: int = 30, full_frame: bool = False
    ) -> None:
        from inspect_env.twin.mujoco_backend import twin_scene

        self.scene = scene
        self.env = twin_scene(scene)
        self.q_source, self.fps, self.full_frame = q_source, int(fps), full_frame
        env = self.env
        self.sensor = SimD405(
            env.model,
            env.intrinsics,
            env.perception_cfg,
            "render" if full_frame else "raycast",
            env.sim.idx.site_camera,
            keep_depth=True,
        )
        self.sensor.reset(env.episode.noise, np.random.default_rng(scene.seed + 1))
        self._surface_geoms = frozenset(env.scene.geoms.values())
        self.intrinsics = self.sensor.depth_intrinsics
        self._next_s = 0.0
        self.fault, self.fault_delay_s = "none", 0.0

    def inject(self, fault: str, delay_s: float = 0.0) -> None:
        """Fault injection from now on: ``stop`` (no more frames: ``frame`` times out),
        ``late`` (each frame delivered ``delay_s`` after its capture), ``nan`` / ``zero`` (every
        depth pixel NaN / 0, as a sensor that lost its data), ``none`` (heal)."""
        if fault not in CAMERA_FAULTS:
            raise BridgeError(f"camera fault must be one of {CAMERA_FAULTS}, got {fault!r}")
        self.fault, self.fault_delay_s = fault, float(delay_s)

    def start(self) -> TwinCamera:
        self._next_s = time.monotonic()
        return self

    def check_scene(self, host: str, timeout_s: float = 2.0) -> None:
        """``BridgeError`` unless the controller at ``host`` is a twin of this camera's scene
        (its dashboard serial number is ``twin_serial(scene)``)."""
        from inspect_env.real.arm import dashboard_query
        from inspect_env.twin.mujoco_backend import twin_serial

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
        if self.fault == "stop" or (self.fault == "late" and self.fault_delay_s > timeout_s):
            time.sleep(timeout_s)
            raise FrameTimeout(f"twin camera: no frame in {timeout_s} s (fault {self.fault!r})")
        self._next_s += 1.0 / self.fps
        wait = self._next_s - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        else:
            self._next_s = time.monotonic()  # late: no burst to catch up
        stamp = time.monotonic()
        self._pose_at(self.q_source())
        f = self.sensor.capture(self.env.data, None, stamp)
        depth, est = f.depth_m, f.estimate
        if self.fault in ("nan", "zero"):  # a sensor that lost its data, after the same draws
            depth = np.full_like(depth, np.nan if self.fault == "nan" else 0.0)
            est = self.sensor.estimate(depth)
        if self.fault == "late":
            time.sleep(self.fault_delay_s)
        return DepthFrame(depth, est, stamp, self.truth())

    def truth(self) -> AxisTruth:
        """Ground truth at the current pose (the env's record: error, standoff, normal)."""
        env = self.env
        return axis_truth(
            env.model,
            env.data,
            env.sim.idx.site_camera,
            env.scene,
            env.episode.surface,
            self._surface_geoms,
        )

    def close(self) -> None:
        self.sensor.close()
