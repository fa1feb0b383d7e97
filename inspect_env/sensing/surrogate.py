"""A fast stand-in for "ray-cast ROI + :func:`estimate_normal`", for RL without the image.

Selected with ``EnvConfig.perception_model = "surrogate"`` (image-free envs only). The default,
``"pipeline"``, ray-casts every ROI pixel and runs the full estimator (RANSAC, quadric,
checks), most of an image-free step's time. The surrogate costs a small fraction of that
(timings: ``docs/env.md``, ``docs/benchmarks.md``) and keeps the error terms that decide the
closed-loop result, by sending a sparse depth image through the same error model instead of
drawing errors from fitted statistics:

1. the true surface's tangent plane where the optical axis meets it (one ``mj_ray``, the hit
   the env's ground truth uses, and the surface's analytic normal there): a perfect local
   fit, so the pipeline's own curvature bias (<= 0.07 deg at the default ROI on the
   curvatures tested in ``tests/test_perception.py``) is left out;
2. a ``grid x grid`` image of that plane over the perception ROI, one pixel per
   ``block x block`` block of ROI pixels (intrinsics scaled as in
   :mod:`inspect_env.sensing.raycast`, so the error model sees full-frame pixels);
3. :func:`inspect_env.sensing.depth_noise.apply_depth_noise` with the episode's error terms: the
   per-episode systematic error and the per-frame correlated field act unchanged (they are
   smooth over a block); the i.i.d. axial term is divided by ``block`` (a block mean of
   ``block^2`` pixels); flying pixels and holes (outliers and missing pixels the pipeline
   rejects or lives without) and quantisation (averaged out over a block) are left out;
4. a least-squares plane (PCA) of those points: the normal, and the pivot where the optical
   axis meets it. ``rms_m`` is the per-pixel equivalent (block rms x ``block``),
   ``n_points`` the ROI pixels the grid stands for, ``inlier_ratio`` 1.

Not valid when the axis misses the surface (table or nothing), the hit is out of the D405
range, or fewer than half the grid sees the plane in front of the camera; the pipeline can
also reject a frame the surrogate accepts (edges in the ROI, very curved or grazing views).
Agreement with the pipeline is measured in ``tests/test_perception_surrogate.py`` and in
``docs/env.md`` (closed loop on the randomised preset).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from inspect_env.core.config import require
from inspect_env.core.intrinsics import Intrinsics
from inspect_env.perception.estimator import NormalEstimate, PerceptionConfig, default_roi
from inspect_env.perception.surface_fit import pca_plane, pca_planes
from inspect_env.sensing.depth_noise import (
    DepthEpisodeError,
    DepthNoiseConfig,
    apply_depth_noise,
    apply_depth_noise_batch,
)

F = NDArray[np.float64]


class SurrogatePerception:
    """Sparse-grid plane estimate through the depth error model (see the module docstring)."""

    def __init__(self, intrinsics: Intrinsics, perception: PerceptionConfig, grid: int = 6):
        require(isinstance(grid, int) and grid >= 3, f"grid must be an int >= 3, got {grid!r}")
        roi = default_roi(intrinsics, perception)
        side = roi.u1 - roi.u0
        require(side >= grid, f"the ROI ({side} px) is smaller than the grid ({grid})")
        self.block = side / grid  # ROI pixels per grid pixel, each way
        b = self.block
        # Grid pixel j covers ROI pixels [u0 + j b, u0 + (j + 1) b): its centre, in full-frame
        # pixel coordinates, is u0 - 0.5 + (j + 0.5) b.
        self.intrinsics = Intrinsics(
            intrinsics.fx / b,
            intrinsics.fy / b,
            (intrinsics.cx - roi.u0 + 0.5) / b - 0.5,
            (intrinsics.cy - roi.v0 + 0.5) / b - 0.5,
            grid,
            grid,
        )
        self._roi_pixels = side * (roi.v1 - roi.v0)
        g = np.arange(grid, dtype=float)
        x = (g - self.intrinsics.cx) / self.intrinsics.fx
        y = (g - self.intrinsics.cy) / self.intrinsics.fy
        X, Y = np.meshgrid(x, y)  # rows = v, columns = u
        self._rays = np.stack([X.ravel(), Y.ravel(), np.ones(grid * grid)], axis=1)
        self._grid = grid
        self._noise_cache: tuple[DepthNoiseConfig, DepthNoiseConfig] | None = None

    def _noise(self, config: DepthNoiseConfig) -> DepthNoiseConfig:
        """The error model for block-mean pixels (see the module docstring, step 3)."""
        if self._noise_cache is None or self._noise_cache[0] is not config:
            sparse = replace(
                config,
                axial_scale=config.axial_scale / self.block,
                flying_on=False,
                holes_on=False,
                quantise_on=False,
            )
            self._noise_cache = (config, sparse)
        return self._noise_cache[1]

    def estimate(
        self,
        hit_cam: F | None,
        normal_cam: F | None,
        noise: DepthNoiseConfig,
        rng: np.random.Generator,
        episode_error: DepthEpisodeError | None,
    ) -> NormalEstimate:
        """The estimate for a camera whose optical axis meets the surface at ``hit_cam`` [m,
        cam frame] with true unit normal ``normal_cam``; ``None``: the axis misses it."""
        if hit_cam is None or normal_cam is None:
            return NormalEstimate.invalid("the optical axis does not meet the surface")
        depth = self.plane_depth(hit_cam, normal_cam)
        noisy = apply_depth_noise(depth, self.intrinsics, self._noise(noise), rng, episode_error)
        return self.plane_estimate(noisy)

    def plane_depth(self, hit_cam: F, normal_cam: F) -> F:
        """Step 2: the noise-free ``grid x grid`` depth [m] of the tangent plane at ``hit_cam``
        with normal ``normal_cam`` (0 where a ray does not meet its front face)."""
        n = np.asarray(normal_cam, dtype=float)
        p = np.asarray(hit_cam, dtype=float)
        if float(n @ p) > 0:  # the analytic normal may point away from the camera
            n = -n
        den = self._rays @ n
        front = den < -1e-9  # rays that meet the plane's front face
        depth = np.zeros(self._rays.shape[0])
        depth[front] = float(n @ p) / den[front]
        return depth.reshape(self._grid, self._grid)

    def plane_estimate(self, noisy: F) -> NormalEstimate:
        """Step 4: the estimate from the noisy grid depth (0 = no data)."""
        ok = noisy.ravel() > 0
        count = int(np.count_nonzero(ok))
        if count < self.min_points:
            return NormalEstimate.invalid(
                f"too few points in range ({count} of {self._grid**2} grid pixels)", count
            )
        pts = self._rays[ok] * noisy.ravel()[ok][:, None]
        normal, centroid, evals = pca_plane(pts)
        return self.fitted(normal, centroid, float(evals[0]), count)

    def fitted(self, normal: F, centroid: F, smallest_eval: float, count: int) -> NormalEstimate:
        """The estimate of a PCA plane (``pca_plane``'s normal, centroid and smallest
        eigenvalue) of ``count`` grid points."""
        if float(normal @ centroid) > 0:
            normal = -normal
        if abs(normal[2]) < 1e-6:
            return NormalEstimate.invalid("the fitted plane contains the optical axis", count)
        pivot = np.array([0.0, 0.0, float(normal @ centroid) / normal[2]])
        rms = float(np.sqrt(max(smallest_eval, 0.0))) * self.block
        n_points = round(self._roi_pixels * count / self._grid**2)
        return NormalEstimate(normal, pivot, 1.0, rms, n_points, True, "", "axis")

    def estimate_batch(
        self,
        distance_m: F,
        normal_cam: F,
        in_view: NDArray[np.bool_],
        noises: list[DepthNoiseConfig],
        rngs: list[np.random.Generator],
        episode_errors: list[DepthEpisodeError | None],
    ) -> list[NormalEstimate]:
        """:meth:`estimate` for N cameras at once, the same estimates bit for bit (each
        generator draws what its own call would): axis hits at ``distance_m`` (N,) [m] along
        the optical axis with true normals ``normal_cam`` (N, 3) [cam]; ``in_view`` (N,) False:
        the axis misses the surface (nothing drawn); ``noises``: each env's grid error model
        (:meth:`noise_for_grid` of its episode's, which each env's own instance caches). The
        plane images, the error model and the PCA planes of the envs whose whole grid has data
        run as ``(N, ...)`` arrays (one batched 3 x 3 ``eigh``); an env with pixels out of
        range is finished alone."""
        out: list[NormalEstimate | None] = [None] * len(in_view)
        seen = np.flatnonzero(in_view)
        for i in np.flatnonzero(~in_view).tolist():
            out[i] = NormalEstimate.invalid("the optical axis does not meet the surface")
        if seen.size == 0:
            return out  # type: ignore[return-value]
        n = np.asarray(normal_cam, dtype=float)[seen]
        p = np.zeros((seen.size, 3))
        p[:, 2] = distance_m[seen]
        n_dot_p = _dots(n, p)
        n = np.where((n_dot_p > 0)[:, None], -n, n)  # the analytic normal may point away
        n_dot_p = _dots(n, p)
        den = np.matmul(self._rays, n[:, :, None])[:, :, 0]  # (N, grid^2), rays @ n each
        front = den < -1e-9
        depth = np.zeros(den.shape)
        num = np.broadcast_to(n_dot_p[:, None], den.shape)
        depth[front] = num[front] / den[front]
        g = self._grid
        picks = seen.tolist()
        noisy = apply_depth_noise_batch(
            depth.reshape(-1, g, g),
            self.intrinsics,
            [noises[i] for i in picks],
            [rngs[i] for i in picks],
            [episode_errors[i] for i in picks],
        ).reshape(seen.size, g * g)
        full = (noisy > 0).all(axis=1)
        for j in np.flatnonzero(~full).tolist():
            out[picks[j]] = self.plane_estimate(noisy[j].reshape(g, g))
        rows = np.flatnonzero(full)
        if rows.size:
            pts = self._rays * noisy[rows][:, :, None]  # (M, grid^2, 3)
            normals, centroids, evals = pca_planes(pts)
            count = g * g
            for k, j in enumerate(rows.tolist()):
                out[picks[j]] = self.fitted(normals[k], centroids[k], float(evals[k, 0]), count)
        return out  # type: ignore[return-value]

    @property
    def min_points(self) -> int:
        """Grid pixels with data below which the estimate is not valid (half the grid)."""
        return (self._grid * self._grid) // 2

    @property
    def rays(self) -> F:
        """The grid's rays ``(grid^2, 3)`` (z = 1, rows v then columns u), read-only."""
        return self._rays

    def noise_for_grid(self, config: DepthNoiseConfig) -> DepthNoiseConfig:
        """The error model the grid's block-mean pixels go through (step 3)."""
        return self._noise(config)


def _dots(a: F, b: F) -> F:
    """Row-wise ``a[i] @ b[i]`` of two ``(N, 3)`` arrays, the same BLAS dot as one row's."""
    return np.matmul(a[:, None, :], b[:, :, None])[:, 0, 0]
