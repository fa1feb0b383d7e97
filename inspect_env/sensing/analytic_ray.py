"""Analytic ray casting against the scene's geoms: the fast path of the ROI ray cast.

``mj_multiRay`` tests every geom of the group, and a height field cell by cell along each
ray's path (2-4.6 ms for the 1296 ROI rays of a tilted height field). The scene holds only
two visible geoms (``scene.builder``: the table plane and the active surface geom), each with
a closed form, so the ROI can be cast in a few numpy passes over all rays at once:

- table (``mjGEOM_PLANE``): the plane through the geom's origin, front face only, inside the
  rendered rectangle (``size[:2]``), as MuJoCo's plane ray test;
- plane kind (``mjGEOM_BOX``): slab intersection with the box (top, sides and all);
- ``cyl_convex`` (``mjGEOM_CYLINDER``): the quadratic of the side, and the two end disks;
- ``sphere`` (``mjGEOM_SPHERE``): the quadratic;
- the height-field kinds (``mjGEOM_HFIELD``): the kind's own smooth ``height(x, y)`` (the
  function ``inspect_env.scene.surfaces.hfield_grid`` samples for MuJoCo's grid; passed in as a
  :class:`HeightField`, this layer imports nothing of the scene), root of
  ``f(t) = z(t) - h(x(t), y(t))`` by Newton steps with the kind's analytic gradient, from the
  tangent plane where the bundle's central ray meets the field (2 steps on the built-in kinds).

Agreement with ``mj_multiRay`` (``tests/test_analytic_ray.py``): the closed forms hit the same
geometry, to rounding (< 1e-9 m). On a height field MuJoCo hits the piecewise-linear
triangulation of the 96 x 96 grid (4.6 mm cells) and this module the smooth surface those
nodes sample, so the two differ by the triangulation's sag, at most ``kappa * cell^2 / 8``
along the normal (about 0.03 mm for the most curved wavy surface, below 0.01 mm for most
scenes; the test bounds the measured difference). Where the smooth function has a kink (the
concave cylinder's rim, clipped at 98 % of the radius, where the slope drops from ~5 to 0) the
triangulation cuts the corner within one cell: rays that graze the rim differ by up to a few
mm (2.8 mm measured over the full field of view; the ROI rarely sees the rim).

A ray is handed to MuJoCo instead (one ``mj_multiRay`` over those rays) wherever the
closed form could pick the wrong root: on a height field, when it enters the box through a
side or the bottom, when its hit lies within one grid cell of the field's edge, or when the
field is steep enough along the ray that ``f`` need not be monotonic (then several roots are
possible and the first is wanted; the bound is the largest grid gradient near the ROI, with a
margin). A scene with any other visible geom (a mesh part) is cast by ``mj_multiRay`` whole.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import mujoco
import numpy as np
from numpy.typing import NDArray

F = NDArray[np.float64]


class HeightField(Protocol):
    """A surface ``z = height(x, y)`` in its local frame [m], with its gradient; the scene's
    height-field kinds bound to their parameters (``scene.surfaces.height_field``)."""

    def height(self, x: F, y: F) -> F: ...

    def gradient(self, x: F, y: F) -> tuple[F, F]: ...


_MISS = np.inf
_GEOM = mujoco.mjtGeom
_HFIELD_ITERS = 12  # Newton iterations at most (2-3 from the tangent plane)
_NEWTON_STEP_M = 1e-6  # Newton step below which a height-field root is taken as found
_MJ_CUTOFF_M = 1e3  # mj_multiRay's cutoff for the doubtful rays (the range is applied after)
_MONOTONE_MARGIN = 0.8  # f is monotonic along a ray where G tan(angle) < this (G: gradient bound)


def _to_local(origin: F, dirs: F, pos: F, mat: F) -> tuple[F, F]:
    """Ray origin (3,) and directions (n, 3) in the frame (pos, 3x3 mat)."""
    R = mat.reshape(3, 3)
    return R.T @ (origin - pos), dirs @ R


def ray_plane(o: F, d: F, size: F) -> F:
    """Distance to a MuJoCo plane (local z = 0, front face, |x|, |y| <= size[:2] where > 0)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o[2] / d[:, 2]
    x = o[0] + t * d[:, 0]
    y = o[1] + t * d[:, 1]
    ok = (d[:, 2] < -1e-15) & (t >= 0)
    if size[0] > 0:
        ok &= np.abs(x) <= size[0]
    if size[1] > 0:
        ok &= np.abs(y) <= size[1]
    return np.where(ok, t, _MISS)


def _slab(o: F, d: F, lo: F, hi: F) -> tuple[F, F, NDArray[np.intp]]:
    """Entry and exit distances of rays through the box [lo, hi], and the entry face's axis."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1 = (lo - o) * inv
        t2 = (hi - o) * inv
    near = np.fmin(t1, t2)
    far = np.fmax(t1, t2)
    axis = np.argmax(near, axis=1)
    return near.max(axis=1), far.min(axis=1), axis


def ray_box(o: F, d: F, size: F) -> F:
    """Distance to a box of half sizes ``size`` (centred, local frame)."""
    t_in, t_out, _ = _slab(o, d, -size, size)
    return np.where((t_out >= t_in) & (t_in >= 0), t_in, _MISS)


def ray_sphere(o: F, d: F, size: F) -> F:
    """Distance to a sphere of radius ``size[0]`` (centred); unit directions."""
    b = d @ o
    c = float(o @ o) - size[0] ** 2
    disc = b * b - c
    with np.errstate(invalid="ignore"):
        t = -b - np.sqrt(disc)
    return np.where((disc >= 0) & (t >= 0), t, _MISS)


def ray_cylinder(o: F, d: F, size: F) -> F:
    """Distance to a capped cylinder along local z (radius ``size[0]``, half length ``size[1]``)."""
    r, h = size[0], size[1]
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2.0 * (o[0] * d[:, 0] + o[1] * d[:, 1])
    c = o[0] ** 2 + o[1] ** 2 - r * r
    disc = b * b - 4.0 * a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = (-b - np.sqrt(disc)) / (2.0 * a)
        z = o[2] + t_side * d[:, 2]
        side = np.where((disc >= 0) & (a > 1e-15) & (t_side >= 0) & (np.abs(z) <= h), t_side, _MISS)
        best = side
        for cap in (-h, h):
            t = (cap - o[2]) / d[:, 2]
            x = o[0] + t * d[:, 0]
            y = o[1] + t * d[:, 1]
            hit = (t >= 0) & (x * x + y * y <= r * r)
            best = np.fmin(best, np.where(hit, t, _MISS))
    return best


class AnalyticScene:
    """Casts rays against the visible geoms of one scene model (see the module docstring).

    ``field`` (:meth:`set_height_field`) is the episode's height function, which a height
    field's rays use; the model's geom groups tell which geoms are visible now.
    """

    def __init__(self, model: mujoco.MjModel, group: int = 0) -> None:
        self.model = model
        self.group = group
        self.field: HeightField | None = None
        self._grad: tuple[HeightField, F] | None = None  # |grad h| on the grid, per field
        self.fallback_rays = 0  # rays of the last cast MuJoCo cast (for tests, profiles)
        self._groups = np.zeros(6, dtype=np.uint8)
        self._groups[group] = 1
        self._casters: dict[int, Callable[[F, F, F], F]] = {
            int(_GEOM.mjGEOM_PLANE): ray_plane,
            int(_GEOM.mjGEOM_BOX): ray_box,
            int(_GEOM.mjGEOM_SPHERE): ray_sphere,
            int(_GEOM.mjGEOM_CYLINDER): ray_cylinder,
        }

    def set_height_field(self, field: HeightField | None) -> None:
        """The visible height field's smooth function (None: the scene shows none)."""
        self.field = field

    def supported(self) -> bool:
        """True if every visible geom has a closed form here."""
        for g in np.flatnonzero(self.model.geom_group == self.group).tolist():
            kind = int(self.model.geom_type[g])
            if kind == int(_GEOM.mjGEOM_HFIELD):
                if self.field is None:
                    return False
            elif kind not in self._casters:
                return False
        return True

    def cast(self, data: mujoco.MjData, origin: F, dirs: F, max_range_m: float) -> F:
        """Distances [m] along unit ``dirs`` (n, 3) [world] from ``origin``; -1 on a miss."""
        m = self.model
        best = np.full(len(dirs), _MISS)
        plane_best = np.full(len(dirs), _MISS)
        self.fallback_rays = 0
        for g in np.flatnonzero(m.geom_group == self.group).tolist():
            o, d = _to_local(origin, dirs, data.geom_xpos[g], data.geom_xmat[g])
            kind = int(m.geom_type[g])
            if kind == int(_GEOM.mjGEOM_HFIELD):
                t = self._hfield(data, g, o, d, origin, dirs)
            else:
                t = self._casters[kind](o, d, m.geom_size[g])
                if kind == int(_GEOM.mjGEOM_PLANE):
                    # MuJoCo's cutoff is a bounding-volume test, which a plane always passes:
                    # its hits beyond the range are kept, as mj_multiRay keeps them
                    plane_best = np.fmin(plane_best, t)
                    continue
            best = np.fmin(best, t)
        best = np.where(best <= max_range_m, best, _MISS)
        best = np.fmin(best, plane_best)
        return np.where(np.isfinite(best), best, -1.0)

    # --- height field ------------------------------------------------------------------------
    def _grad_grid(self, field: HeightField, n: int, half: F) -> F:
        if self._grad is None or self._grad[0] is not field:
            xs = np.linspace(-half[0], half[0], n)
            ys = np.linspace(-half[1], half[1], n)
            X, Y = np.meshgrid(xs, ys)
            gy, gx = np.gradient(field.height(X, Y), ys, xs)
            self._grad = (field, np.hypot(gx, gy))
        return self._grad[1]

    def _hfield(self, data, g: int, o: F, d: F, origin: F, dirs: F) -> F:
        """Rays against the smooth height field of the episode's surface (geom frame)."""
        m = self.model
        field = self.field
        if field is None:
            raise ValueError("AnalyticScene: a height field is visible but none was set")
        hf = int(m.geom_dataid[g])
        size = m.hfield_size[hf]
        n_cols = int(m.hfield_ncol[hf])
        z_off = float(m.geom_pos[g][2])  # geom frame z = surface frame z - z_off
        half = size[:2]
        cell = 2.0 * float(half[0]) / (n_cols - 1)
        top = float(size[2]) + 1e-3  # the smooth surface may rise above the grid's top node
        lo = np.array([-half[0], -half[1], -float(size[3])])
        hi = np.array([half[0], half[1], top])
        t_in, t_out, face = _slab(o, d, lo, hi)
        through = (t_out >= t_in) & (t_out >= 0)
        t_in = np.maximum(t_in, 0.0)

        out = np.full(len(d), _MISS)
        doubt = through & (face != 2)  # enters through a side or the bottom: MuJoCo's walls
        idx = np.flatnonzero(through & ~doubt)
        if idx.size:
            dd, a, b = d[idx], t_in[idx], t_out[idx]
            # f is monotonic along a ray where the slope bound G x tan(angle) < margin
            grad = self._grad_grid(field, n_cols, half)
            p0 = o + a[:, None] * dd
            p1 = o + b[:, None] * dd
            xy_lo = np.minimum(p0[:, :2], p1[:, :2]).min(axis=0) - cell
            xy_hi = np.maximum(p0[:, :2], p1[:, :2]).max(axis=0) + cell
            c0 = np.clip(np.floor((xy_lo + half) / cell).astype(int), 0, n_cols - 1)
            c1 = np.clip(np.ceil((xy_hi + half) / cell).astype(int), 0, n_cols - 1)
            g_max = 1.25 * float(grad[c0[1] : c1[1] + 1, c0[0] : c1[0] + 1].max()) + 1e-3
            tan = np.hypot(dd[:, 0], dd[:, 1]) / np.maximum(-dd[:, 2], 1e-12)
            steep = (g_max * tan >= _MONOTONE_MARGIN) | (dd[:, 2] >= 0)
            F_t = _field_fn(field, o, dd, z_off)
            t0 = _tangent_start(field, o, dd, a, b, z_off)
            t, ok = _newton(F_t, t0)
            ok &= np.isfinite(t)
            p = o + t[:, None] * dd
            edge = (np.abs(p[:, 0]) > half[0] - cell) | (np.abs(p[:, 1]) > half[1] - cell)
            # f monotonic on [a, b]: a root there is the one root; a root outside [a, b] is a
            # miss only if f stays above the field to the exit (Newton may have left [a, b]
            # for another root beyond it while one lies inside)
            inside = (t >= a) & (t <= b)
            gone = np.flatnonzero(~inside & ok & ~steep)
            if gone.size:
                f_exit, _ = F_t(b[gone], gone)
                ok[gone[f_exit <= 0]] = False
            bad = steep | ~ok | (edge & inside)
            doubt[idx[bad]] = True
            good = ~bad & inside
            out[idx[good]] = t[good]
        rays = np.flatnonzero(doubt)
        self.fallback_rays = int(rays.size)
        if rays.size:  # MuJoCo's own hit of this geom, for the doubtful rays
            out[rays] = self._mj_rays_geom(data, g, origin, dirs[rays])
        return out

    def _mj_rays_geom(self, data: mujoco.MjData, g: int, origin: F, dirs: F) -> F:
        """``mj_multiRay`` distances of ``dirs`` where geom ``g`` is the nearest hit (a nearer
        table hit is the table caster's), else a miss."""
        n = len(dirs)
        dist, gid = np.zeros(n), np.zeros(n, dtype=np.int32)
        mujoco.mj_multiRay(
            self.model,
            data,
            origin,
            np.ascontiguousarray(dirs).ravel(),
            self._groups,
            1,
            -1,
            gid,
            dist,
            None,
            n,
            _MJ_CUTOFF_M,
        )
        return np.where((dist >= 0) & (gid == g), dist, _MISS)


