"""A part given as a mesh file (STL binary or ASCII, OBJ, PLY): loading, units, normals.

:func:`load_part` reads the file with open3d (a core dependency already: C++ readers for all
three formats; its ``RaycastingScene`` gives the exact ray hits with barycentric coordinates
and the closest-point queries that the truth and the contact test need, so one library does
all of it), welds duplicated vertices (STL stores none shared), scales to metres
(``units`` m / mm / in, times ``scale``) and returns a frozen :class:`Part`.

Normals (outward is the winding's side, STL's rule; a closed mesh wound inside-out is turned
over): per face, per vertex (angle-weighted mean of the faces around it) and per corner, the
normal the ground truth interpolates with the hit's barycentric coordinates. Which corner
normals depends on ``normals``:

- ``smooth``: every corner takes its vertex normal (a CAD tessellation of a smooth surface:
  adjacent facets of a 10 cm radius at 2-3 mm differ by 1-2 deg, which is error, not shape);
- ``faceted``: every corner takes its face normal (a part that really is flat facets);
- ``auto`` (default): a corner averages the faces around its vertex whose normal is within
  ``crease_angle_deg`` (30 deg) of its own face's: smooth across tessellation edges, sharp at
  creases (a machined edge, a chamfer), so a mixed part gets both.

Classification (shown, and recorded): an interior edge is *flat* when its two faces differ by
less than 0.5 deg, a *crease* when by ``crease_angle_deg`` or more, else *curved*.
``crease_fraction`` = creases / (curved + creases); the part is ``smooth`` below 2 %,
``faceted`` above 50 %, else ``mixed``.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from inspect_env.core.errors import ModelError

F = NDArray[np.float64]
PART_UNITS: dict[str, float] = {"m": 1.0, "mm": 1e-3, "in": 0.0254}  # metres per file unit
PART_NORMALS = ("auto", "smooth", "faceted")
PART_SUFFIXES = (".stl", ".obj", ".ply")
CREASE_ANGLE_DEG = 30.0
FLAT_EDGE_DEG = 0.5
# A part the UR5e can inspect: larger than a D405 ROI footprint, smaller than the arm's reach
# times two. Outside these the file's units are almost surely not the ones given.
PART_EXTENT_M = (0.01, 2.0)
_MAGIC = {b"\x89PNG": "a PNG image", b"\xff\xd8\xff": "a JPEG image", b"%PDF": "a PDF",
          b"PK\x03\x04": "a zip archive", b"GIF8": "a GIF image"}  # fmt: skip


class PartError(ModelError):
    """A part file is missing, unreadable, empty, malformed or at implausible units."""


@dataclass(frozen=True, eq=False)
class Part:
    """One part, in metres, in the file's own frame (scaled).

    Attributes:
        path: the file (absolute). sha256: of its bytes. units, scale: as loaded
            (metres per file unit is ``PART_UNITS[units] * scale``).
        normals: the requested mode (``PART_NORMALS``); classification: ``smooth``,
            ``faceted`` or ``mixed``; crease_fraction: see the module docstring.
        vertices (V, 3) [m]; faces (F, 3) vertex indices, counter-clockwise seen from outside;
        face_normals (F, 3); vertex_normals (V, 3); corner_normals (F, 3, 3) the normals the
        truth interpolates; face_areas (F,) [m^2]; closed: every edge has two faces (a solid;
        wound inside-out, it was turned over).
    """

    path: str
    sha256: str
    units: str
    scale: float
    normals: str
    classification: str
    crease_fraction: float
    vertices: F
    faces: NDArray[np.int32]
    face_normals: F
    vertex_normals: F
    corner_normals: F
    face_areas: F
    closed: bool

    @property
    def n_triangles(self) -> int:
        return int(self.faces.shape[0])

    @cached_property
    def bounds_m(self) -> tuple[F, F]:
        """Axis-aligned bounds (lo, hi) [m] in the part frame."""
        return self.vertices.min(axis=0), self.vertices.max(axis=0)

    @property
    def key(self) -> str:
        """Short id of content and loading options (the surface kind's name uses it)."""
        text = f"{self.sha256}:{self.units}:{self.scale!r}:{self.normals}"
        return hashlib.sha256(text.encode()).hexdigest()[:10]

    def record(self) -> dict[str, object]:
        """What results.json keeps of the part (enough to find and rebuild it)."""
        return {
            "path": self.path,
            "sha256": self.sha256,
            "units": self.units,
            "scale": self.scale,
            "normals": self.normals,
            "classification": self.classification,
            "n_triangles": self.n_triangles,
        }


def shipped_parts() -> tuple[str, ...]:
    """The parts shipped in ``inspect_env.models`` (``models/generate_parts.py``), sorted."""
    import inspect_env.models as models

    folder = Path(models.__file__).with_name("parts")
    files = sorted(p for p in folder.glob("*") if p.suffix.lower() in PART_SUFFIXES)
    return tuple(str(p) for p in files)


def load_part(
    path: str | Path,
    units: str = "m",
    scale: float = 1.0,
    normals: str = "auto",
    crease_angle_deg: float = CREASE_ANGLE_DEG,
) -> Part:
    """Read ``path`` into a :class:`Part`; :class:`PartError` (one line) on bad input."""
    p = _check_args(path, units, scale, normals)
    raw = p.read_bytes()
    vertices, faces = _read_mesh(p, raw)
    factor = PART_UNITS[units] * float(scale)
    _check_extent(p, vertices, units, scale)
    vertices = vertices * factor
    closed = _closed(faces)
    faces, fn, areas = _face_geometry(vertices, faces, p)
    if closed and _signed_volume(vertices, faces) < 0:  # inside-out: turn it over
        faces, fn = faces[:, ::-1].copy(), -fn
    classification, fraction = classify(faces, fn, crease_angle_deg)
    mode = "smooth" if normals == "auto" and fraction == 0.0 else normals  # no crease anywhere
    vn, corners = _corner_normals(vertices, faces, fn, mode, crease_angle_deg)
    arrays = [vertices, faces, fn, vn, corners, areas]
    for a in arrays:
        a.setflags(write=False)
    return Part(
        str(p), hashlib.sha256(raw).hexdigest(), units, float(scale), normals, classification,
        fraction, vertices, faces, fn, vn, corners, areas, closed,
    )  # fmt: skip


def _check_args(path: str | Path, units: str, scale: float, normals: str) -> Path:
    p = Path(path).expanduser()
    if units not in PART_UNITS:
        raise PartError(f"part units must be one of {', '.join(PART_UNITS)}, got {units!r}")
    if not (isinstance(scale, int | float) and math.isfinite(scale) and scale > 0):
        raise PartError(f"part scale must be a number > 0, got {scale!r}")
    if normals not in PART_NORMALS:
        raise PartError(f"part normals must be one of {', '.join(PART_NORMALS)}, got {normals!r}")
    if not p.is_file():
        raise PartError(f"part file {str(p)!r} not found")
    if p.suffix.lower() not in PART_SUFFIXES:
        raise PartError(
            f"part file {p.name!r}: unknown mesh format {p.suffix!r}; "
            f"valid: {', '.join(PART_SUFFIXES)}"
        )
    return p.resolve()


def _read_mesh(p: Path, raw: bytes) -> tuple[F, NDArray[np.int32]]:
    """Welded vertices (V, 3) [file units] and faces (F, 3) of ``p``."""
    if not raw:
        raise PartError(f"part file {p.name!r} is empty (0 bytes)")
    for magic, what in _MAGIC.items():
        if raw.startswith(magic):
            raise PartError(f"part file {p.name!r} is not a mesh: it holds {what}")
    if p.suffix.lower() == ".stl" and _is_binary_stl(raw):
        vertices, faces = _read_binary_stl(raw)
    else:
        vertices, faces = _read_with_open3d(p)
    if not np.isfinite(vertices).all():
        bad = int((~np.isfinite(vertices).all(axis=1)).sum())
        raise PartError(f"part file {p.name!r}: {bad} vertices are NaN or infinite")
    if faces.size == 0 or vertices.size == 0:
        raise PartError(
            f"part file {p.name!r}: no triangles could be read (not a valid {p.suffix} mesh)"
        )
    return vertices, faces


def _is_binary_stl(raw: bytes) -> bool:
    """80-byte header, a uint32 count n and 50 bytes per triangle, exactly."""
    return len(raw) >= 84 and len(raw) == 84 + 50 * int.from_bytes(raw[80:84], "little")


def _read_binary_stl(raw: bytes) -> tuple[F, NDArray[np.int32]]:
    """Binary STL with its vertices welded (bit-equal coordinates are one vertex), in numpy:
    open3d's reader takes seconds on 100k triangles."""
    rec = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    tri = np.frombuffer(raw, dtype=rec, offset=84)["v"].reshape(-1, 3) + np.float32(0.0)  # -0
    if not np.isfinite(tri).all():
        return tri.astype(np.float64), np.arange(len(tri), dtype=np.int32).reshape(-1, 3)
    bits = tri.view(np.uint32)
    order = np.lexsort((bits[:, 2], bits[:, 1], bits[:, 0]))
    sorted_bits = bits[order]
    new = np.ones(len(order), dtype=bool)
    new[1:] = (sorted_bits[1:] != sorted_bits[:-1]).any(axis=1)
    ids = np.cumsum(new) - 1
    inverse = np.empty(len(order), dtype=np.int64)
    inverse[order] = ids
    vertices = tri[order[new]].astype(np.float64)
    return vertices, inverse.reshape(-1, 3).astype(np.int32)


def _read_with_open3d(p: Path) -> tuple[F, NDArray[np.int32]]:
    """ASCII STL, OBJ and PLY through open3d, duplicated vertices merged."""
    import open3d as o3d

    level = o3d.utility.get_verbosity_level()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    try:
        mesh = o3d.io.read_triangle_mesh(p)
        mesh.remove_duplicated_vertices()
    finally:
        o3d.utility.set_verbosity_level(level)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.triangles, np.int32)


