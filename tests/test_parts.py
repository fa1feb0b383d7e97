"""The generated industrial parts (models/generate_parts.py): shipped files, sizes, winding."""

from __future__ import annotations

import hashlib
import struct
from pathlib import Path

import numpy as np
import pytest

from inspect_env.models import generate_parts as G
from inspect_env.scene.coverage import MeshRaycaster, face_geometry

# name -> (triangle count range, bounding box [m] within 0.5 mm)
EXPECTED = {
    "blade": ((20_000, 30_000), (0.300, 0.0954, 0.0326)),
    "door_panel": ((15_000, 25_000), (0.600, 0.420, 0.0567)),
    "pipe_elbow": ((20_000, 30_000), (0.2096, 0.2096, 0.1143)),
    "weld_plate": ((34_000, 36_000), (0.300, 0.150, 0.0029)),
}
MAX_FILE_BYTES = 1_500_000


@pytest.fixture(scope="module")
def meshes():
    return {p.name: p.build() for p in G.PARTS}


def test_regenerated_files_equal_the_shipped_ones(tmp_path: Path):
    written = G.write_parts(tmp_path)
    assert [p.name for p in written] == [p.filename for p in G.PARTS]
    for path in written:
        shipped = G.PARTS_DIR / path.name
        assert shipped.exists(), f"{shipped}: run python -m inspect_env.models.generate_parts"
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        assert digest == hashlib.sha256(shipped.read_bytes()).hexdigest(), path.name
        assert path.stat().st_size < MAX_FILE_BYTES


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_size_and_triangle_count(meshes, name):
    vertices, faces = meshes[name]
    (lo, hi), bbox = EXPECTED[name]
    assert lo <= len(faces) <= hi
    extent = vertices.max(axis=0) - vertices.min(axis=0)
    np.testing.assert_allclose(extent, bbox, atol=5e-4)
    assert 0.15 <= extent.max() <= 0.6  # what an inspection cell holds
    np.testing.assert_allclose(vertices.min(axis=0)[2], 0.0, atol=1e-12)  # rests on z = 0
    centre = (vertices.max(axis=0) + vertices.min(axis=0))[:2] / 2
    np.testing.assert_allclose(centre, 0.0, atol=1e-12)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_no_degenerate_triangles(meshes, name):
    vertices, faces = meshes[name]
    assert np.all(faces[:, 0] != faces[:, 1]) and np.all(faces[:, 1] != faces[:, 2])
    assert np.all(faces[:, 0] != faces[:, 2])
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    longest = np.max([np.linalg.norm(tri[:, i] - tri[:, (i + 1) % 3], axis=1) for i in range(3)], 0)
    assert area.min() > 1e-9  # m^2
    assert (area / longest**2).min() > 1e-3  # no sliver collapsed to a line


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_winding_is_consistent(meshes, name):
    """Every edge shared by two faces is walked once each way (one orientation throughout),
    and no edge has more than two faces (a manifold skin)."""
    _, faces = meshes[name]
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    _, counts = np.unique(directed, axis=0, return_counts=True)
    assert counts.max() == 1  # a repeated directed edge would be a flipped neighbour
    undirected = np.sort(directed, axis=1)
    _, counts = np.unique(undirected, axis=0, return_counts=True)
    assert counts.max() == 2


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_the_side_seen_from_above_faces_up(meshes, name):
    """Vertical rays from above: the first face each one meets has its normal toward +z."""
    vertices, faces = meshes[name]
    _, normals, _ = face_geometry(vertices, faces)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    xs, ys = np.meshgrid(np.linspace(lo[0], hi[0], 42)[1:-1], np.linspace(lo[1], hi[1], 42)[1:-1])
    origins = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, hi[2] + 1.0)], axis=1)
    down = np.broadcast_to([0.0, 0.0, -1.0], origins.shape)
    _, hit = MeshRaycaster(vertices, faces).first_hit(origins, down)
    hit = hit[hit >= 0]
    assert len(hit) > 0.5 * len(origins)
    assert np.all(normals[hit, 2] > 0.0)


