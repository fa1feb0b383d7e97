"""External RGB view for ``render_mode="rgb_array"``: the arm, the surface, the D405 frustum,
and three arrows that show what the controller does.

- yellow: the camera's optical axis, from the camera to where it meets the surface;
- green: the true surface normal there (the analytic one, ``info`` ground truth);
- red: the normal the controller is aligning to (the delivered perception estimate, turned
  from the camera frame into the world with the camera's pose now), drawn only while valid.

Aligned, the yellow arrow runs down the green one and the red one lies on the green one.
The view looks at the midpoint of the camera and its hit point from the side of the
base-to-surface direction (so the upper arm stands beside the scene, not in front of it), at a
distance that keeps both in the frame from 0.07 to 0.5 m of standoff.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from inspect_env.core.task import TASK
from inspect_env.sensing.camera import check_gl

AXIS_RGBA = (1.0, 0.85, 0.1, 1.0)
TRUE_RGBA = (0.1, 0.8, 0.2, 1.0)
EST_RGBA = (0.9, 0.15, 0.1, 1.0)
NORMAL_LENGTH_M = 0.15
ARROW_WIDTH_M = 0.006


@dataclass(frozen=True)
class Overlay:
    """What one frame shows, world frame [m]: the camera origin ``p_cam`` and unit optical axis
    ``z_cam``, the axis' hit point (None: the axis misses the surface), the true normal there
    and the estimated normal (None: no valid estimate)."""

    p_cam: NDArray[np.float64]
    z_cam: NDArray[np.float64]
    hit: NDArray[np.float64] | None
    n_true: NDArray[np.float64] | None
    n_est: NDArray[np.float64] | None


def view_pose(p_cam: NDArray, target: NDArray, base: NDArray) -> tuple[NDArray, float, float]:
    """``(lookat, distance [m], azimuth [deg])`` of a side view of camera and target: looking
    along the horizontal perpendicular of base -> target, from 3x their span, at least 0.8 m."""
    lookat = 0.5 * (p_cam + target)
    reach = target[:2] - base[:2]
    heading = math.degrees(math.atan2(reach[1], reach[0])) if np.any(reach) else 0.0
    span = float(np.linalg.norm(p_cam - target))
    return lookat, max(0.8, 3.0 * span), heading - 90.0


def _arrow(scene: mujoco.MjvScene, start: NDArray, end: NDArray, rgba: tuple) -> None:
    if scene.ngeom >= scene.maxgeom or np.linalg.norm(end - start) < 1e-6:
        return
    geom = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(
        geom,
        mujoco.mjtGeom.mjGEOM_ARROW,
        np.zeros(3),
        np.zeros(3),
        np.eye(3).ravel(),
        np.asarray(rgba, np.float32),
    )
    mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_ARROW, ARROW_WIDTH_M, start, end)
    scene.ngeom += 1


def draw_overlay(scene: mujoco.MjvScene, ov: Overlay, standoff_m: float) -> None:
    """Add the three arrows of ``ov`` to ``scene`` (after ``update_scene``)."""
    end = ov.hit if ov.hit is not None else ov.p_cam + standoff_m * ov.z_cam
    _arrow(scene, ov.p_cam, end, AXIS_RGBA)
    if ov.hit is None:
        return
    if ov.n_true is not None:
        _arrow(scene, ov.hit, ov.hit + NORMAL_LENGTH_M * ov.n_true, TRUE_RGBA)
    if ov.n_est is not None:
        _arrow(scene, ov.hit, ov.hit + NORMAL_LENGTH_M * ov.n_est, EST_RGBA)


class ExternalView:
    """Renders a free camera framing the D405 and its surface; GL context built on first use."""

    def __init__(self, model: mujoco.MjModel, height: int = 480, width: int = 640) -> None:
        self.model, self.height, self.width = model, height, width
        self._renderer: mujoco.Renderer | None = None
        self._make_view()

    def _make_view(self) -> None:
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._cam.elevation = -20.0
        self._opt = mujoco.MjvOption()
        self._opt.flags[mujoco.mjtVisFlag.mjVIS_CAMERA] = 1  # draws the D405's frustum

    def __getstate__(self) -> dict:
        # GL contexts and MuJoCo's view structs do not pickle: rebuilt on unpickling / first use.
        state = self.__dict__.copy()
        state["_renderer"] = state["_cam"] = state["_opt"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._make_view()

    def render(
        self,
        data: mujoco.MjData,
        target: NDArray,
        overlay: Overlay | None = None,
        base: NDArray | None = None,
        standoff_m: float = TASK.standoff_m,
    ) -> NDArray[np.uint8]:
        """An (height, width, 3) uint8 image; ``target`` [m, world] is framed with the camera
        (``overlay.p_cam``), seen from beside ``base`` -> ``target``."""
        if self._renderer is None:
            check_gl()
            self._renderer = mujoco.Renderer(self.model, self.height, self.width)
        p_cam = overlay.p_cam if overlay is not None else np.asarray(target, float)
        hit = overlay.hit if overlay is not None and overlay.hit is not None else target
        lookat, dist, az = view_pose(
            p_cam, np.asarray(hit, float), np.zeros(3) if base is None else np.asarray(base, float)
        )
        self._cam.lookat[:], self._cam.distance, self._cam.azimuth = lookat, dist, az
        self._renderer.update_scene(data, camera=self._cam, scene_option=self._opt)
        if overlay is not None:
            draw_overlay(self._renderer.scene, overlay, standoff_m)
        return self._renderer.render().copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
        self._renderer = None
