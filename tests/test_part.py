"""A part given as a mesh: loading, bad input, normals and the truth on meshed analytic shapes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from part_meshes import box, cylinder, sphere, write_mesh

from inspect_env.core.errors import ModelError
from inspect_env.scene.part import PartError, load_part
from inspect_env.scene.part_surface import PartKind, register_part


@pytest.fixture(scope="module")
def sphere_file(tmp_path_factory):
    v, f = sphere(0.1, 2e-5)
    return write_mesh(tmp_path_factory.mktemp("sphere") / "sphere.stl", v, f)


@pytest.mark.parametrize("name,ascii_stl", [("p.stl", False), ("p.stl", True), ("p.obj", False),
                                            ("p.ply", False)])  # fmt: skip
def test_every_format_loads_the_same_welded_mesh(tmp_path, name, ascii_stl):
    v, f = sphere(0.05, 2e-4)
    part = load_part(write_mesh(tmp_path / name, v, f, ascii_stl))
    assert part.n_triangles == len(f) and len(part.vertices) == len(v)  # STL's copies welded
    assert part.closed and part.classification == "smooth"
    np.testing.assert_allclose(np.ptp(part.vertices, axis=0), np.ptp(v, axis=0), atol=1e-6)
    # outward: a face normal points away from the centre
    centres = part.vertices[part.faces].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", part.face_normals, centres) > 0)


def test_units_and_scale_and_record(tmp_path):
    v, f = sphere(50.0, 0.2)  # mm
    path = write_mesh(tmp_path / "ball.stl", v, f)
    part = load_part(path, units="mm", scale=2.0)
    assert np.ptp(part.vertices[:, 0]) == pytest.approx(0.2, rel=1e-3)
    rec = part.record()
    assert rec["units"] == "mm" and rec["scale"] == 2.0 and len(rec["sha256"]) == 64
    assert not part.vertices.flags.writeable  # frozen all the way down
    assert load_part(path, units="in", scale=0.1).vertices.max() == pytest.approx(
        5 * 0.0254, rel=1e-3
    )


def test_inside_out_closed_mesh_is_turned_over(tmp_path):
    v, f = sphere(0.05, 5e-4)
    part = load_part(write_mesh(tmp_path / "inv.stl", v, f[:, ::-1]))
    centres = part.vertices[part.faces].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", part.face_normals, centres) > 0)


@pytest.mark.parametrize(
    "content,match",
    [
        (None, "not found"),
        (b"", "empty"),
        (b"\x89PNG\r\n\x1a\n" + bytes(300), "PNG"),
        (b"solid nothing\nendsolid nothing\n", "no triangles"),
    ],
)
def test_bad_files_are_one_line_errors(tmp_path, content, match):
    path = tmp_path / "part.stl"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(PartError, match=match) as exc:
        load_part(path)
    assert "\n" not in str(exc.value) and isinstance(exc.value, ModelError)


def test_nan_vertices_and_wrong_units_are_refused(tmp_path):
    obj = tmp_path / "nan.obj"
    obj.write_text("v 0 0 0\nv 0.1 0 0\nv nan 0.1 0\nv 0 0.2 0\nf 1 2 3\nf 1 2 4\n")
    with pytest.raises(PartError, match="NaN"):
        load_part(obj)
    v, f = sphere(150.0, 0.5)  # a 300 mm ball read as metres: 300 m across
    with pytest.raises(PartError, match="--part-units mm"):
        load_part(write_mesh(tmp_path / "big.stl", v, f))
    with pytest.raises(PartError, match="units must be"):
        load_part(obj, units="cm")
    with pytest.raises(PartError, match="unknown mesh format"):
        load_part(obj.rename(tmp_path / "nan.step"))


def test_open_mesh_and_classification(tmp_path):
    v, f = cylinder(0.1, 0.2, 1e-4)  # no caps: not watertight, as CAD exports often are
    shell = load_part(write_mesh(tmp_path / "shell.stl", v, f))
    assert not shell.closed and shell.classification == "smooth"
    b = load_part(write_mesh(tmp_path / "box.stl", *box((0.1, 0.05, 0.02))))
    assert b.classification == "faceted" and b.crease_fraction == 1.0
    # auto normals keep the facets of a box (every corner its face's normal)
    np.testing.assert_allclose(
        b.corner_normals, np.repeat(b.face_normals[:, None], 3, 1), atol=1e-12
    )
    smooth = load_part(tmp_path / "box.stl", normals="smooth")  # the user's override
    assert not np.allclose(smooth.corner_normals[:, 0], smooth.face_normals)


def _rays_at(rng, n, radius):
    """Rays from 0.5 m away toward points near the centre (most hit the shape)."""
    o = rng.normal(size=(n, 3))
    o = 0.5 * o / np.linalg.norm(o, axis=1, keepdims=True)
    target = rng.uniform(-0.6, 0.6, (n, 3)) * radius
    d = target - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def _angle_deg(a, b):
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1, 1)))


def test_mesh_truth_matches_the_analytic_sphere(sphere_file):
    kind = register_part(load_part(sphere_file))
    o, d = _rays_at(np.random.default_rng(0), 400, 0.1)
    t, tri, bary = kind.geometry.cast(o, d)
    hit = np.isfinite(t)
    assert hit.sum() > 300
    n_mesh = kind.geometry.normal_at(tri[hit], bary[hit])
    b = np.einsum("ij,ij->i", o[hit], d[hit])  # the analytic sphere's hit on the same ray
    s = -b - np.sqrt(b * b - (np.einsum("ij,ij->i", o[hit], o[hit]) - 0.01))
    p = o[hit] + s[:, None] * d[hit]
    assert _angle_deg(n_mesh, p / np.linalg.norm(p, axis=1, keepdims=True)).max() < 0.1
    # seen from the ray (what the env's truth calls), the same normal
    k = int(np.nonzero(hit)[0][0])
    seen = kind.seen_normal({}, o[k] + t[k] * d[k], d[k])
    assert _angle_deg(seen[None], n_mesh[:1])[0] < 1e-3  # float32 re-cast


def test_mesh_truth_matches_the_analytic_cylinder_from_both_sides(tmp_path):
    v, f = cylinder(0.08, 0.3, 2e-5)
    kind = register_part(load_part(write_mesh(tmp_path / "cyl.stl", v, f)))
    rng = np.random.default_rng(1)
    o, d = _rays_at(rng, 400, 0.08)
    t, tri, bary = kind.geometry.cast(o, d)
    hit = np.isfinite(t)
    p = o[hit] + t[hit, None] * d[hit]
    radial = p * [1, 0, 1]
    n_true = radial / np.linalg.norm(radial, axis=1, keepdims=True)
    n_seen = np.array([kind.seen_normal({}, pk, dk) for pk, dk in zip(p, d[hit], strict=True)])
    n_true = np.where((np.einsum("ij,ij->i", n_true, d[hit]) > 0)[:, None], -n_true, n_true)
    assert _angle_deg(n_seen, n_true).max() < 0.1  # outside and inside of the open shell


def test_part_kind_is_registered_once(sphere_file):
    a = register_part(load_part(sphere_file))
    b = register_part(load_part(sphere_file))
    assert a is b and isinstance(a, PartKind) and a.name.startswith("part:sphere@")
    assert math.isclose(np.linalg.norm(a.normal({}, np.array([0.0, 0.0, 0.2]))), 1.0)


def test_binary_stl_reader_agrees_with_open3d_and_refuses_nan(tmp_path):
    from inspect_env.scene.part import _read_binary_stl, _read_with_open3d

    v, f = sphere(0.05, 5e-4)
    path = write_mesh(tmp_path / "s.stl", v, f)
    mine_v, mine_f = _read_binary_stl(path.read_bytes())
    o3d_v, o3d_f = _read_with_open3d(path)
    assert len(mine_v) == len(o3d_v) == len(v) and len(mine_f) == len(f)
    np.testing.assert_allclose(mine_v[mine_f], o3d_v[o3d_f], atol=1e-7)  # same triangles
    v_nan = v.copy()
    v_nan[3] = np.nan
    with pytest.raises(PartError, match="NaN"):
        load_part(write_mesh(tmp_path / "nan.stl", v_nan, f))