def _check_extent(p: Path, vertices: F, units: str, scale: float) -> None:
    """Refuse a part whose size says the units are wrong, naming the units that would fit."""
    raw_extent = float(np.ptp(vertices, axis=0).max())
    extent = raw_extent * PART_UNITS[units] * scale
    lo, hi = PART_EXTENT_M
    if lo <= extent <= hi:
        return
    fits = [u for u, f in PART_UNITS.items() if lo <= raw_extent * f * scale <= hi and u != units]
    hint = f"; is the file in {fits[0]}? try --part-units {fits[0]}" if fits else ""
    hint = hint or "; scale it with --part-scale"
    raise PartError(
        f"part {p.name!r} is {extent:.4g} m across in units {units!r} (scale {scale:g}): "
        f"outside the {lo:g}-{hi:g} m a UR5e can inspect{hint}"
    )


def _face_geometry(vertices: F, faces: NDArray[np.int32], p: Path):
    """Faces without degenerate ones, their unit normals (F, 3) and areas (F,) [m^2]."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    cross = np.cross(b - a, c - a)
    twice_area = np.linalg.norm(cross, axis=1)
    keep = twice_area > 1e-14
    if not keep.any():
        raise PartError(f"part file {p.name!r}: every triangle has zero area")
    faces = np.ascontiguousarray(faces[keep])
    fn = cross[keep] / twice_area[keep, None]
    return faces, fn, 0.5 * twice_area[keep]


def _edges(faces: NDArray[np.int32]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Unique undirected edges: (inverse index of each of the 3F face edges, counts)."""
    e = np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=1).reshape(-1, 2)
    e = np.sort(e.astype(np.int64), axis=1)
    keys = e[:, 0] * (int(faces.max()) + 1) + e[:, 1]
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    return inverse, counts


def _closed(faces: NDArray[np.int32]) -> bool:
    """A solid: every edge has two faces (judged before zero-area faces are dropped, whose
    removal opens slits in a closed mesh)."""
    _, counts = _edges(faces)
    return bool((counts == 2).all())


def _signed_volume(vertices: F, faces: NDArray[np.int32]) -> float:
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def classify(faces: NDArray[np.int32], fn: F, crease_angle_deg: float) -> tuple[str, float]:
    """(``smooth`` | ``faceted`` | ``mixed``, crease fraction) from the dihedral angles of the
    interior edges (module docstring)."""
    inverse, counts = _edges(faces)
    face_of = np.repeat(np.arange(len(faces)), 3)
    interior = counts[inverse] == 2
    order = np.argsort(inverse[interior], kind="stable")
    pairs = face_of[interior][order].reshape(-1, 2)
    if len(pairs) == 0:
        return "faceted", 1.0
    cosang = np.clip(np.einsum("ij,ij->i", fn[pairs[:, 0]], fn[pairs[:, 1]]), -1.0, 1.0)
    angle = np.degrees(np.arccos(cosang))
    creases = int((angle >= crease_angle_deg).sum())
    bent = int((angle >= FLAT_EDGE_DEG).sum())
    fraction = creases / bent if bent else 1.0
    label = "smooth" if fraction < 0.02 else "faceted" if fraction > 0.5 else "mixed"
    return label, float(fraction)