def _field_fn(field: HeightField, o: F, d: F, z_off: float):
    """``F(t, rows)``: f = z - h and df/dt along the rays ``rows`` (all when None) of (o, d)."""

    def F(t: F, rows: NDArray[np.intp] | None = None) -> tuple[F, F]:
        dr = d if rows is None else d[rows]
        x = o[0] + t * dr[:, 0]
        y = o[1] + t * dr[:, 1]
        z = o[2] + t * dr[:, 2]
        gx, gy = field.gradient(x, y)
        f = z - (field.height(x, y) - z_off)
        return f, dr[:, 2] - gx * dr[:, 0] - gy * dr[:, 1]

    return F


def _newton(F, t: F, step_tol: float = _NEWTON_STEP_M) -> tuple[F, NDArray[np.bool_]]:
    """Newton on ``F`` (see :func:`_field_fn`) from ``t``: (t, converged). Stops once every
    step is below ``step_tol``: convergence is quadratic, so the error left after a step of
    size s is about (|f''| / 2|f'|) s^2 (< 1e-11 m at s = 1e-6 m for radii >= 5 cm)."""
    for _ in range(_HFIELD_ITERS):
        f, slope = F(t)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = f / slope
        t = t - step
        if float(np.max(np.abs(step))) <= step_tol:  # NaN compares False: keeps iterating
            return t, np.ones(len(t), dtype=bool)
    return t, np.abs(step) <= step_tol


def _tangent_start(field: HeightField, o: F, d: F, a: F, b: F, z_off: float) -> F:
    """Each ray's distance to the field's tangent plane where the bundle's central ray meets
    it (that ray found by Newton from its entry into the box)."""
    c = int(np.argmax(d @ d.mean(axis=0)))  # the ray nearest the bundle's mean direction
    Fc = _field_fn(field, o, d[c : c + 1], z_off)
    tc, _ = _newton(Fc, a[c : c + 1].copy(), step_tol=1e-5)
    if not (np.isfinite(tc[0]) and a[c] <= tc[0] <= b[c]):
        return a.copy()
    p = o + tc[0] * d[c]
    gx, gy = field.gradient(np.array([p[0]]), np.array([p[1]]))
    n = np.array([-float(np.asarray(gx).ravel()[0]), -float(np.asarray(gy).ravel()[0]), 1.0])
    den = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = np.where(np.abs(den) > 1e-9, ((p - o) @ n) / den, a)
    return np.clip(t0, a, b)
