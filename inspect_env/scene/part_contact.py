"""The arm-part contact test, against the part's triangles (not MuJoCo's convex hull).

MuJoCo collides a mesh geom as its convex hull, so a camera in the waist of a concave part
(inside the hull, clear of the triangles) would read as a contact, and nothing inside the
hull could be inspected. The part's geom therefore never collides in MuJoCo
(``scene.builder.add_part_geoms``), and this test decides instead: every geom of the arm,
bracket and camera housing (geom group ``ARM_GROUP``) is filled with spheres that lie inside
it, and the arm touches the part when the mesh comes closer to a sphere's centre than its
radius (open3d's exact point-triangle distance). Inside-only spheres never report a contact
that is not there; they miss a touch only in the thin rims the spheres leave uncovered (at
most 0.3 of the smallest half-size of a box or cylinder geom, about 1.5 mm for the bracket).

Why not a convex decomposition (CoACD, V-HACD): it approximates the part (its error is what
decides a near touch), costs seconds to minutes per part, and adds a dependency; the distance
query is exact and needs no preprocessing beyond the BVH the truth builds anyway.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from numpy.typing import NDArray

from inspect_env.core.frames import quat_to_matrix
from inspect_env.scene.part_surface import PartGeometry

F = NDArray[np.float64]
ARM_GROUP = 2  # the arm's, bracket's and housing's geoms (models/generate_ur5e.py)


def _grid(half: F, rho: float) -> F:
    """Centres at spacing <= rho over the box [-half, half] (a single centre where half = 0)."""
    axes = []
    for h in half:
        n = max(1, math.ceil(2 * h / rho) + 1) if h > 1e-9 else 1
        axes.append(np.linspace(-h, h, n) if n > 1 else np.zeros(1))
    g = np.meshgrid(*axes, indexing="ij")
    return np.stack([a.ravel() for a in g], axis=1)


def inner_spheres(geom_type: int, size: F) -> tuple[F, F]:
    """Centres (N, 3) [geom frame] and radii (N,) of spheres inside one primitive geom."""
    t = mujoco.mjtGeom
    if geom_type == t.mjGEOM_SPHERE:
        return np.zeros((1, 3)), np.array([size[0]])
    if geom_type == t.mjGEOM_CAPSULE:
        r, h = size[0], size[1]
        c = _grid(np.array([0.0, 0.0, h]), r / 2)
        return c, np.full(len(c), r)
    if geom_type == t.mjGEOM_CYLINDER:
        r, h = size[0], size[1]
        rho = min(r, h)
        ring = r - rho
        c = _grid(np.array([ring, ring, h - rho]), rho)
        c = c[np.hypot(c[:, 0], c[:, 1]) <= ring + 1e-9]
        return c, np.full(len(c), rho)
    if geom_type == t.mjGEOM_BOX:
        rho = float(np.min(size[:3]))
        c = _grid(np.asarray(size[:3]) - rho, rho)
        return c, np.full(len(c), rho)
    # anything else (meshes): its bounding sphere would over-reach; use its centre only
    return np.zeros((1, 3)), np.array([0.0])


class ArmClearance:
    """Clearance of the arm's geoms to one part placed by the surface mocap body."""

    def __init__(self, model: mujoco.MjModel, mocap_id: int) -> None:
        self.mocap_id = mocap_id
        centres, radii, geoms = [], [], []
        for gid in np.nonzero(model.geom_group == ARM_GROUP)[0]:
            c, r = inner_spheres(int(model.geom_type[gid]), model.geom_size[gid])
            centres.append(c)
            radii.append(r)
            geoms.append(np.full(len(r), gid))
        self._centres = np.vstack(centres)
        self._radii = np.concatenate(radii)
        self._geom = np.concatenate(geoms)

    def clearance_m(self, data: mujoco.MjData, geometry: PartGeometry) -> float:
        """Smallest distance [m] between the part's triangles and the arm's inner spheres
        (< 0: touching); spheres clear of the part's bounding box are not queried, and when
        all are, the box's distance is returned (a lower bound, > 0)."""
        xpos = data.geom_xpos[self._geom]
        xmat = data.geom_xmat[self._geom].reshape(-1, 3, 3)
        p_world = xpos + np.einsum("nij,nj->ni", xmat, self._centres)
        R_ws = quat_to_matrix(data.mocap_quat[self.mocap_id])
        p_local = (p_world - data.mocap_pos[self.mocap_id]) @ R_ws
        lo, hi = geometry.part.bounds_m  # a lower bound of the distance: the part's box
        gap = np.linalg.norm(np.maximum(np.maximum(lo - p_local, p_local - hi), 0.0), axis=1)
        near = gap < self._radii
        if not near.any():  # every sphere clear of the box: no query
            return float(np.min(gap - self._radii))
        return float(np.min(geometry.distance(p_local[near]) - self._radii[near]))

    def touching(self, data: mujoco.MjData, geometry: PartGeometry) -> bool:
        return self.clearance_m(data, geometry) < 0.0
