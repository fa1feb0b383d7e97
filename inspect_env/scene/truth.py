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


def axis_truths(
    models: list[mujoco.MjModel],
    datas: list[mujoco.MjData],
    T_world_cam: F,
    scenes: list[SceneIndex],
    surfaces: list[Surface],
    surface_geoms: list[frozenset[int]],
) -> list[AxisTruth]:
    """:func:`axis_truth` of N scenes at once, the same records bit for bit, from each
    camera's ``T_world_cam`` (N, 4, 4) (``site_T_world`` of the camera site). The axis rays are
    one ``mj_ray`` per scene (each has its own ``MjData``) and the analytic normal one call
    per hit; the frame changes run over the batch (each the BLAS call the single one makes)."""
    n = len(datas)
    gid = np.zeros(1, dtype=np.int32)
    dist = np.full(n, math.nan)
    for i in range(n):
        T = T_world_cam[i]
        d = mujoco.mj_ray(models[i], datas[i], T[:3, 3], T[:3, 2], SCENE_GROUPS, 1, -1, gid)
        if d >= 0 and int(gid[0]) in surface_geoms[i]:
            dist[i] = d
    hits = np.flatnonzero(~np.isnan(dist)).tolist()
    out = [AxisTruth(T_world_cam[i, :3, :3], math.nan, None) for i in range(n)]
    if not hits:
        return out
    quat = np.array([datas[i].mocap_quat[scenes[i].mocap_id] for i in hits])
    pos = np.array([datas[i].mocap_pos[scenes[i].mocap_id] for i in hits])
    R_ws = _quats_to_matrices(quat)
    R_sw = R_ws.transpose(0, 2, 1)
    T = T_world_cam[hits]
    p_wc, z = T[:, :3, 3], T[:, :3, 2]
    hit_world = p_wc + dist[hits, None] * z - pos
    p_local = np.matmul(R_sw, hit_world[:, :, None])[:, :, 0]
    d_local = np.matmul(R_sw, z[:, :, None])[:, :, 0]
    n_local = np.array(
        [normal_seen(surfaces[i], p_local[k], d_local[k]) for k, i in enumerate(hits)]
    )
    n_world = np.matmul(R_ws, n_local[:, :, None])[:, :, 0]
    for k, i in enumerate(hits):
        out[i] = AxisTruth(T_world_cam[i, :3, :3], float(dist[i]), n_world[k])
    return out


def _quats_to_matrices(q: F) -> F:
    """``frames.quat_to_matrix`` of each row of ``q`` (N, 4) (w, x, y, z), the same arithmetic."""
    norm = np.sqrt(np.matmul(q[:, None, :], q[:, :, None])[:, 0, 0])
    w, x, y, z = (q / norm[:, None]).T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )
