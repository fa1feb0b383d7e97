"""A fast depth source for the image-free env: ray-cast only the perception ROI.

Only the ROI pixels that perception would read (every ``stride``-th pixel of its window) are
cast as rays (``mj_multiRay``) from the true camera; the planar z of each hit forms a small
depth image with its own intrinsics (focal lengths divided by the stride, the principal point
moved into the window), which goes through the same error model (scaled from fx, so the
noise per pixel is the full frame's) and the same ``estimate_normal`` as a rendered frame.
Only geom group 0 (table and surface) is hit.
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np
from numpy.typing import NDArray

from inspect_env.core.config import replace
from inspect_env.core.intrinsics import Intrinsics
from inspect_env.perception.estimator import PerceptionConfig, default_roi


class RoiRaycaster:
    """Depth of the ROI crop [m, planar z] by ray casting; 0 where a ray hits nothing."""

    def __init__(
        self,
        model: mujoco.MjModel,
        intrinsics: Intrinsics,
        perception: PerceptionConfig,
        max_range_m: float = 2.0,
    ) -> None:
        self.model = model
        roi = default_roi(intrinsics, perception)
        s = roi.stride
        us, vs = np.arange(roi.u0, roi.u1, s), np.arange(roi.v0, roi.v1, s)
        w, h = len(us), len(vs)
        self.intrinsics = Intrinsics(
            intrinsics.fx / s,
            intrinsics.fy / s,
            (intrinsics.cx - roi.u0) / s,
            (intrinsics.cy - roi.v0) / s,
            w,
            h,
        )
        self.perception_config = replace(perception, roi_px=min(w, h), stride=1)
        self._shape = (h, w)
        u, v = np.meshgrid(us, vs)
        rays = np.stack(
            [
                (u - intrinsics.cx) / intrinsics.fx,
                (v - intrinsics.cy) / intrinsics.fy,
                np.ones_like(u, dtype=float),
            ],
            axis=-1,
        ).reshape(-1, 3)
        self._norm = np.linalg.norm(rays, axis=1)
        self._rays_cam = rays / self._norm[:, None]
        self._n = len(rays)
        self._dist = np.zeros(self._n)
        self._gid = np.zeros(self._n, dtype=np.int32)
        self._group = np.zeros(6, dtype=np.uint8)
        self._group[0] = 1
        self._max_range = max_range_m
        # A mesh cast here instead of by MuJoCo (a part: exact and several times faster through
        # open3d's BVH): ``mesh_caster(data, origin, dirs) -> distances (inf: miss)`` [world],
        # with ``exclude_body`` (its body) left out of MuJoCo's cast. None: MuJoCo casts all.
        self.mesh_caster: Callable[[mujoco.MjData, NDArray, NDArray], NDArray] | None = None
        self.exclude_body = -1

    def depth_from_distances(self, dist_m: NDArray) -> NDArray[np.float32]:
        """The ROI depth crop (h, w) [m, planar z] of distances along ``rays_cam`` (0: none)."""
        d = np.asarray(dist_m, dtype=float)
        z = np.where(np.isfinite(d) & (d >= 0), d / self._norm, 0.0)
        return z.reshape(self._shape).astype(np.float32)

    @property
    def rays_cam(self) -> NDArray:
        """The ROI's unit rays (N, 3) [cam frame], in the crop's row-major order."""
        return self._rays_cam

    def capture(self, data: mujoco.MjData, site_camera: int) -> NDArray[np.float32]:
        """Depth crop ``(h, w)`` [m] seen from the optical-frame site ``site_camera``."""
        R = data.site_xmat[site_camera].reshape(3, 3)
        vec = (self._rays_cam @ R.T).ravel()
        mujoco.mj_multiRay(
            self.model,
            data,
            data.site_xpos[site_camera],
            vec,
            self._group,
            1,
            self.exclude_body,
            self._gid,
            self._dist,
            None,
            self._n,
            self._max_range,
        )
        dist = self._dist
        if self.mesh_caster is not None:
            mesh = self.mesh_caster(data, data.site_xpos[site_camera], vec.reshape(-1, 3))
            dist = np.where(dist >= 0, dist, np.inf)
            dist = np.minimum(dist, mesh)
            dist = np.where(dist <= self._max_range, dist, -1.0)
        z = np.where(dist >= 0, dist / self._norm, 0.0)
        return z.reshape(self._shape).astype(np.float32)
