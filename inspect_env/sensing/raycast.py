"""A fast depth source for the image-free env: ray-cast only the perception ROI.

Only the ROI pixels that perception would read (every ``stride``-th pixel of its window) are
cast as rays (``mj_multiRay``) from the true camera; the planar z of each hit forms a small
depth image with its own intrinsics (focal lengths divided by the stride, the principal point
moved into the window), which goes through the same error model (scaled from fx, so the
noise per pixel is the full frame's) and the same ``estimate_normal`` as a rendered frame.
Only geom group 0 (table and surface) is hit.

Two ray casters (``RAYCAST_METHODS``): ``"mujoco"`` (``mj_multiRay``, the default) and
``"analytic"`` (:class:`inspect_env.sensing.analytic_ray.AnalyticScene`: closed forms for the
primitive geoms, Newton steps on the smooth height function of a height-field kind, MuJoCo for
the rays and geoms it cannot decide); ``"analytic"`` falls back to ``mj_multiRay`` for a
scene with a geom it has no closed form for (a mesh part).
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np
from numpy.typing import NDArray

from inspect_env.core.config import replace
from inspect_env.core.errors import ConfigError
from inspect_env.core.intrinsics import Intrinsics
from inspect_env.perception.estimator import PerceptionConfig, default_roi
from inspect_env.sensing.analytic_ray import AnalyticScene, HeightField

RAYCAST_METHODS = ("mujoco", "analytic")


class PixelRaycaster:
    """Depth [m, planar z] at the pixels ``vs x us`` of a frame with ``intrinsics``, by ray
    casting; 0 where a ray hits nothing. ``self.intrinsics`` are those of the small image the
    cast delivers (focal lengths and principal point scaled by the pixel spacing, so the depth
    error model, which reads its scale from fx, gives each pixel the full frame's noise)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        intrinsics: Intrinsics,
        us: NDArray,
        vs: NDArray,
        max_range_m: float = 2.0,
        method: str = "mujoco",
    ) -> None:
        if method not in RAYCAST_METHODS:
            raise ConfigError(
                f"unknown raycast method {method!r}; valid: {', '.join(RAYCAST_METHODS)}"
            )
        self.model = model
        self.method = method
        self._analytic = AnalyticScene(model) if method == "analytic" else None
        w, h = len(us), len(vs)
        su = (us[-1] - us[0]) / (w - 1) if w > 1 else 1.0
        sv = (vs[-1] - vs[0]) / (h - 1) if h > 1 else 1.0
        self.intrinsics = Intrinsics(
            intrinsics.fx / su,
            intrinsics.fy / sv,
            (intrinsics.cx - us[0]) / su,
            (intrinsics.cy - vs[0]) / sv,
            w,
            h,
        )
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

    def set_height_field(self, field: HeightField | None) -> None:
        """The episode's height function, if its surface is a height field (read by the
        analytic method)."""
        if self._analytic is not None:
            self._analytic.set_height_field(field)

    def capture(self, data: mujoco.MjData, site_camera: int) -> NDArray[np.float32]:
        """Depth crop ``(h, w)`` [m] seen from the optical-frame site ``site_camera``."""
        R = data.site_xmat[site_camera].reshape(3, 3)
        if self._analytic is not None and self._analytic.supported():
            dirs = self._rays_cam @ R.T
            dist = self._analytic.cast(data, data.site_xpos[site_camera], dirs, self._max_range)
            z = np.where(dist >= 0, dist / self._norm, 0.0)
            return z.reshape(self._shape).astype(np.float32)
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


class RoiRaycaster(PixelRaycaster):
    """Depth of the ROI crop [m, planar z] by ray casting; 0 where a ray hits nothing."""

    def __init__(
        self,
        model: mujoco.MjModel,
        intrinsics: Intrinsics,
        perception: PerceptionConfig,
        max_range_m: float = 2.0,
        method: str = "mujoco",
    ) -> None:
        roi = default_roi(intrinsics, perception)
        s = roi.stride
        us, vs = np.arange(roi.u0, roi.u1, s), np.arange(roi.v0, roi.v1, s)
        super().__init__(model, intrinsics, us, vs, max_range_m, method)
        w, h = len(us), len(vs)
        self.perception_config = replace(perception, roi_px=min(w, h), stride=1)
