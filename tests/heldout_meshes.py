"""Held-out meshes for tests: real CAD/scan meshes that nobody on this project made.

They come from ``pybullet_data``, the data package inside the ``pybullet`` wheel on PyPI (the
dev extra installs it; nothing is downloaded at run time, nothing is committed here). Each
entry states the file, its units and the scale an inspection engineer would pick so the part
spans what a UR5e cell holds (about 0.15-0.6 m), its up axis, and what makes it a hard case.
Tests get them with ``heldout_mesh(name)``, which skips (with the install command) when the
package is absent, and can check a loader against ``read_mesh`` (a minimal reader of the two
formats used here: binary STL, and OBJ with polygon fans) and the stated triangle counts.

Sources (pybullet_data's own notes): ``differential/`` is a 3-D printable differential gear
set from otvinta.com (URDF scale 0.001: the STL is in millimetres); ``duck.obj`` is the
Collada sample duck; ``bunny.obj`` a decimated Stanford bunny; ``torus/`` a plain torus.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

PACKAGE = "pybullet_data"
INSTALL_HINT = 'pip install -e ".[dev]" (held-out meshes ship in the pybullet wheel)'


@dataclass(frozen=True)
class HeldOutMesh:
    """One held-out mesh: path inside ``pybullet_data`` and the facts a test relies on."""

    name: str
    relpath: str
    units: str  # what one file unit is: "mm" or "m" (unitless files are taken as metres)
    scale: float  # the part_scale a user would pick, on top of the units
    up: str  # the file's axis that points away from the table when the part lies as drawn
    n_triangles: int  # after fan-triangulating polygons
    extent: tuple[float, float, float]  # bounding box in file units
    character: str  # what makes it a test case


HELDOUT: tuple[HeldOutMesh, ...] = (
    HeldOutMesh("ring_gear", "differential/diff_ring.stl", "mm", 2.0, "+z", 57_640,
                (105.77, 105.77, 13.79),
                "faceted spur/bevel teeth, a bore: concave, 57k triangles"),
    HeldOutMesh("pinion", "differential/diff_pinion.stl", "mm", 4.0, "+z", 14_800,
                (43.69, 42.59, 24.19), "faceted bevel pinion with a shaft: concave teeth"),
    HeldOutMesh("carrier", "differential/diff_carrier.stl", "mm", 4.0, "+z", 2_808,
                (45.74, 45.74, 41.02), "open housing, big flat facets, 2 zero-area faces"),
    HeldOutMesh("stand", "differential/diff_stand.stl", "mm", 3.0, "+z", 3_338,
                (95.93, 74.68, 77.21), "bracket: sharp edges, concave, 4 zero-area faces"),
    HeldOutMesh("duck", "duck.obj", "m", 0.15, "+z", 4_212,
                (1.655, 1.54, 1.153), "smooth doubly curved organic skin (the Collada duck)"),
    HeldOutMesh("bunny", "bunny.obj", "m", 0.15, "+z", 902,
                (0.926, 1.443, 1.975), "coarse scan: few large triangles on a curved body"),
)  # fmt: skip


def heldout_root() -> Path:
    """The installed ``pybullet_data`` folder; skips the test when it is not installed."""
    spec = importlib.util.find_spec(PACKAGE)
    if spec is None or not spec.submodule_search_locations:
        pytest.skip(f"held-out meshes need the {PACKAGE} package: {INSTALL_HINT}")
    return Path(next(iter(spec.submodule_search_locations)))


def heldout_mesh(name: str) -> tuple[HeldOutMesh, Path]:
    """The entry called ``name`` and its file; skips when the package or file is missing."""
    entry = {m.name: m for m in HELDOUT}[name]
    path = heldout_root() / entry.relpath
    if not path.is_file():
        pytest.skip(f"{path} is not in this {PACKAGE} version: {INSTALL_HINT}")
    return entry, path


def read_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) in file units and triangles (F, 3) of a binary STL or an OBJ file."""
    if path.suffix.lower() == ".stl":
        data = path.read_bytes()
        count = int(np.frombuffer(data, "<u4", 1, 80)[0])
        rec = np.frombuffer(data, [("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")], count, 84)
        return rec["v"].reshape(-1, 3).astype(np.float64), np.arange(3 * count).reshape(-1, 3)
    vertices, faces = [], []
    for line in path.read_text(errors="replace").splitlines():
        parts = line.split()
        if parts[:1] == ["v"]:
            vertices.append([float(x) for x in parts[1:4]])
        elif parts[:1] == ["f"]:
            idx = [int(p.split("/")[0]) for p in parts[1:]]
            idx = [i - 1 if i > 0 else len(vertices) + i for i in idx]  # 1-based or negative
            faces += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]
    return np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)
