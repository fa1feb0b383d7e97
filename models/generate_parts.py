"""Write the industrial parts in ``models/parts/`` from their geometry, stated below.

Parts to start from when pointing the env at a mesh (issue 23): each is built here from a few
published shape formulas with numpy alone, so a reader can check every vertex against the
parameters. Run ``python -m inspect_env.models.generate_parts`` after changing one;
``tests/test_parts.py`` checks the shipped files equal this output byte for byte.

Conventions shared by every part:

* Units metres; the part's axis-aligned bounding box is centred on x = y = 0 and rests on
  z = 0, with the side a camera inspects facing +z (up).
* Faces wind counter-clockwise seen from outside, so ``(v1 - v0) x (v2 - v0)`` is the outward
  normal (the STL facet normal is written from it). Meshes are open where a CAD export of the
  visible skin would be (pipe ends, blade root and tip, plate edges); loaders must accept that.
* Vertices are float32 in the files; the bytes are deterministic (fixed headers, no dates).

The parts (``PARTS``):

``blade.stl`` (binary STL)
    A twisted compressor blade: NACA 2412 sections (max camber 2 % of chord at 40 %, thickness
    12 %, the closed-trailing-edge thickness formula), chord tapering 100 -> 70 mm over a
    300 mm span, twisted linearly by 35 deg about the stacking axis at 40 % chord, which runs
    along x. Chord lies along y, so the suction side faces +z. Smooth, doubly curved, thin
    leading and trailing edges.
``door_panel.stl`` (binary STL)
    A car door skin 600 x 400 mm: crowned (radii 2.5 m along x, 1.2 m along y) and crossed by
    a character line, a crease where the surface's slope turns by 12 deg, swept 20 mm upward
    toward the panel's ends. The crease runs along a mesh edge, so it stays sharp.
``pipe_elbow.obj`` (Wavefront OBJ)
    A 90 deg long-radius butt-weld elbow, NPS 4 (outside diameter 114.3 mm, bend radius 1.5
    x 4 in = 152.4 mm, ASME B16.9), the outer skin only, lying with its bend in the xy plane.
``weld_plate.ply`` (binary little-endian PLY)
    Two 150 x 150 mm plates butt-welded along y: a 10 mm wide, 2.5 mm high bead (parabolic
    cap, 45 deg toe), chevron ripples at a 4 mm pitch, a 0.3 mm undercut beside each toe, and
    1 deg of angular distortion rising away from the weld. About 35k triangles: the part of
    the step-rate figure.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

PARTS_DIR = Path(__file__).with_name("parts")

Mesh = tuple[NDArray[np.float64], NDArray[np.int64]]  # vertices (V, 3) [m], faces (F, 3)


# --- building blocks ---------------------------------------------------------------------


def _grid_faces(nu: int, nv: int, periodic_u: bool = False) -> NDArray[np.int64]:
    """Two triangles per cell of a ``(nu, nv)`` vertex grid (index ``i * nv + j``).

    The winding follows ``d/du x d/dv``: a grid whose ``u x v`` points outward gets outward
    normals. ``periodic_u`` closes the grid from row ``nu - 1`` back to row 0.
    """
    rows = nu if periodic_u else nu - 1
    i, j = np.meshgrid(np.arange(rows), np.arange(nv - 1), indexing="ij")
    a = i * nv + j
    b = ((i + 1) % nu) * nv + j
    c, d = b + 1, a + 1
    tris = np.stack([np.stack([a, b, c], -1), np.stack([a, c, d], -1)], axis=2)
    return tris.reshape(-1, 3).astype(np.int64)


def _place(vertices: NDArray[np.float64]) -> NDArray[np.float64]:
    """Centre the bounding box on x = y = 0 and rest it on z = 0."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    return vertices - np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])


# --- the parts ---------------------------------------------------------------------------


