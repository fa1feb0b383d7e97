"""Meshed analytic shapes written as mesh files, for the part tests (made here, in-test).

Each shape is tessellated at a chord tolerance (the largest distance between a triangle and the
true surface) as a CAD exporter does, and written in the format asked for.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np


def _segments(radius_m: float, chord_m: float, angle: float = 2 * math.pi) -> int:
    """Segments of an arc of ``angle`` so the sagitta r (1 - cos(da / 2)) <= ``chord_m``."""
    da = 2 * math.acos(max(-1.0, 1.0 - chord_m / radius_m))
    return max(3, math.ceil(angle / da))


def sphere(radius_m: float, chord_m: float) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere centred at the origin: vertices (V, 3) [m], faces (F, 3) (outward)."""
    n_lon = _segments(radius_m, chord_m)
    n_lat = max(2, n_lon // 2)
    verts = [[0.0, 0.0, radius_m]]
    for i in range(1, n_lat):
        th = math.pi * i / n_lat
        for j in range(n_lon):
            ph = 2 * math.pi * j / n_lon
            s = radius_m * math.sin(th)
            verts.append([s * math.cos(ph), s * math.sin(ph), radius_m * math.cos(th)])
    verts.append([0.0, 0.0, -radius_m])
    south = len(verts) - 1

    def ring(i: int, j: int) -> int:
        return 1 + (i - 1) * n_lon + j % n_lon

    faces = [[0, ring(1, j), ring(1, j + 1)] for j in range(n_lon)]
    for i in range(1, n_lat - 1):
        for j in range(n_lon):
            a, b, c, d = ring(i, j), ring(i, j + 1), ring(i + 1, j), ring(i + 1, j + 1)
            faces += [[a, c, d], [a, d, b]]
    faces += [[ring(n_lat - 1, j), south, ring(n_lat - 1, j + 1)] for j in range(n_lon)]
    return np.array(verts), np.array(faces)


def cylinder(radius_m: float, length_m: float, chord_m: float, arc: float = 2 * math.pi):
    """An open cylindrical shell (no caps; not watertight), axis along y, centred at the
    origin; ``arc`` < 2 pi gives a partial shell around +z."""
    n = _segments(radius_m, chord_m, arc)
    closed = arc >= 2 * math.pi - 1e-9
    n_u = n if closed else n + 1
    n_y = max(2, math.ceil(length_m / (2 * math.sqrt(2 * radius_m * chord_m))) + 1)
    verts = []
    for i in range(n_y):
        y = -length_m / 2 + length_m * i / (n_y - 1)
        for j in range(n_u):
            ph = -arc / 2 + arc * j / n
            verts.append([radius_m * math.sin(ph), y, radius_m * math.cos(ph)])
    faces = []
    for i in range(n_y - 1):
        for j in range(n):
            a, b = i * n_u + j, i * n_u + (j + 1) % n_u
            c, d = a + n_u, b + n_u
            faces += [[a, b, d], [a, d, c]]
    return np.array(verts), np.array(faces)


def box(half_m: tuple[float, float, float]):
    """A closed box centred at the origin (a faceted part)."""
    hx, hy, hz = half_m
    v = np.array([[x, y, z] for x in (-hx, hx) for y in (-hy, hy) for z in (-hz, hz)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = [[a, b, c] for a, b, c, d in quads] + [[a, c, d] for a, b, c, d in quads]
    return v, np.array(faces)


def write_mesh(path: Path, vertices: np.ndarray, faces: np.ndarray, ascii_stl: bool = False):
    """Write ``path`` by its suffix: .stl (binary, or ASCII), .obj or .ply (ASCII)."""
    path = Path(path)
    suffix = path.suffix.lower()
    tri = vertices[faces]
    if suffix == ".stl" and not ascii_stl:
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        with path.open("wb") as f:
            f.write(b"binary stl written by the part tests".ljust(80, b" "))
            f.write(struct.pack("<I", len(faces)))
            for k in range(len(faces)):
                f.write(struct.pack("<12fH", *n[k], *tri[k].ravel(), 0))
    elif suffix == ".stl":
        lines = ["solid test"]
        for t in tri:
            lines += ["  facet normal 0 0 0", "    outer loop"]
            lines += [f"      vertex {x:.9g} {y:.9g} {z:.9g}" for x, y, z in t]
            lines += ["    endloop", "  endfacet"]
        path.write_text("\n".join([*lines, "endsolid test", ""]))
    elif suffix == ".obj":
        lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in vertices]
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
        path.write_text("\n".join(lines) + "\n")
    elif suffix == ".ply":
        head = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}", "property float x",
                "property float y", "property float z", f"element face {len(faces)}",
                "property list uchar int vertex_indices", "end_header"]  # fmt: skip
        lines = [f"{x:.9g} {y:.9g} {z:.9g}" for x, y, z in vertices]
        lines += [f"3 {a} {b} {c}" for a, b, c in faces]
        path.write_text("\n".join(head + lines) + "\n")
    else:
        raise ValueError(suffix)
    return path
