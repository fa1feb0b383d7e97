"""``SimD405``: the one simulated D405, held by the env and by the twin's camera alike.

A capture is depth at the true camera (a render of the full frame, or a ray cast of the
perception ROI only, or no depth at all for the surrogate), the episode's depth error model on
it, and the perception estimate of that noisy depth: the path a real frame takes on the arm
(``inspect_env.real.camera``), with MuJoCo in place of the sensor.

Sources (``SOURCES``):

- ``render``: the full ``intrinsics`` frame through :class:`DepthRenderer` (EGL), the arm's
  geom group hidden (never in view; a render without it is the same image, faster);
- ``raycast``: the perception ROI only, ray-cast (:class:`RoiRaycaster`), with the estimator
  configured for the ROI image;
- ``surrogate``: no depth; :class:`SurrogatePerception` from the true optical-axis hit, which
  the caller passes (``truth``), so this module needs nothing of the scene.

Randomness: :meth:`reset` draws the episode's error terms from ``rng`` and keeps ``rng`` for
the per-frame draws, so a sensor fed the env's generator draws exactly what the env would.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from inspect_env.core.errors import ConfigError
from inspect_env.core.intrinsics import Intrinsics
from inspect_env.perception.estimator import NormalEstimate, PerceptionConfig, estimate_normal
from inspect_env.sensing.camera import DepthRenderer
from inspect_env.sensing.depth_noise import (
    DepthEpisodeError,
    DepthNoiseConfig,
    apply_depth_noise,
    apply_depth_noise_batch,
    sample_episode_error,
)
from inspect_env.sensing.raycast import PixelRaycaster, RoiRaycaster
from inspect_env.sensing.surrogate import SurrogatePerception

SOURCES = ("render", "raycast", "surrogate")
ARM_GROUP = 2  # geom group of the arm, bracket and housing (models/generate_ur5e.py)


@dataclass(frozen=True)
class Frame:
    """One capture: the estimate [cam frame], the noisy depth (H, W) [m] when the sensor keeps
    it (else None), the TCP pose ``T_base_tcp`` (4, 4) read for the capture (None where the
    caller has none, as the twin's camera) and its time [s]
    (what the fused estimator needs to place the frame in the base frame)."""

    estimate: NormalEstimate
    depth_m: NDArray[np.float32] | None
    T_base_tcp: NDArray[np.float64] | None
    t_s: float


class SimD405:
    """The simulated D405 of one MuJoCo model (see the module docstring).

    Args:
        model: the compiled scene (camera ``camera``, its site ``site_id``).
        intrinsics: the full depth stream's intrinsics.
        perception: the estimator's settings (for the full frame).
        source: one of ``SOURCES``.
        site_id: the true camera's site (where ray casts start).
        keep_depth: keep the noisy depth in each :class:`Frame` (the full frame for
            ``render``, the ROI crop for ``raycast``; the image env, the twin's camera).
        raycast_method: the ``raycast`` source's ray caster
            (``inspect_env.sensing.raycast.RAYCAST_METHODS``).
        obs_pixels: ``(us, vs)``, full-frame pixel columns and rows: with the ``raycast``
            source and ``keep_depth``, the kept depth is these pixels' (ray-cast, through the
            error model) instead of the ROI crop: a policy-sized image without a render.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        intrinsics: Intrinsics,
        perception: PerceptionConfig,
        source: str,
        site_id: int,
        keep_depth: bool = False,
        raycast_method: str = "mujoco",
        obs_pixels: tuple[NDArray, NDArray] | None = None,
    ) -> None:
        if source not in SOURCES:
            raise ConfigError(f"unknown depth source {source!r}; valid: {', '.join(SOURCES)}")
        if keep_depth and source == "surrogate":
            raise ConfigError("the surrogate source makes no depth to keep")
        self.model, self.intrinsics, self.perception = model, intrinsics, perception
        self.source, self.site_id, self.keep_depth = source, site_id, keep_depth
        self._renderer: DepthRenderer | None = None
        self._raycaster = (
            RoiRaycaster(model, intrinsics, perception, method=raycast_method)
            if source == "raycast"
            else None
        )
        self._surrogate = (
            SurrogatePerception(intrinsics, perception) if source == "surrogate" else None
        )
        if obs_pixels is not None and not (source == "raycast" and keep_depth):
            raise ConfigError("obs_pixels needs the raycast source with keep_depth")
        self._obs_caster = (
            PixelRaycaster(model, intrinsics, *obs_pixels, method=raycast_method)
            if obs_pixels is not None
            else None
        )
        self.noise: DepthNoiseConfig | None = None
        self.episode_error: DepthEpisodeError | None = None
        self._rng: np.random.Generator | None = None

    @property
    def surrogate(self) -> SurrogatePerception | None:
        """The ``surrogate`` source's perception (None for the other sources)."""
        return self._surrogate

    @property
    def rng(self) -> np.random.Generator | None:
        """The generator the frames draw from (the env's, given at :meth:`reset`)."""
        return self._rng

    @property
    def depth_intrinsics(self) -> Intrinsics:
        """Intrinsics of the depth a capture delivers (the ROI's for ``raycast``)."""
        return self._raycaster.intrinsics if self._raycaster is not None else self.intrinsics

    def reset(self, noise: DepthNoiseConfig, rng: np.random.Generator) -> None:
        """Start an episode: draw its error terms from ``rng``, keep ``rng`` for the frames."""
        self.noise, self._rng = noise, rng
        self.episode_error = sample_episode_error(noise, rng)

    def set_height_field(self, field: Any) -> None:
        """The episode's height function (``scene.surfaces.height_field``; None unless the
        surface is a height field), read by the analytic ray cast."""
        for caster in (self._raycaster, self._obs_caster):
            if caster is not None:
                caster.set_height_field(field)

    def capture(
        self,
        data: mujoco.MjData,
        T_base_tcp: NDArray[np.float64] | None,
        t_s: float,
        truth: Any = None,
    ) -> Frame:
        """A frame at ``data``'s state. ``truth`` (an ``AxisTruth``: ``distance_m``, ``n_cam``,
        ``in_view``) is read by the ``surrogate`` source only."""
        if self.noise is None or self._rng is None:
            raise ConfigError("SimD405.capture() before reset(noise, rng)")
        if self._surrogate is not None:
            if truth is None:
                raise ConfigError("the surrogate source needs the optical axis' truth")
            hit = None if not truth.in_view else np.array([0.0, 0.0, truth.distance_m])
            n_cam = None if not truth.in_view else truth.n_cam
            est = self._surrogate.estimate(hit, n_cam, self.noise, self._rng, self.episode_error)
            return Frame(est, None, T_base_tcp, t_s)
        if self._raycaster is not None:
            depth = self._raycaster.capture(data, self.site_id)
        else:
            depth = self.render_depth(data)
        noisy = apply_depth_noise(
            depth, self.depth_intrinsics, self.noise, self._rng, self.episode_error
        )
        kept = noisy if self.keep_depth else None
        estimate = self.estimate(noisy)
        if self._obs_caster is not None:  # the policy's image: its own pixels, its own noise
            obs_depth = self._obs_caster.capture(data, self.site_id)
            kept = apply_depth_noise(
                obs_depth, self._obs_caster.intrinsics, self.noise, self._rng, self.episode_error
            )
        return Frame(estimate, kept, T_base_tcp, t_s)

    @property
    def estimate_config(self) -> PerceptionConfig:
        """The estimator's settings for the depth images this sensor delivers (for the ROI
        crop of ``raycast``, configured for the crop)."""
        return self._raycaster.perception_config if self._raycaster is not None else self.perception

    def estimate(self, depth_m: NDArray[np.float32]) -> NormalEstimate:
        """The perception estimate of a depth image this sensor delivers (the ROI crop for
        ``raycast``, with the estimator configured for it)."""
        return estimate_normal(depth_m, self.depth_intrinsics, self.estimate_config)

    def render_depth(self, data: mujoco.MjData) -> NDArray[np.float32]:
        """The noise-free full-frame depth (H, W) [m] at ``data``'s state (lazy EGL context)."""
        if self._renderer is None:
            self._renderer = DepthRenderer(self.model, self.intrinsics, hidden_groups=(ARM_GROUP,))
        return self._renderer.render(data)

    def cast_mesh_apart(self, caster: Any, body_id: int) -> None:
        """Let ``caster`` ray-cast a mesh of body ``body_id`` for the ROI (``RoiRaycaster``'s
        ``mesh_caster``); a no-op for the other sources (MuJoCo draws and casts it)."""
        if self._raycaster is not None:
            self._raycaster.mesh_caster, self._raycaster.exclude_body = caster, body_id

    def upload_hfield(self, hfield_id: int) -> None:
        """Re-upload a changed height field to the GL context, if one exists."""
        context = getattr(getattr(self._renderer, "_renderer", None), "_mjr_context", None)
        if context is not None:
            mujoco.mjr_uploadHField(self.model, context, hfield_id)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def estimate_raycast_batch(
    sensors: list[SimD405], datas: list[mujoco.MjData]
) -> list[NormalEstimate]:
    """The estimates of :meth:`SimD405.capture` for N ``raycast`` sensors (no kept depth, no
    policy image) at their ``datas``' states, the same bit for bit: the ROI ray cast per
    sensor (each scene has its own model and data), the depth error model once over the
    ``(N, h, w)`` stack (:func:`apply_depth_noise_batch`: each generator draws what its own
    call would), the estimator per frame (its RANSAC, open3d's, has no batched form)."""
    first = sensors[0]
    for s in sensors:
        if s._raycaster is None or s._obs_caster is not None or s.keep_depth:
            raise ConfigError("estimate_raycast_batch needs raycast sensors that keep no depth")
        if s.noise is None or s._rng is None:
            raise ConfigError("SimD405.capture() before reset(noise, rng)")
        if s.depth_intrinsics != first.depth_intrinsics:
            raise ConfigError("the batch's sensors must share the ROI's intrinsics")
    depth = np.stack(
        [s._raycaster.capture(d, s.site_id) for s, d in zip(sensors, datas, strict=True)]
    )
    noisy = apply_depth_noise_batch(
        depth,
        first.depth_intrinsics,
        [s.noise for s in sensors],  # type: ignore[misc]
        [s._rng for s in sensors],  # type: ignore[misc]
        [s.episode_error for s in sensors],
    )
    return [s.estimate(frame) for s, frame in zip(sensors, noisy, strict=True)]