def naca4(
    code: str, x_over_c: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Upper and lower surface ``(x_u, y_u, x_l, y_l)`` of a NACA 4-digit section, chord 1.

    ``code`` "MPTT": max camber M % of chord at P tenths of chord, thickness TT %. Thickness
    uses the closed-trailing-edge coefficient -0.1036 (so both surfaces meet at x = 1); the
    thickness is laid perpendicular to the camber line.
    """
    m, p, t = int(code[0]) / 100, int(code[1]) / 10, int(code[2:]) / 100
    x = x_over_c
    yt = 5 * t * (0.2969 * np.sqrt(x) - 0.1260 * x - 0.3516 * x**2 + 0.2843 * x**3
                  - 0.1036 * x**4)  # fmt: skip
    if m == 0:
        yc, dyc = np.zeros_like(x), np.zeros_like(x)
    else:
        fore = x < p
        yc = np.where(fore, m / p**2 * (2 * p * x - x**2),
                      m / (1 - p) ** 2 * (1 - 2 * p + 2 * p * x - x**2))  # fmt: skip
        dyc = np.where(fore, 2 * m / p**2 * (p - x), 2 * m / (1 - p) ** 2 * (p - x))
    theta = np.arctan(dyc)
    return (x - yt * np.sin(theta), yc + yt * np.cos(theta),
            x + yt * np.sin(theta), yc - yt * np.cos(theta))  # fmt: skip


BLADE_SECTION = "2412"
BLADE_SPAN_M = 0.300
BLADE_CHORD_M = (0.100, 0.070)  # root, tip
BLADE_TWIST_DEG = 35.0  # root to tip, linear
BLADE_STACK_X_OVER_C = 0.4
BLADE_N_CHORD, BLADE_N_SPAN = 61, 101  # points per surface (cosine spaced), span stations


def blade(n_chord: int = BLADE_N_CHORD, n_span: int = BLADE_N_SPAN) -> Mesh:
    """The twisted NACA 2412 compressor blade (module docstring), ``4 (n_chord - 1)
    (n_span - 1)`` triangles: ``blade(126, 201)`` is a 100k-triangle mesh for load tests."""
    x = 0.5 * (1 - np.cos(np.linspace(0.0, math.pi, n_chord)))
    xu, yu, xl, yl = naca4(BLADE_SECTION, x)
    # One loop round the section: upper surface trailing edge -> leading edge, then the lower
    # surface back (the closed trailing edge is shared, the leading edge not repeated).
    sx = np.concatenate([xu[::-1], xl[1:-1]]) - BLADE_STACK_X_OVER_C
    sz = np.concatenate([yu[::-1], yl[1:-1]])
    eta = np.linspace(0.0, 1.0, n_span)
    chord = BLADE_CHORD_M[0] + (BLADE_CHORD_M[1] - BLADE_CHORD_M[0]) * eta
    twist = np.radians(BLADE_TWIST_DEG) * (eta - 0.5)
    # Section coordinates (chord -> world y, thickness -> world z), twisted about world x.
    cy, cz = chord[None, :] * sx[:, None], chord[None, :] * sz[:, None]
    c, s = np.cos(twist)[None, :], np.sin(twist)[None, :]
    span = np.broadcast_to(BLADE_SPAN_M * eta[None, :], cy.shape)
    vertices = np.stack([span, c * cy - s * cz, s * cy + c * cz], axis=-1).reshape(-1, 3)
    # The loop runs towards -y over the top (u) and the span towards +x (v): (-y) x (+x) = +z.
    return _place(vertices), _grid_faces(len(sx), n_span, periodic_u=True)


DOOR_SIZE_M = (0.600, 0.400)
DOOR_CROWN_RADIUS_M = (2.5, 1.2)  # along x, along y
DOOR_CREASE_Y_M = 0.05  # character line at the panel's centre, before its sweep
DOOR_CREASE_SWEEP_M = 0.02  # the line rises by this much in y at the panel's ends
DOOR_CREASE_TURN_DEG = 12.0  # the surface slope changes by this much across the crease
DOOR_GRID = (121, 81)


def door_panel() -> Mesh:
    """The crowned door skin with a swept character line (module docstring)."""
    nx, ny = DOOR_GRID
    x = np.linspace(-DOOR_SIZE_M[0] / 2, DOOR_SIZE_M[0] / 2, nx)
    v = np.linspace(-DOOR_SIZE_M[1] / 2, DOOR_SIZE_M[1] / 2, ny)
    if not np.any(np.isclose(v, DOOR_CREASE_Y_M, atol=1e-12)):
        raise ValueError("the door grid must have a row on the character line")
    X, V = np.meshgrid(x, v, indexing="ij")
    Y = V + DOOR_CREASE_SWEEP_M * (X / (DOOR_SIZE_M[0] / 2)) ** 2  # shear keeps the crease a row
    z = -(X**2) / (2 * DOOR_CROWN_RADIUS_M[0]) - Y**2 / (2 * DOOR_CROWN_RADIUS_M[1])
    z -= math.tan(math.radians(DOOR_CREASE_TURN_DEG / 2)) * np.abs(V - DOOR_CREASE_Y_M)
    vertices = np.stack([X, Y, z], axis=-1).reshape(-1, 3)
    return _place(vertices), _grid_faces(nx, ny)


ELBOW_OUTSIDE_DIAMETER_M = 0.1143  # NPS 4
ELBOW_BEND_RADIUS_M = 0.1524  # long radius: 1.5 x NPS
ELBOW_GRID = (97, 128)  # stations along the bend, around the pipe


def pipe_elbow() -> Mesh:
    """The NPS 4 long-radius 90 deg elbow's outer skin (module docstring)."""
    n_bend, n_round = ELBOW_GRID
    r, big_r = ELBOW_OUTSIDE_DIAMETER_M / 2, ELBOW_BEND_RADIUS_M
    phi = np.linspace(0.0, math.pi / 2, n_bend)
    psi = np.linspace(0.0, 2 * math.pi, n_round, endpoint=False)
    S, P = np.meshgrid(psi, phi, indexing="ij")  # the periodic angle first (grid rows)
    ring = big_r + r * np.cos(S)
    vertices = np.stack([ring * np.cos(P), ring * np.sin(P), r * np.sin(S)], -1).reshape(-1, 3)
    # d/dpsi x d/dphi points into the tube, so the grid's winding is reversed.
    faces = _grid_faces(n_round, n_bend, periodic_u=True)[:, ::-1]
    return _place(vertices), np.ascontiguousarray(faces)


WELD_PLATE_M = (0.300, 0.150)  # across the weld (x), along it (y)
WELD_BEAD_WIDTH_M = 0.010
WELD_BEAD_HEIGHT_M = 0.0025
WELD_RIPPLE_PITCH_M = 0.004
WELD_RIPPLE_FRACTION = 0.08  # of the bead height
WELD_RIPPLE_CHEVRON_PER_M = 40.0  # crests trail by 40 x^2 [m] off the centre line: chevrons
WELD_UNDERCUT_DEPTH_M = 0.0003
WELD_UNDERCUT_OFFSET_M = 0.0008  # groove centre beyond each toe
WELD_UNDERCUT_WIDTH_M = 0.0005  # Gaussian half-width of the groove
WELD_DISTORTION_DEG = 1.0
WELD_FINE_HALF_WIDTH_M = 0.009  # meshed at 0.3 mm pitch: the bead, its toes and undercuts
WELD_N_ALONG = 201


def _weld_x() -> NDArray[np.float64]:
    """Across-weld stations: 0.3 mm pitch over the bead and undercut, ~10 mm on the plates."""
    fine = np.linspace(-WELD_FINE_HALF_WIDTH_M, WELD_FINE_HALF_WIDTH_M, 61)
    coarse = np.linspace(WELD_FINE_HALF_WIDTH_M, WELD_PLATE_M[0] / 2, 15)[1:]
    return np.concatenate([-coarse[::-1], fine, coarse])


def weld_plate() -> Mesh:
    """The butt-welded plate pair with its rippled bead (module docstring)."""
    x, y = _weld_x(), np.linspace(-WELD_PLATE_M[1] / 2, WELD_PLATE_M[1] / 2, WELD_N_ALONG)
    X, Y = np.meshgrid(x, y, indexing="ij")
    half = WELD_BEAD_WIDTH_M / 2
    cap = np.clip(1 - (X / half) ** 2, 0.0, None)  # parabolic: toe slope 2 h / half = 45 deg
    phase = 2 * math.pi * (Y + WELD_RIPPLE_CHEVRON_PER_M * X**2) / WELD_RIPPLE_PITCH_M
    z = WELD_BEAD_HEIGHT_M * cap * (1 + WELD_RIPPLE_FRACTION * np.sin(phase))
    groove = (np.abs(X) - half - WELD_UNDERCUT_OFFSET_M) / WELD_UNDERCUT_WIDTH_M
    z -= WELD_UNDERCUT_DEPTH_M * np.exp(-(groove**2))
    z += math.tan(math.radians(WELD_DISTORTION_DEG)) * np.abs(X)
    vertices = np.stack([X, Y, z], axis=-1).reshape(-1, 3)
    return _place(vertices), _grid_faces(len(x), len(y))


# --- file formats ------------------------------------------------------------------------


def _header(name: str) -> str:
    return f"inspect-env models/generate_parts.py: {name}, metres, +z up"


def stl_bytes(vertices: NDArray[np.float64], faces: NDArray[np.int64], name: str) -> bytes:
    """Binary STL: 80-byte header, count, then per facet its unit normal and three vertices."""
    tri = vertices.astype(np.float32)[faces].astype(np.float64)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    record = np.zeros(len(faces), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    record["n"], record["v"] = normal, tri
    header = _header(name).encode("ascii").ljust(80, b" ")
    return header + struct.pack("<I", len(faces)) + record.tobytes()


def obj_bytes(vertices: NDArray[np.float64], faces: NDArray[np.int64], name: str) -> bytes:
    """Wavefront OBJ: ``v x y z`` lines (micrometre resolution), 1-based ``f a b c`` lines."""
    lines = [f"# {_header(name)}", f"o {name}"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices.astype(np.float32).tolist()]
    lines += [f"f {a} {b} {c}" for a, b, c in (faces + 1).tolist()]
    return ("\n".join(lines) + "\n").encode("ascii")


def ply_bytes(vertices: NDArray[np.float64], faces: NDArray[np.int64], name: str) -> bytes:
    """Binary little-endian PLY: float32 vertices, faces as a uchar count and int32 indices."""
    header = "\n".join([
        "ply", "format binary_little_endian 1.0", f"comment {_header(name)}",
        f"element vertex {len(vertices)}", "property float x", "property float y",
        "property float z", f"element face {len(faces)}",
        "property list uchar int vertex_indices", "end_header", "",
    ])  # fmt: skip
    record = np.zeros(len(faces), dtype=[("n", "u1"), ("i", "<i4", 3)])
    record["n"], record["i"] = 3, faces
    return header.encode("ascii") + vertices.astype("<f4").tobytes() + record.tobytes()


WRITERS: dict[str, Callable[[NDArray[np.float64], NDArray[np.int64], str], bytes]] = {
    ".stl": stl_bytes,
    ".obj": obj_bytes,
    ".ply": ply_bytes,
}


@dataclass(frozen=True)
class PartSpec:
    """One generated part: its file name (the suffix picks the format) and its builder."""

    filename: str
    build: Callable[[], Mesh]

    @property
    def name(self) -> str:
        return Path(self.filename).stem

    def file_bytes(self) -> bytes:
        vertices, faces = self.build()
        return WRITERS[Path(self.filename).suffix](vertices, faces, self.name)


PARTS: tuple[PartSpec, ...] = (
    PartSpec("blade.stl", blade),
    PartSpec("door_panel.stl", door_panel),
    PartSpec("pipe_elbow.obj", pipe_elbow),
    PartSpec("weld_plate.ply", weld_plate),
)


def write_parts(out_dir: Path = PARTS_DIR) -> list[Path]:
    """Write every part of ``PARTS`` into ``out_dir``; returns the paths written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for part in PARTS:
        path = out_dir / part.filename
        path.write_bytes(part.file_bytes())
        paths.append(path)
    return paths


def main() -> None:
    for path in write_parts():
        print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
