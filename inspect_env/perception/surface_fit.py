"""Local surface fits on point sets, pure numpy: PCA plane, quadric height field, ROI footprint.

All points are ``(N, 3)`` [m] in one frame (the ``cam`` optical frame in perception).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from inspect_env.core.frames import cross3

F = NDArray[np.float64]


def pca_plane(points: F) -> tuple[F, F, F]:
    """Least-squares plane: (unit normal, centroid, eigenvalues ascending) of ``points``.

    The normal is the eigenvector of the smallest eigenvalue of the scatter matrix.
    """
    c = points.mean(axis=0)
    q = points - c
    evals, vecs = np.linalg.eigh(q.T @ q / len(points))
    return vecs[:, 0], c, evals


def pca_planes(points: F) -> tuple[F, F, F]:
    """:func:`pca_plane` of each of ``M`` point sets of one size ``(M, P, 3)``: normals
    ``(M, 3)``, centroids ``(M, 3)``, eigenvalues ``(M, 3)``, the same values bit for bit (the
    same mean, the same BLAS product per set, one batched ``eigh``)."""
    c = points.mean(axis=1)
    q = points - c[:, None, :]
    evals, vecs = np.linalg.eigh(np.matmul(q.transpose(0, 2, 1), q) / points.shape[1])
    return vecs[:, :, 0], c, evals


def tangent_frame(n: F) -> tuple[F, F]:
    """Two unit vectors that complete unit ``n`` to a right-handed frame ``(t1, t2, n)``."""
    ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = cross3(ref, n)
    t1 /= np.sqrt(t1 @ t1)
    return t1, cross3(n, t1)


@dataclass(frozen=True)
class HeightField:
    """Points as heights over the tangent frame ``(t1, t2, n)`` at ``origin``.

    ``design`` is ``(M, 6)``: ``1, x, y, x^2, x y, y^2`` with ``x, y`` divided by ``scale_m``
    (conditioning); ``h`` [m] the heights along ``n``.
    """

    origin: F
    n: F
    t1: F
    t2: F
    scale_m: float
    design: F
    h: F


def height_field(points: F, origin: F, n: F, scale_m: float) -> HeightField:
    """Express ``points`` ``(M, 3)`` [m] as a height field over the plane ``(origin, n)``."""
    t1, t2 = tangent_frame(n)
    q = points - origin
    x, y, h = q @ (t1 / scale_m), q @ (t2 / scale_m), q @ n
    A = np.empty((len(points), 6))
    A[:, 0], A[:, 1], A[:, 2] = 1.0, x, y
    A[:, 3], A[:, 4], A[:, 5] = x * x, x * y, y * y
    return HeightField(origin, n, t1, t2, scale_m, A, h)


@dataclass(frozen=True)
class QuadricFit:
    """``h(x, y) = a + b x + c y + d x^2 + e x y + f y^2`` fitted to a :class:`HeightField`.

    ``coef`` holds ``a..f`` in the field's normalised coordinates, ``kappa_max`` is the
    largest principal curvature magnitude [1/m], ``grad_sigma`` the 1-sigma statistical
    uncertainty of the slope at the origin [rad], ``residuals`` [m] of every field point.
    A plane fit (``terms == 3``) has zero curvature terms.
    """

    field: HeightField
    coef: F
    kappa_max: float
    grad_sigma: float
    residuals: F
    rss: float  # residual sum of squares of the fitted points [m^2]
    n_fit: int  # points fitted
    terms: int  # 6: quadric, 3: plane

    def point_normal(self, x_m: float = 0.0, y_m: float = 0.0) -> tuple[F, F]:
        """Surface point [m] and unit normal (on the side of ``field.n``) at ``(x, y)`` [m]."""
        f, (a, b, c, d, e, g) = self.field, self.coef
        x, y = x_m / f.scale_m, y_m / f.scale_m
        h = a + b * x + c * y + d * x * x + e * x * y + g * y * y
        hx = (b + 2 * d * x + e * y) / f.scale_m
        hy = (c + e * x + 2 * g * y) / f.scale_m
        normal = f.n - hx * f.t1 - hy * f.t2
        return f.origin + x_m * f.t1 + y_m * f.t2 + h * f.n, normal / np.sqrt(normal @ normal)

    def hit(self, direction: F) -> tuple[F, F] | None:
        """Where the line ``origin + s * direction`` meets the fitted surface: (point, normal).

        ``direction`` is a unit 3-vector; the root nearest the origin is taken. None if the
        line misses the fitted surface."""
        f = self.field
        u1, u2, u3 = direction @ f.t1, direction @ f.t2, direction @ f.n
        a, b, c, d, e, g = self.coef / np.array([1, f.scale_m, f.scale_m, *[f.scale_m**2] * 3])
        a2 = d * u1 * u1 + e * u1 * u2 + g * u2 * u2  # h(s u1, s u2) - s u3 = a2 s^2 + a1 s + a
        a1 = b * u1 + c * u2 - u3
        disc = a1 * a1 - 4.0 * a2 * a
        if disc < 0.0 or (a1 == 0.0 and a2 == 0.0):
            return None
        q = -0.5 * (a1 + math.copysign(math.sqrt(disc), a1))
        roots = [
            r
            for r in ((q / a2) if a2 != 0.0 else None, (a / q) if q != 0.0 else None)
            if r is not None
        ]
        s = min(roots, key=abs)
        _, normal = self.point_normal(s * u1, s * u2)
        return f.origin + s * direction, normal


def fit_quadric(field: HeightField, mask: NDArray[np.bool_], terms: int = 6) -> QuadricFit | None:
    """Least-squares fit to the field points selected by ``mask``; None if singular.

    ``terms=6``: the full quadric; ``terms=3``: a plane ``a + b x + c y`` (zero curvature).
    """
    n_fit = int(np.count_nonzero(mask))
    if n_fit < 4 * terms:
        return None
    every = n_fit == len(field.h)  # no copy of the design matrix when all points are fitted
    Af = field.design[:, :terms] if every else field.design[mask, :terms]
    hf = field.h if every else field.h[mask]
    AtA = Af.T @ Af
    evals, vecs = np.linalg.eigh(AtA)  # one decomposition: conditioning check and inverse
    if not evals[0] > 1e-10 * evals[-1]:
        return None
    AtA_inv = (vecs / evals) @ vecs.T
    coef = np.zeros(6)
    coef[:terms] = AtA_inv @ (Af.T @ hf)
    res = field.h - field.design[:, :terms] @ coef[:terms]
    r_fit = res if every else res[mask]
    rss = float(r_fit @ r_fit)
    s2 = field.scale_m**2
    # Largest |eigenvalue| of the Hessian [[2d, e], [e, 2f]] / s^2, in closed form.
    d, e, f = coef[3] / s2, coef[4] / s2, coef[5] / s2
    kappa = abs(d + f) + math.sqrt((d - f) ** 2 + e * e)
    var = rss / max(n_fit - terms, 1)
    grad_sigma = math.sqrt(max(var * (AtA_inv[1, 1] + AtA_inv[2, 2]), 0.0)) / field.scale_m
    return QuadricFit(field, coef, kappa, grad_sigma, res, rss, n_fit, terms)


def curvature_significant(quad: QuadricFit, plane: QuadricFit, f_crit: float) -> bool:
    """F-test of the nested models on the same points: does the quadric explain
    significantly more than the plane (``F > f_crit``)?"""
    dof = max(quad.n_fit - 6, 1)
    f = ((plane.rss - quad.rss) / 3.0) / max(quad.rss / dof, 1e-300)
    return f > f_crit


def fit_trimmed(field: HeightField, thr: float, f_crit: float):
    """Quadric fit, trimmed twice (robust: 3 MAD; then residuals < ``thr`` [m]), replaced by
    a plane if the F-test finds the curvature terms insignificant (``F <= f_crit``).

    Returns ``(fit, inlier mask over the field)``, or None when a fit is singular."""
    sel = np.ones(len(field.h), dtype=bool)
    for robust in (True, False):
        fit = fit_quadric(field, sel)
        if fit is None:
            return None
        res = np.abs(fit.residuals)
        sel = res < (max(thr, 4.45 * float(np.median(res[sel]))) if robust else thr)
    quad, plane = fit_quadric(field, sel), fit_quadric(field, sel, terms=3)
    if quad is None or plane is None:
        return None
    return (quad if curvature_significant(quad, plane, f_crit) else plane), sel


def patch_candidates(p: F, n: F, o: F, r: float, thr: float, min_radius_m: float):
    """Indices of the points in the ball ``(o, r)`` within the band ``|h| < thr + r^2 /
    (2 R_min)`` of the plane ``(o, n)``: a surface of radius >= ``min_radius_m`` fits in it."""
    d = p - o
    band = min(thr + 0.5 * r * r / min_radius_m, r)
    keep = (np.einsum("ij,ij->i", d, d) < r * r) & (np.abs(d @ n) < band)
    return np.flatnonzero(keep)


def inlier_ratio(p: F, inlier: NDArray[np.bool_], n: F, o: F, r: float) -> float:
    """Inliers among the points whose ray (from the origin) meets the plane ``(o, n)``
    within ``0.9 r`` of ``o``: outliers anywhere along those rays count against it."""
    with np.errstate(divide="ignore", invalid="ignore"):
        hit = p * ((n @ o) / (p @ n))[:, None]
    d = hit - o
    inner = np.einsum("ij,ij->i", d, d) < (0.9 * r) ** 2
    n_inner = int(np.count_nonzero(inner))
    return int(np.count_nonzero(inner & inlier)) / n_inner if n_inner else 0.0


def footprint_radius(n: F, pivot: F, x_edges: tuple[float, float], y_edges: tuple[float, float]):
    """Radius [m] of the largest disc about ``pivot`` in the plane ``(n, pivot)`` that the
    ROI's view contains; the ROI's edges are the normalised image coordinates ``x = X / Z``
    and ``y = Y / Z`` of its first and last pixel columns and rows."""
    m = np.array(
        [
            [1.0, 0.0, -x_edges[0]],
            [1.0, 0.0, -x_edges[1]],
            [0.0, 1.0, -y_edges[0]],
            [0.0, 1.0, -y_edges[1]],
        ]
    )
    m /= np.linalg.norm(m, axis=1, keepdims=True)  # normals of the edge planes (through 0)
    sin_between = np.sqrt(np.maximum(1.0 - (m @ n) ** 2, 0.0))
    with np.errstate(divide="ignore"):
        d = np.abs(m @ pivot) / sin_between  # in-plane distance from pivot to each edge line
    return float(np.min(d))


def axis_pivot(n: F, p_on_plane: F, min_cos: float) -> tuple[F, str]:
    """The optical axis' hit on plane ``n . (p - p_on_plane) = 0``; else ``p_on_plane``."""
    if abs(n[2]) >= min_cos:
        t = float(n @ p_on_plane) / n[2]
        if t > 0:
            return np.array([0.0, 0.0, t]), "axis"
    return np.asarray(p_on_plane, float), "centroid"
