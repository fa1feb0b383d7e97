"""Inspected surfaces: their shapes, analytic normals, and per-episode randomisation.

A surface lives in the frame of the mocap body ``surface`` (``T_world_surface``); its local z
is the outward normal at the local origin for the primitive kinds. Each kind has a height or
implicit form with an analytic normal, so the ground-truth normal at any hit point is exact
(not the render's triangles). Distributions (``sample_surface``), each stated once:

============== ===================================================================================
kind           parameters ~ distribution
============== ===================================================================================
plane          tilt ~ U(tilt_deg), tilt axis azimuth ~ U(0, 2 pi)
cyl_convex     radius ~ logU(0.05, 0.5) m; axis azimuth ~ U(0, 2 pi); tilt ~ U(0, 30 deg)
cyl_concave    as cyl_convex; the trough of a cylinder (height field)
sphere         radius ~ logU(0.08, 0.5) m (convex)
wavy           h = A sin(2 pi x / L + p1) sin(2 pi y / L + p2); A ~ U(0.5, 3) mm,
               L ~ U(0.10, 0.30) m, p1, p2 ~ U(0, 2 pi); tilt ~ U(0, 30 deg)
freeform       h = kx x^2 / 2 + ky y^2 / 2 + kxy x y + 3 Gaussian bumps; kx, ky, kxy ~ U(-1.5, 1.5)
               1/m; bump amplitude ~ U(-4, 4) mm, sigma ~ U(0.04, 0.10) m,
               centre ~ U(-0.15, 0.15)^2 m;
               tilt ~ U(0, 30 deg)
============== ===================================================================================
The plane's tilt range is the scene's ``plane_tilt_deg`` (0-60 deg in the randomised preset).

Each kind is one :class:`SurfaceKind` object in ``SURFACE_REGISTRY`` (its sampling ranges as
fields, its normal, and for height fields its height and gradient), drawn by one of the
scene's geoms (``geom``: plane, cylinder, sphere or the height field). A new kind is one
subclass and one :func:`register_surface_kind` call; nothing else branches on kind names.

``sample_surface(..., radius_m=(lo, hi))`` draws a kind that has a ``radius_m`` range (the
cylinders, the sphere) from logU(lo, hi) instead (the same draws; ``lo == hi`` fixes the radius:
the scanning sweep).
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from inspect_env.core.errors import ConfigError

F = NDArray[np.float64]

HFIELD_HALF_EXTENT_M = 0.22
HFIELD_N = 96  # rows = cols; 4.6 mm grid over 0.44 m
PLANE_HALF_EXTENT_M = 0.25
GEOMS = ("plane", "cylinder", "sphere", "hfield", "mesh")  # the scene's surface geoms (builder)


@dataclass(frozen=True)
class Surface:
    """One surface: its kind, shape parameters [SI], and the local frame's pose tilt."""

    kind: str
    params: dict[str, float] = field(default_factory=dict)
    tilt_rotvec: tuple[float, float, float] = (
        0.0,
        0.0,
        0.0,
    )  # R_world_surface as a rotation vector

    def __post_init__(self) -> None:
        surface_kind(self.kind)  # unknown kinds are refused with the valid ones


class SurfaceKind(ABC):
    """One kind of surface: how it is drawn (``geom``), sampled and what its normal is."""

    name: ClassVar[str]
    geom: ClassVar[str]

    @abstractmethod
    def sample(self, rng: np.random.Generator, plane_tilt_deg: tuple[float, float]) -> Surface:
        """Draw one surface of this kind (distributions in the module docstring)."""

    @abstractmethod
    def normal(self, params: dict[str, float], p_local: F) -> F:
        """Outward unit normal [local frame] at (or nearest to) ``p_local`` [m]."""

    def anchor(self, params: dict[str, float]) -> F:
        """The local point the camera is aimed at when an episode starts (on the surface)."""
        return np.zeros(3)

    def seen_normal(self, params: dict[str, float], p_local: F, d_local: F) -> F:
        """The normal at ``p_local`` as a ray along ``d_local`` [local] sees it (a mesh part
        needs the ray to find its triangle); the analytic kinds' own normal."""
        return self.normal(params, p_local)


def _tilt(rng: np.random.Generator, max_deg: float) -> tuple[float, float, float]:
    angle = np.radians(rng.uniform(0.0, max_deg))
    az = rng.uniform(0.0, 2 * np.pi)
    return (float(np.cos(az) * angle), float(np.sin(az) * angle), 0.0)