def test_stl_file_holds_the_mesh_and_its_normals(meshes):
    data = (G.PARTS_DIR / "blade.stl").read_bytes()
    (count,) = struct.unpack("<I", data[80:84])
    vertices, faces = meshes["blade"]
    assert count == len(faces) and len(data) == 84 + 50 * count
    rec = np.frombuffer(data[84:], dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    np.testing.assert_allclose(rec["v"], vertices[faces], atol=1e-7)
    _, normals, _ = face_geometry(vertices, faces)
    assert np.min(np.sum(rec["n"] * normals, axis=1)) > 0.999


def test_obj_and_ply_files_hold_the_mesh(meshes):
    text = (G.PARTS_DIR / "pipe_elbow.obj").read_text().splitlines()
    v = np.array([line.split()[1:] for line in text if line.startswith("v ")], dtype=float)
    f = np.array([line.split()[1:] for line in text if line.startswith("f ")], dtype=int) - 1
    vertices, faces = meshes["pipe_elbow"]
    np.testing.assert_allclose(v, vertices, atol=1e-6)
    np.testing.assert_array_equal(f, faces)
    data = (G.PARTS_DIR / "weld_plate.ply").read_bytes()
    body = data[data.index(b"end_header\n") + len(b"end_header\n") :]
    vertices, faces = meshes["weld_plate"]
    v = np.frombuffer(body[: 12 * len(vertices)], dtype="<f4").reshape(-1, 3)
    rec = np.frombuffer(body[12 * len(vertices) :], dtype=[("n", "u1"), ("i", "<i4", 3)])
    np.testing.assert_allclose(v, vertices, atol=1e-7)
    assert np.all(rec["n"] == 3)
    np.testing.assert_array_equal(rec["i"], faces)


def test_naca_section_has_the_stated_thickness_and_camber():
    x = np.linspace(0.0, 1.0, 2001)
    xu, yu, xl, yl = G.naca4("2412", x)
    # Thickness (perpendicular to the camber line) peaks at 12 % of chord near 30 % chord.
    thickness = np.hypot(xu - xl, yu - yl)
    assert thickness.max() == pytest.approx(0.12, abs=1e-3)
    assert x[np.argmax(thickness)] == pytest.approx(0.30, abs=0.01)
    camber = (yu + yl) / 2
    assert camber.max() == pytest.approx(0.02, abs=2e-4)
    assert abs(yu[-1] - yl[-1]) < 1e-12  # closed trailing edge


def test_door_crease_turns_the_slope_by_the_stated_angle(meshes):
    vertices, _ = meshes["door_panel"]
    nx, ny = G.DOOR_GRID
    grid = vertices.reshape(nx, ny, 3)
    j = int(np.argmin(np.abs(np.linspace(-0.2, 0.2, ny) - G.DOOR_CREASE_Y_M)))
    mid = grid[nx // 2]  # the cross-section at x = 0, where the sweep has no slope
    s_below = (mid[j, 2] - mid[j - 1, 2]) / (mid[j, 1] - mid[j - 1, 1])
    s_above = (mid[j + 1, 2] - mid[j, 2]) / (mid[j + 1, 1] - mid[j, 1])
    turn_deg = np.degrees(np.arctan(s_below) - np.arctan(s_above))
    assert turn_deg == pytest.approx(G.DOOR_CREASE_TURN_DEG, abs=0.3)


def test_a_finer_blade_has_the_stated_count_and_the_same_shape(tmp_path: Path):
    """``blade(126, 201)``: the 100k-triangle part a load-time test writes on the fly."""
    vertices, faces = G.blade(126, 201)
    assert len(faces) == 100_000
    coarse, _ = G.blade()
    np.testing.assert_allclose(np.ptp(vertices, axis=0), np.ptp(coarse, axis=0), atol=2e-4)
    path = tmp_path / "blade_100k.stl"
    path.write_bytes(G.stl_bytes(vertices, faces, "blade_100k"))
    assert path.stat().st_size == 84 + 50 * 100_000
