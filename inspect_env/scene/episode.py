"""Per-episode randomisation: an explicit function of (config, rng), every draw listed here.

Draw order (so a scene is reproducible from the env's seed):
1. surface kind ~ uniform over ``config.surface_kinds``; its shape and tilt (see ``surfaces``);
2. anchor point P = P_NOMINAL + U(-j, j)^3 with j = ``anchor_jitter_m``;
3. initial error angle ~ U(initial_error_deg), about an axis in the tangent plane at P with
   azimuth ~ U(0, 2 pi); roll about the optical axis ~ U(roll_deg);
   the camera looks at P from ``standoff_m`` along its tilted optical axis;
4. the scales of the random error terms (axial, correlated, systematic, flying pixels, holes)
   ~ U(0.5, 1.5) each, if ``randomise_noise``, times ``noise_scale`` (the depth unit and the
   range limits are properties of the sensor mode, not of the unit, and stay fixed); servo
   latency ~ U(servo_latency_s), servo gain ~ U(servo_gain); camera-mount error: rotation vector
   ~ N(0, (mount_error_deg / sqrt 3)^2 I), offset ~ N(0, (mount_error_m / sqrt 3)^2 I).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from inspect_env.core.frames import rotvec_to_matrix
from inspect_env.scene.builder import surface_rotation
from inspect_env.scene.surfaces import Surface, anchor_local, normal_local, sample_surface
from inspect_env.sensing.depth_noise import NOISE_PRESETS, DepthNoiseConfig

F = NDArray[np.float64]
# Camera at the home keyframe looks straight down from about (-0.13, 0.54, 0.45) m in base;
# the nominal anchor is 0.3 m below it, in the middle of the reachable workspace.
P_NOMINAL_WORLD = np.array([-0.133, 0.537, 0.153])


@dataclass(frozen=True)
class Episode:
    """Everything drawn for one episode."""

    surface: Surface
    R_world_surface: F
    p_world_surface: F
    anchor_world: F
    normal_world: F
    R_world_cam: F  # start pose of the (true) camera
    p_world_cam: F
    initial_error_deg: float
    noise: DepthNoiseConfig
    servo_latency_s: float
    servo_gain: float
    mount_rotvec: F = field(default_factory=lambda: np.zeros(3))
    mount_offset_m: F = field(default_factory=lambda: np.zeros(3))


def _perpendicular_axis(n: F, azimuth: float) -> F:
    a = np.cross(n, [1.0, 0.0, 0.0])
    if np.linalg.norm(a) < 1e-6:
        a = np.cross(n, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    return np.cos(azimuth) * a + np.sin(azimuth) * b


def camera_start(
    normal: F, anchor: F, error_rad: float, azimuth: float, roll: float, standoff: float
) -> tuple[F, F]:
    """Camera pose looking at ``anchor`` with its axis ``error_rad`` off ``-normal``."""
    axis = _perpendicular_axis(normal, azimuth)
    z = rotvec_to_matrix(axis * error_rad) @ (-normal)
    # x: the world x made perpendicular to z (camera image rows roughly along world x), then roll
    x = np.array([1.0, 0.0, 0.0]) - z * z[0]
    if np.linalg.norm(x) < 1e-6:
        x = np.array([0.0, 1.0, 0.0]) - z * z[1]
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z]) @ rotvec_to_matrix([0.0, 0.0, roll])
    return R, anchor - standoff * z


RANDOMISED_NOISE_SCALES = (
    "axial_scale",
    "correlated_scale",
    "systematic_scale",
    "flying_scale",
    "holes_scale",
)


class EpisodeDistribution(Protocol):
    """What an episode is drawn from (``EnvConfig`` is one): ranges [deg], [m], [s]."""

    surface_kinds: tuple[str, ...]
    plane_tilt_deg: tuple[float, float]
    initial_error_deg: tuple[float, float]
    roll_deg: tuple[float, float]
    anchor_jitter_m: float
    standoff_m: float
    noise: str
    randomise_noise: bool
    servo_latency_s: tuple[float, float]
    servo_gain: tuple[float, float]
    mount_error_deg: float
    mount_error_m: float
    radius_m: tuple[float, float] | None


def _noise(config: EpisodeDistribution, rng: np.random.Generator) -> DepthNoiseConfig:
    base = NOISE_PRESETS[config.noise]
    k = config.noise_scale  # 1.0 by default: every product below is then exactly the draw's
    scales = {
        name: getattr(base, name) * float(rng.uniform(0.5, 1.5)) * k
        for name in RANDOMISED_NOISE_SCALES
    }
    if config.randomise_noise:
        return replace(base, **scales)
    if k != 1.0:
        return replace(base, **{name: getattr(base, name) * k for name in RANDOMISED_NOISE_SCALES})
    return base


def sample_episode(config: EpisodeDistribution, rng: np.random.Generator) -> Episode:
    """Draw one episode from ``config`` (see the module docstring for the distributions)."""
    kind = config.surface_kinds[int(rng.integers(len(config.surface_kinds)))]
    surface = sample_surface(kind, rng, config.plane_tilt_deg, config.radius_m)
    R_ws = surface_rotation(surface)
    anchor = P_NOMINAL_WORLD + rng.uniform(-1, 1, 3) * config.anchor_jitter_m
    a_local = anchor_local(surface)
    p_ws = anchor - R_ws @ a_local
    normal = R_ws @ normal_local(surface, a_local)
    error_deg, azimuth, roll = start_angles(config, rng)
    R_wc, p_wc = camera_start(
        normal, anchor, np.radians(error_deg), azimuth, roll, config.standoff_m
    )
    return Episode(surface, R_ws, p_ws, anchor, normal, R_wc, p_wc, error_deg,
                   *sensor_and_servo_draws(config, rng))  # fmt: skip


def start_angles(config: EpisodeDistribution, rng: np.random.Generator) -> tuple[float, ...]:
    """Draw 3 of the module docstring: initial error [deg], its axis azimuth [rad], roll [rad]."""
    error_deg = float(rng.uniform(*config.initial_error_deg))
    azimuth = float(rng.uniform(0.0, 2 * np.pi))
    roll = np.radians(float(rng.uniform(*config.roll_deg)))
    return error_deg, azimuth, roll


def sensor_and_servo_draws(config: EpisodeDistribution, rng: np.random.Generator) -> tuple:
    """Draw 4 of the module docstring, in its order: the depth error model, servo latency and
    gain, the camera-mount rotation and offset (``Episode``'s fields from ``noise`` on)."""
    noise = _noise(config, rng)
    latency = float(rng.uniform(*config.servo_latency_s))
    gain = float(rng.uniform(*config.servo_gain))
    mount_rv = rng.normal(0.0, np.radians(config.mount_error_deg) / np.sqrt(3), 3)
    mount_dp = rng.normal(0.0, config.mount_error_m / np.sqrt(3), 3)
    return noise, latency, gain, mount_rv, mount_dp