def _corner_angles(vertices: F, faces: NDArray[np.int32]) -> F:
    """Interior angle (F, 3) [rad] of each triangle at each of its corners."""
    out = np.empty(faces.shape)
    for k in range(3):
        p = vertices[faces[:, k]]
        u = vertices[faces[:, (k + 1) % 3]] - p
        v = vertices[faces[:, (k + 2) % 3]] - p
        cosang = np.einsum("ij,ij->i", u, v) / (
            np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1) + 1e-300
        )
        out[:, k] = np.arccos(np.clip(cosang, -1.0, 1.0))
    return out


def _unit(v: F) -> F:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def _corner_normals(
    vertices: F, faces: NDArray[np.int32], fn: F, mode: str, crease_angle_deg: float
) -> tuple[F, F]:
    """Vertex normals (V, 3) and corner normals (F, 3, 3) for ``mode`` (module docstring)."""
    n_f = len(faces)
    weights = _corner_angles(vertices, faces).ravel()  # angle-weighted
    corner_v = faces.ravel().astype(np.int64)
    corner_f = np.repeat(np.arange(n_f), 3)
    vn = np.zeros((len(vertices), 3))
    for k in range(3):
        vn[:, k] = np.bincount(corner_v, weights * fn[corner_f, k], minlength=len(vertices))
    vn = _unit(vn)
    if mode == "smooth":
        return vn, vn[faces]
    if mode == "faceted":
        return vn, np.repeat(fn[:, None, :], 3, axis=1)
    # auto: each corner sums the faces at its vertex within the crease angle of its own face
    order = np.argsort(corner_v, kind="stable")
    sv = corner_v[order]
    starts = np.searchsorted(sv, sv, side="left")
    sizes = np.searchsorted(sv, sv, side="right") - starts
    me = np.repeat(np.arange(len(sv)), sizes)  # pair (me, other), both in sorted order
    other = np.repeat(starts, sizes) + (
        np.arange(me.size) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    )
    f_me, f_other = corner_f[order][me], corner_f[order][other]
    close = np.einsum("ij,ij->i", fn[f_me], fn[f_other]) >= math.cos(math.radians(crease_angle_deg))
    w = np.where(close, weights[order][other], 0.0)
    acc = np.zeros((len(sv), 3))
    for k in range(3):
        acc[:, k] = np.bincount(me, w * fn[f_other, k], minlength=len(sv))
    corners = np.empty((len(sv), 3))
    corners[order] = _unit(acc)
    return vn, corners.reshape(n_f, 3, 3)