def _yaw(rng: np.random.Generator) -> float:
    return float(rng.uniform(0.0, 2 * np.pi))


def _log_uniform(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    return float(np.exp(rng.uniform(np.log(lo_hi[0]), np.log(lo_hi[1]))))


def _cylinder(kind: ConvexCylinderKind | ConcaveCylinderKind, rng: np.random.Generator) -> Surface:
    """Either cylinder: radius ~ logU(radius_m), axis yaw ~ U(0, 2 pi), tilt ~ U(0, tilt_max)."""
    radius = _log_uniform(rng, kind.radius_m)
    return Surface(kind.name, {"radius": radius, "yaw": _yaw(rng)}, _tilt(rng, kind.tilt_max_deg))


@dataclass(frozen=True)
class PlaneKind(SurfaceKind):
    """A flat panel; its tilt comes from the scene's ``plane_tilt_deg``."""

    name: ClassVar[str] = "plane"
    geom: ClassVar[str] = "plane"

    def sample(self, rng: np.random.Generator, plane_tilt_deg: tuple[float, float]) -> Surface:
        lo, hi = plane_tilt_deg
        angle = np.radians(rng.uniform(lo, hi))
        az = rng.uniform(0.0, 2 * np.pi)
        return Surface(self.name, {}, (float(np.cos(az) * angle), float(np.sin(az) * angle), 0.0))

    def normal(self, params: dict[str, float], p_local: F) -> F:
        return np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class ConvexCylinderKind(SurfaceKind):
    """The outside of a cylinder, axis along local y through ``(0, 0, -r)``."""

    name: ClassVar[str] = "cyl_convex"
    geom: ClassVar[str] = "cylinder"
    radius_m: tuple[float, float] = (0.05, 0.5)  # log-uniform
    tilt_max_deg: float = 30.0

    def sample(self, rng: np.random.Generator, plane_tilt_deg: tuple[float, float]) -> Surface:
        return _cylinder(self, rng)

    def normal(self, params: dict[str, float], p_local: F) -> F:
        x, _, z = (float(c) for c in p_local)
        n = np.array([x, 0.0, z + params["radius"]])
        return n / np.linalg.norm(n)


@dataclass(frozen=True)
class SphereKind(SurfaceKind):
    """A convex sphere, centre ``(0, 0, -r)``."""

    name: ClassVar[str] = "sphere"
    geom: ClassVar[str] = "sphere"
    radius_m: tuple[float, float] = (0.08, 0.5)  # log-uniform

    def sample(self, rng: np.random.Generator, plane_tilt_deg: tuple[float, float]) -> Surface:
        return Surface(self.name, {"radius": _log_uniform(rng, self.radius_m)})

    def normal(self, params: dict[str, float], p_local: F) -> F:
        x, y, z = (float(c) for c in p_local)
        n = np.array([x, y, z + params["radius"]])
        return n / np.linalg.norm(n)


class HeightFieldKind(SurfaceKind):
    """A surface ``z = h(x, y)`` in the local frame, drawn by the scene's height field; its
    normal is ``(-dh/dx, -dh/dy, 1)`` normalised, exact from the analytic gradient."""

    geom: ClassVar[str] = "hfield"

    @abstractmethod
    def height(self, params: dict[str, float], x: F, y: F) -> F:
        """Height z_local(x, y) [m] on arrays of local x, y [m]."""

    @abstractmethod
    def gradient(self, params: dict[str, float], x: float, y: float) -> tuple[float, float]:
        """``(dh/dx, dh/dy)`` at one local point."""

    def normal(self, params: dict[str, float], p_local: F) -> F:
        gx, gy = self.gradient(params, float(p_local[0]), float(p_local[1]))
        n = np.array([-gx, -gy, 1.0])
        return n / np.linalg.norm(n)

    def anchor(self, params: dict[str, float]) -> F:
        return np.array([0.0, 0.0, float(self.height(params, np.zeros(1), np.zeros(1))[0])])


@dataclass(frozen=True)
class ConcaveCylinderKind(HeightFieldKind):
    """The trough of a cylinder (clipped at 98 % of the radius)."""

    name: ClassVar[str] = "cyl_concave"
    radius_m: tuple[float, float] = (0.05, 0.5)  # log-uniform
    tilt_max_deg: float = 30.0

    def sample(self, rng: np.random.Generator, plane_tilt_deg: tuple[float, float]) -> Surface:
        return _cylinder(self, rng)

    def height(self, params: dict[str, float], x: F, y: F) -> F:
        r = params["radius"]
        xc = np.minimum(np.abs(x), 0.98 * r)
        return r - np.sqrt(r * r - xc * xc)

    def gradient(self, params: dict[str, float], x: float, y: float) -> tuple[float, float]:
        r = params["radius"]
        xc = np.clip(x, -0.98 * r, 0.98 * r)  # also on arrays (the analytic ray cast's Newton)
        return xc / np.sqrt(r * r - xc * xc), 0.0


@dataclass(frozen=True)
class WavyKind(HeightFieldKind):
    """``h = A sin(2 pi x / L + p1) sin(2 pi y / L + p2)``."""

    name: ClassVar[str] = "wavy"
    amplitude_m: tuple[float, float] = (0.5e-3, 3e-3)
    wavelength_m: tuple[float, float] = (0.10, 0.30)
    tilt_max_deg: float = 30.0

    def sample(self, rng: np.random.Generator, plane_tilt_deg: tuple[float, float]) -> Surface:
        params = {
            "amplitude": rng.uniform(*self.amplitude_m),
            "wavelength": rng.uniform(*self.wavelength_m),
            "phase_x": rng.uniform(0, 2 * np.pi),
            "phase_y": rng.uniform(0, 2 * np.pi),
        }
        return Surface(
            self.name, {k: float(v) for k, v in params.items()}, _tilt(rng, self.tilt_max_deg)
        )

    def height(self, params: dict[str, float], x: F, y: F) -> F:
        k = 2 * np.pi / params["wavelength"]
        return (
            params["amplitude"]
            * np.sin(k * x + params["phase_x"])
            * np.sin(k * y + params["phase_y"])
        )

    def gradient(self, params: dict[str, float], x: float, y: float) -> tuple[float, float]:
        p = params
        k = 2 * np.pi / p["wavelength"]
        a = p["amplitude"]
        return (
            a * k * np.cos(k * x + p["phase_x"]) * np.sin(k * y + p["phase_y"]),
            a * k * np.sin(k * x + p["phase_x"]) * np.cos(k * y + p["phase_y"]),
        )


@dataclass(frozen=True)
class FreeformKind(HeightFieldKind):
    """A quadric patch with three Gaussian bumps."""

    name: ClassVar[str] = "freeform"
    curvature_per_m: tuple[float, float] = (-1.5, 1.5)  # kx, ky, kxy
    bump_amplitude_m: tuple[float, float] = (-4e-3, 4e-3)
    bump_sigma_m: tuple[float, float] = (0.04, 0.10)
    bump_centre_m: tuple[float, float] = (-0.15, 0.15)
    tilt_max_deg: float = 30.0

    def sample(self, rng: np.random.Generator, plane_tilt_deg: tuple[float, float]) -> Surface:
        params = {k: rng.uniform(*self.curvature_per_m) for k in ("kx", "ky", "kxy")}
        for i in range(3):
            params |= {
                f"bump{i}_a": rng.uniform(*self.bump_amplitude_m),
                f"bump{i}_s": rng.uniform(*self.bump_sigma_m),
                f"bump{i}_x": rng.uniform(*self.bump_centre_m),
                f"bump{i}_y": rng.uniform(*self.bump_centre_m),
            }
        return Surface(
            self.name, {k: float(v) for k, v in params.items()}, _tilt(rng, self.tilt_max_deg)
        )

    def height(self, params: dict[str, float], x: F, y: F) -> F:
        p = params
        z = 0.5 * p["kx"] * x * x + 0.5 * p["ky"] * y * y + p["kxy"] * x * y
        for i in range(3):
            dx, dy = x - p[f"bump{i}_x"], y - p[f"bump{i}_y"]
            z = z + p[f"bump{i}_a"] * np.exp(-(dx * dx + dy * dy) / (2 * p[f"bump{i}_s"] ** 2))
        return z

    def gradient(self, params: dict[str, float], x: float, y: float) -> tuple[float, float]:
        p = params
        gx, gy = p["kx"] * x + p["kxy"] * y, p["ky"] * y + p["kxy"] * x
        for i in range(3):
            dx, dy, s = x - p[f"bump{i}_x"], y - p[f"bump{i}_y"], p[f"bump{i}_s"]
            g = p[f"bump{i}_a"] * np.exp(-(dx * dx + dy * dy) / (2 * s * s)) / (s * s)
            gx, gy = gx - g * dx, gy - g * dy
        return gx, gy


SURFACE_REGISTRY: dict[str, SurfaceKind] = {}


def register_surface_kind(kind: SurfaceKind, replace: bool = False) -> None:
    """Add ``kind`` to the registry under ``kind.name`` (``replace`` to swap an existing one,
    e.g. the same kind with other sampling ranges)."""
    if kind.geom not in GEOMS:
        raise ConfigError(
            f"surface kind {kind.name!r}: geom must be one of {GEOMS}, got {kind.geom!r}"
        )
    if kind.name in SURFACE_REGISTRY and not replace:
        raise ConfigError(
            f"surface kind {kind.name!r} is registered already (replace=True swaps it)"
        )
    SURFACE_REGISTRY[kind.name] = kind


for _kind in (
    PlaneKind(),
    ConvexCylinderKind(),
    ConcaveCylinderKind(),
    SphereKind(),
    WavyKind(),
    FreeformKind(),
):
    register_surface_kind(_kind)
SURFACE_KINDS: tuple[str, ...] = tuple(SURFACE_REGISTRY)  # the built-in kinds


def surface_kind(name: str) -> SurfaceKind:
    """The registered kind called ``name``; ``ConfigError`` lists the valid ones."""
    try:
        return SURFACE_REGISTRY[name]
    except (KeyError, TypeError):
        raise ConfigError(
            f"unknown surface kind {name!r}; valid: {', '.join(SURFACE_REGISTRY)}"
        ) from None


def is_height_field(name: str) -> bool:
    return isinstance(surface_kind(name), HeightFieldKind)


def height(surface: Surface, x: F, y: F) -> F:
    """Height z_local(x, y) [m] of a height-field kind (local frame)."""
    kind = surface_kind(surface.kind)
    if not isinstance(kind, HeightFieldKind):
        raise ConfigError(f"surface kind {surface.kind!r} is not a height field")
    return kind.height(surface.params, x, y)


@dataclass(frozen=True)
class BoundHeightField:
    """A height-field kind bound to one surface's parameters: ``height(x, y)``,
    ``gradient(x, y)`` (the analytic ray cast's ``HeightField``)."""

    kind: HeightFieldKind
    params: dict[str, float]

    def height(self, x: F, y: F) -> F:
        return self.kind.height(self.params, x, y)

    def gradient(self, x: F, y: F) -> tuple[F, F]:
        return self.kind.gradient(self.params, x, y)  # type: ignore[arg-type]


def height_field(surface: Surface) -> BoundHeightField | None:
    """The surface's height function, or None for a kind that is not a height field."""
    kind = surface_kind(surface.kind)
    return BoundHeightField(kind, surface.params) if isinstance(kind, HeightFieldKind) else None


def normal_local(surface: Surface, p_local: F) -> F:
    """Outward unit normal [local frame] of the surface at (or nearest to) ``p_local`` [m]."""
    return surface_kind(surface.kind).normal(surface.params, p_local)


def normal_seen(surface: Surface, p_local: F, d_local: F) -> F:
    """The outward normal [local] where a ray along ``d_local`` meets the surface at
    ``p_local`` (``SurfaceKind.seen_normal``)."""
    return surface_kind(surface.kind).seen_normal(surface.params, p_local, d_local)


def anchor_local(surface: Surface) -> F:
    """The local point the camera is aimed at when an episode starts (on the surface)."""
    return surface_kind(surface.kind).anchor(surface.params)


def sample_surface(
    kind: str,
    rng: np.random.Generator,
    plane_tilt_deg: tuple[float, float],
    radius_m: tuple[float, float] | None = None,
) -> Surface:
    """Draw one surface of ``kind`` from the distributions in the module docstring."""
    drawn = surface_kind(kind)
    if radius_m is not None and hasattr(drawn, "radius_m"):
        drawn = dataclasses.replace(drawn, radius_m=tuple(radius_m))  # type: ignore[type-var]
    return drawn.sample(rng, plane_tilt_deg)


def hfield_grid(surface: Surface, n: int = HFIELD_N, half_extent_m: float = HFIELD_HALF_EXTENT_M):
    """Heights on MuJoCo's n x n hfield grid (row = y, col = x): (z_min, z_range, data01)."""
    xs = np.linspace(-half_extent_m, half_extent_m, n)
    X, Y = np.meshgrid(xs, xs)
    Z = height(surface, X, Y)
    z_min, z_max = float(Z.min()), float(Z.max())
    z_range = max(z_max - z_min, 1e-4)
    return z_min, z_range, ((Z - z_min) / z_range).ravel()
