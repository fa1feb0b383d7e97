"""Ground truth at the camera's optical axis: one frozen record for the env, its reward and the
twin. Never part of an observation (a real robot does not have it).

The true camera is the MuJoCo ``camera`` site (with the episode's mount error), not the
servo's nominal TCP. Its optical axis (``+z`` of the ``cam`` frame) is cast against geom
group 0 (table and surface, never the arm); a hit on the inspected surface gives the distance
along the axis and the outward normal there as that ray sees it (``scene.surfaces.normal_seen``:
the analytic normal of the primitive kinds; on a mesh part, the interpolated normal of the
triangle the ray hits, ``scene.part_surface``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import mujoco
import numpy as np
from numpy.typing import NDArray

from inspect_env.core.frames import angle_between_deg, quat_to_matrix
from inspect_env.robot.model import site_T_world
from inspect_env.scene.builder import SceneIndex
from inspect_env.scene.surfaces import Surface, normal_seen

F = NDArray[np.float64]
SCENE_GROUPS = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)  # table and surface: geom group 0
_NO_NORMAL = np.full(3, np.nan)


@dataclass(frozen=True)
class AxisTruth:
    """Where the true optical axis meets the inspected surface now.

    Attributes:
        R_world_cam: true camera orientation (3, 3) [world].
        distance_m: along the axis to the hit [m]; NaN when the axis misses the surface.
        n_world: analytic outward unit normal at the hit (3,) [world]; None on a miss.
    """

    R_world_cam: F
    distance_m: float
    n_world: F | None

    @property
    def in_view(self) -> bool:
        """The optical axis meets the inspected surface."""
        return self.n_world is not None

    @cached_property
    def n_cam(self) -> F:
        """The true normal in the camera frame (3,); NaN on a miss."""
        return _NO_NORMAL.copy() if self.n_world is None else self.R_world_cam.T @ self.n_world

    @cached_property
    def error_deg(self) -> float:
        """Angle between the optical axis and -n [deg]; NaN on a miss."""
        if self.n_world is None:
            return math.nan
        return angle_between_deg(self.R_world_cam[:, 2], -self.n_world)

    @property
    def standoff_m(self) -> float:
        """Camera-to-surface distance along the optical axis [m]; NaN on a miss."""
        return self.distance_m if self.n_world is not None else math.nan


def axis_truth(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    site_id: int,
    scene: SceneIndex,
    surface: Surface,
    surface_geoms: frozenset[int],
) -> AxisTruth:
    """The :class:`AxisTruth` of camera site ``site_id`` in ``data`` (kinematics up to date)."""
    T_world_cam = site_T_world(data, site_id)
    R_wc, p_wc = T_world_cam[:3, :3], T_world_cam[:3, 3]
    z = R_wc[:, 2]
    gid = np.zeros(1, dtype=np.int32)
    dist = mujoco.mj_ray(model, data, p_wc, z, SCENE_GROUPS, 1, -1, gid)
    if dist < 0 or int(gid[0]) not in surface_geoms:
        return AxisTruth(R_wc, math.nan, None)
    R_ws = quat_to_matrix(data.mocap_quat[scene.mocap_id])
    p_local = R_ws.T @ (p_wc + dist * z - data.mocap_pos[scene.mocap_id])
    return AxisTruth(R_wc, float(dist), R_ws @ normal_seen(surface, p_local, R_ws.T @ z))
