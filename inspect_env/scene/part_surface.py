"""A loaded :class:`~inspect_env.scene.part.Part` as a surface kind, and exact queries on it.

:class:`PartGeometry` answers the questions the env asks of the mesh itself (not of MuJoCo's
convex hull), in the part frame [m], through open3d's ``RaycastingScene`` (Embree BVH,
float32, built lazily so an env can cross a process fork before its first query):

- :meth:`~PartGeometry.cast`: first hit of rays: distance, triangle, barycentric coordinates;
- :meth:`~PartGeometry.normal_at`: the truth normal at a hit, the corner normals of the hit
  triangle interpolated with its barycentric coordinates (smooth corners give the
  interpolated normal, faceted corners the facet's own: ``Part.corner_normals``);
- :meth:`~PartGeometry.distance`: unsigned distance of points to the triangles (the arm's
  clearance test, :mod:`inspect_env.scene.part_contact`).

:class:`PartKind` puts a part in the surface registry (``scene.surfaces``) under the name
``part:<file stem>@<key>``; its ``normal`` is the truth normal at the mesh point nearest to the
given point, turned toward the viewer where one is given (:meth:`PartKind.seen_normal`: an
open mesh has no inside, so the side the camera looks at is the one that counts).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from inspect_env.scene.part import Part
from inspect_env.scene.surfaces import (
    SURFACE_REGISTRY,
    Surface,
    SurfaceKind,
    register_surface_kind,
)

F = NDArray[np.float64]
PART_KIND_PREFIX = "part:"


class PartGeometry:
    """Exact ray and distance queries on one part's triangles [part frame, m]."""

    def __init__(self, part: Part) -> None:
        self.part = part
        self._scene: Any = None
        self._arrays: tuple[NDArray, ...] = ()

    def _ensure(self) -> Any:
        if self._scene is None:
            import open3d as o3d

            scene = o3d.t.geometry.RaycastingScene()
            # from_numpy shares the arrays: they are kept alive with the scene
            self._arrays = (
                np.ascontiguousarray(self.part.vertices, dtype=np.float32),
                np.ascontiguousarray(self.part.faces, dtype=np.uint32),
            )
            scene.add_triangles(*(o3d.core.Tensor.from_numpy(a) for a in self._arrays))
            self._scene = scene
        return self._scene

    def cast(self, origins: F, directions: F) -> tuple[F, NDArray[np.int64], F]:
        """Rays (N, 3) + (N, 3) unit: distance (N,) [m] (inf on a miss), triangle (N,) (-1 on a
        miss) and barycentric coordinates (N, 3) of the first hit."""
        import open3d as o3d

        rays = np.ascontiguousarray(
            np.hstack([np.atleast_2d(origins), np.atleast_2d(directions)]), dtype=np.float32
        )
        out = self._ensure().cast_rays(o3d.core.Tensor.from_numpy(rays))
        t = out["t_hit"].numpy().astype(np.float64)
        tri = out["primitive_ids"].numpy().astype(np.int64)
        uv = out["primitive_uvs"].numpy().astype(np.float64)
        miss = ~np.isfinite(t)
        tri[miss] = -1
        bary = np.column_stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]])
        return t, tri, bary

    def normal_at(self, tri: NDArray[np.int64], bary: F) -> F:
        """Truth normals (N, 3) at hits (triangle, barycentric), outward by the winding."""
        n = np.einsum("nk,nkj->nj", bary, self.part.corner_normals[tri])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def closest(self, points: F) -> tuple[F, NDArray[np.int64], F]:
        """Nearest mesh points (N, 3), their triangles (N,) and barycentric coordinates."""
        import open3d as o3d

        q = np.ascontiguousarray(np.atleast_2d(points), dtype=np.float32)
        out = self._ensure().compute_closest_points(o3d.core.Tensor.from_numpy(q))
        tri = out["primitive_ids"].numpy().astype(np.int64)
        uv = out["primitive_uvs"].numpy().astype(np.float64)
        bary = np.column_stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]])
        return out["points"].numpy().astype(np.float64), tri, bary

    def distance(self, points: F) -> F:
        """Unsigned distance (N,) [m] of points (N, 3) to the triangles."""
        import open3d as o3d

        q = np.ascontiguousarray(np.atleast_2d(points), dtype=np.float32)
        return self._ensure().compute_distance(o3d.core.Tensor.from_numpy(q)).numpy().astype(float)

    def __getstate__(self) -> dict[str, Any]:  # the Embree scene does not pickle: rebuild it
        return {"part": self.part, "_scene": None, "_arrays": ()}


class PartKind(SurfaceKind):
    """A loaded part as a surface kind (drawn by its own mesh geom, ``geom = "mesh"``)."""

    geom: ClassVar[str] = "mesh"

    def __init__(self, part: Part) -> None:
        self.name = f"{PART_KIND_PREFIX}{Path(part.path).stem}@{part.key}"  # type: ignore[misc]
        self.part = part
        self.geometry = PartGeometry(part)

    def sample(self, rng: np.random.Generator, plane_tilt_deg: tuple[float, float]) -> Surface:
        return Surface(self.name)  # the pose is drawn by the start sampler (part_start)

    def normal(self, params: dict[str, float], p_local: F) -> F:
        _, tri, bary = self.geometry.closest(np.asarray(p_local, float)[None])
        return self.geometry.normal_at(tri, bary)[0]

    def seen_normal(self, params: dict[str, float], p_local: F, d_local: F) -> F:
        """The truth normal where the ray arriving along ``d_local`` meets the mesh at
        ``p_local`` (the triangle the ray hits, found by re-casting it from 1 mm before the
        point), turned to face the ray's origin."""
        d = np.asarray(d_local, float)
        t, tri, bary = self.geometry.cast((np.asarray(p_local, float) - 1e-3 * d)[None], d[None])
        if tri[0] < 0 or abs(t[0] - 1e-3) > 1e-3:  # grazing: the nearest triangle instead
            n = self.normal(params, p_local)
        else:
            n = self.geometry.normal_at(tri, bary)[0]
        return -n if float(n @ d) > 0 else n

    def anchor(self, params: dict[str, float]) -> F:
        return np.zeros(3)


def register_part(part: Part) -> PartKind:
    """The registered kind of ``part`` (one per content + loading options, made once)."""
    kind = PartKind(part)
    existing = SURFACE_REGISTRY.get(kind.name)
    if isinstance(existing, PartKind):
        return existing
    register_surface_kind(kind)
    return kind


def is_part_kind(name: str) -> bool:
    return name.startswith(PART_KIND_PREFIX)
