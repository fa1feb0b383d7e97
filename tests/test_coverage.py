"""Coverage of a scan (inspect_env.scene.coverage) on meshes whose answer is known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from inspect_env.core.errors import ConfigError
from inspect_env.core.frames import make_T, rotvec_to_matrix
from inspect_env.core.intrinsics import Intrinsics
from inspect_env.scene.coverage import (
    CoverageSpec,
    camera_facing_faces,
    scan_coverage,
)

K = Intrinsics.d405(424, 240)
DT_S = 1.0 / 30.0
R_LOOK_DOWN = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # x right, y down, z = -z_world


def grid(xs, ys, z=0.0):
    """A plate on the (xs, ys) grid at height z, normals +z; returns (vertices, faces)."""
    X, Y = np.meshgrid(np.asarray(xs, float), np.asarray(ys, float), indexing="ij")
    vertices = np.stack([X, Y, np.broadcast_to(z, X.shape)], -1).reshape(-1, 3)
    nu, nv = X.shape
    i, j = np.meshgrid(np.arange(nu - 1), np.arange(nv - 1), indexing="ij")
    a, b = (i * nv + j).ravel(), ((i + 1) * nv + j).ravel()
    faces = np.concatenate([np.stack([a, b, b + 1], 1), np.stack([a, b + 1, a + 1], 1)])
    return vertices, faces


def merge(*meshes):
    vertices, faces, offset = [], [], 0
    for v, f in meshes:
        vertices.append(v)
        faces.append(f + offset)
        offset += len(v)
    return np.concatenate(vertices), np.concatenate(faces)


def above(height_m, x=0.0, y=0.0):
    return make_T(R_LOOK_DOWN, [x, y, height_m])


def plate(half=0.05, n=21, z=0.0):
    s = np.linspace(-half, half, n)
    return grid(s, s, z)


def test_plate_seen_straight_on_is_covered_at_zero_incidence():
    v, f = plate()
    cov = scan_coverage(v, f, above(0.2)[None], K, DT_S)
    assert cov.coverage_in_spec == pytest.approx(1.0)
    np.testing.assert_allclose(cov.best_incidence_deg, 0.0, atol=1e-4)
    assert cov.inspected_area_m2 == pytest.approx(0.1**2)


@pytest.mark.parametrize("height_m", [0.05, 0.6])
def test_plate_outside_the_depth_range_is_not_covered(height_m):
    v, f = plate()
    cov = scan_coverage(v, f, above(height_m)[None], K, DT_S)
    assert cov.coverage_in_spec == 0.0 and cov.coverage_seen == 0.0
    assert np.all(np.isnan(cov.best_incidence_deg))


def test_depth_range_is_the_spec_s():
    v, f = plate()
    spec = CoverageSpec(depth_range_m=(0.3, 0.7))
    assert scan_coverage(v, f, above(0.6)[None], K, DT_S, spec).coverage_in_spec == 1.0
    assert scan_coverage(v, f, above(0.2)[None], K, DT_S, spec).coverage_in_spec == 0.0


def test_an_occluder_over_half_the_plate_halves_coverage():
    """A sheet at z = 0.1 m over x > 0: from a camera above x = 0 its edge's shadow falls on
    x = 0, so exactly the x > 0 half of the plate below is hidden."""
    base = plate(half=0.05, n=21)
    sheet = grid(np.linspace(0.0, 1.0, 3), np.linspace(-1.0, 1.0, 3), z=0.1)
    v, f = merge(base, sheet)
    eligible = np.arange(len(f)) < len(base[1])
    cov = scan_coverage(v, f, above(0.3)[None], K, DT_S, eligible=eligible)
    assert cov.coverage_in_spec == pytest.approx(0.5)
    centroids_x = v[f[: len(base[1])]].mean(axis=1)[:, 0]
    assert np.all(np.isnan(cov.best_incidence_deg[: len(base[1])][centroids_x > 0]))
    # Without the sheet the same camera sees all of it.
    free = scan_coverage(*base, above(0.3)[None], K, DT_S)
    assert free.coverage_in_spec == pytest.approx(1.0)


def bent_plate(tilt_a_deg, tilt_b_deg, n=20, half=0.04):
    """Two plates meeting at x = 0: x < 0 tilted by tilt_a about y, x > 0 by tilt_b."""
    s = np.linspace(0.0, half, n + 1)
    ys = np.linspace(-half, half, 2 * n + 1)
    left = grid(-s[::-1], ys)
    right = grid(s, ys)
    out = []
    for (v, f), tilt in ((left, tilt_a_deg), (right, tilt_b_deg)):
        R = rotvec_to_matrix([0.0, math.radians(tilt), 0.0])  # about +y: normal leans to +x
        out.append((v @ R.T, f))
    return merge(*out)


def test_incidence_limit_cuts_a_tilted_plate():
    v, f = bent_plate(20.0, 40.0)
    T = above(0.25)[None]
    cov = scan_coverage(v, f, T, K, DT_S)  # default 30 deg
    halves = v[f].mean(axis=1)[:, 0] > 0
    np.testing.assert_allclose(cov.best_incidence_deg[~halves], 20.0, atol=1e-6)
    np.testing.assert_allclose(cov.best_incidence_deg[halves], 40.0, atol=1e-6)
    assert cov.coverage_seen == pytest.approx(1.0)
    assert cov.coverage_in_spec == pytest.approx(0.5)  # the halves have equal areas
    wide = scan_coverage(v, f, T, K, DT_S, CoverageSpec(incidence_limit_deg=45.0))
    assert wide.coverage_in_spec == pytest.approx(1.0)
    narrow = scan_coverage(v, f, T, K, DT_S, CoverageSpec(incidence_limit_deg=15.0))
    assert narrow.coverage_in_spec == 0.0


def test_coverage_is_an_area_fraction_not_a_face_count():
    """A coarse flat half (8 faces) and a finely meshed half tilted past the limit (800 faces):
    coverage is the flat half's share of the area, whatever the face counts."""
    flat = grid(np.linspace(-0.06, 0.0, 3), np.linspace(-0.03, 0.03, 3))
    fine = grid(np.linspace(0.0, 0.03, 21), np.linspace(-0.03, 0.03, 21))
    R = rotvec_to_matrix([0.0, math.radians(50.0), 0.0])
    v, f = merge(flat, (fine[0] @ R.T, fine[1]))
    cov = scan_coverage(v, f, above(0.2)[None], K, DT_S)
    area_flat, area_fine = 0.06 * 0.06, 0.03 * 0.06
    assert cov.coverage_in_spec == pytest.approx(area_flat / (area_flat + area_fine))
    assert cov.in_spec.sum() == len(flat[1])


def test_only_the_image_footprint_is_covered():
    """A plate far larger than the field of view: the covered area is the image's footprint."""
    v, f = plate(half=0.3, n=121)
    h = 0.2
    cov = scan_coverage(v, f, above(h)[None], K, DT_S)
    footprint = (h * K.width / K.fx) * (h * K.height / K.fy)
    assert cov.coverage_in_spec == pytest.approx(footprint / 0.6**2, abs=0.01)


def test_back_faces_are_not_seen():
    v, f = plate()
    cov = scan_coverage(v, f[:, ::-1], above(0.2)[None], K, DT_S)  # normals down
    assert cov.coverage_seen == 0.0


def test_a_scan_takes_the_best_incidence_and_reports_per_minute():
    """A camera sweeping its tilt from 40 deg to 0: each face's best is its smallest angle."""
    v, f = plate(half=0.02, n=5)
    tilts = np.radians(np.linspace(40.0, 0.0, 9))
    # Tilted by t about y, the optical axis is (-sin t, 0, -cos t): the camera sits 0.2 m back
    # along it from the plate's centre.
    T = np.stack(
        [
            make_T(
                rotvec_to_matrix([0.0, t, 0.0]) @ R_LOOK_DOWN,
                0.2 * np.array([math.sin(t), 0.0, math.cos(t)]),
            )
            for t in tilts
        ]
    )
    cov = scan_coverage(v, f, T, K, DT_S)
    np.testing.assert_allclose(cov.best_incidence_deg, 0.0, atol=1e-6)
    assert cov.duration_s == pytest.approx(9 * DT_S)
    assert cov.coverage_per_min == pytest.approx(1.0 / (9 * DT_S / 60.0))
    first_only = scan_coverage(v, f, T[:1], K, DT_S)
    np.testing.assert_allclose(first_only.best_incidence_deg, 40.0, atol=1e-6)
    strided = scan_coverage(v, f, T, K, DT_S, CoverageSpec(pose_stride=4))
    assert strided.poses_used == 3 and strided.duration_s == pytest.approx(9 * DT_S)
    np.testing.assert_allclose(strided.best_incidence_deg, 0.0, atol=1e-6)  # poses 0, 4, 8


def test_camera_facing_faces_drop_undersides_and_what_lies_beneath():
    top = plate(half=0.05, n=11, z=0.1)
    below = plate(half=0.02, n=5, z=0.0)  # hidden under the top plate
    aside = plate(half=0.02, n=5, z=0.0)
    aside = (aside[0] + [0.2, 0.0, 0.0], aside[1])
    under = (top[0], top[1][:, ::-1])  # the top plate's underside, facing down
    v, f = merge(top, below, aside, under)
    n = [len(m[1]) for m in (top, below, aside, under)]
    mask = camera_facing_faces(v, f)
    expected = np.concatenate([np.ones(n[0]), np.zeros(n[1]), np.ones(n[2]), np.zeros(n[3])])
    np.testing.assert_array_equal(mask, expected.astype(bool))


def _turned(mesh, rotvec, shift=(0.0, 0.0, 0.0)):
    R = rotvec_to_matrix(np.asarray(rotvec, float))
    return mesh[0] @ R.T + np.asarray(shift), mesh[1]


def test_camera_facing_faces_follow_the_start_samplers_rules_walls_included():
    """The eligible skin is where starts are drawn (part_start): a vertical wall counts, a
    face down to 30 deg below the horizon counts, steeper does not, and a face whose normal
    meets the part within the standoff (a pocket's walls 0.1 m apart) does not."""
    tilt = lambda deg: [0.0, math.radians(90.0 + deg), 0.0]  # noqa: E731 (normal +z -> +x, then down)
    wall = _turned(plate(half=0.02, n=5), tilt(0.0))
    down20 = _turned(plate(half=0.02, n=5), tilt(20.0), (1.0, 0.0, 0.0))
    down40 = _turned(plate(half=0.02, n=5), tilt(40.0), (2.0, 0.0, 0.0))
    pocket_a = _turned(plate(half=0.02, n=5), tilt(0.0), (3.0, 0.0, 0.0))  # faces +x
    pocket_b = _turned(plate(half=0.02, n=5), [0.0, -math.pi / 2, 0.0], (3.1, 0.0, 0.0))  # -x
    meshes = (wall, down20, down40, pocket_a, pocket_b)
    v, f = merge(*meshes)
    n = [len(m[1]) for m in meshes]
    mask = camera_facing_faces(v, f)
    expected = np.repeat([True, True, False, False, False], n)
    np.testing.assert_array_equal(mask, expected)
    far = camera_facing_faces(v, f, clearance_m=0.05)  # a camera 5 cm off fits in the pocket
    np.testing.assert_array_equal(far, np.repeat([True, True, False, True, True], n))
    with pytest.raises(ConfigError, match="clearance_m"):
        camera_facing_faces(v, f, clearance_m=0.0)


def test_summary_is_plain_numbers():
    v, f = plate()
    summary = scan_coverage(v, f, above(0.2)[None], K, DT_S).summary()
    assert summary["coverage_in_spec"] == pytest.approx(1.0)
    assert summary["incidence_limit_deg"] == 30.0 and summary["poses_used"] == 1
    assert all(isinstance(x, float | int) for x in summary.values())


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"incidence_limit_deg": 0.0}, "incidence_limit_deg"),
        ({"depth_range_m": (0.5, 0.1)}, "depth_range_m"),
        ({"pose_stride": 0}, "pose_stride"),
    ],
)
def test_bad_spec_is_a_config_error(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        CoverageSpec(**kwargs)


def test_bad_inputs_are_config_errors():
    v, f = plate()
    T = above(0.2)[None]
    bad_v = v.copy()
    bad_v[0, 0] = np.nan
    with pytest.raises(ConfigError, match="NaN"):
        scan_coverage(bad_v, f, T, K, DT_S)
    with pytest.raises(ConfigError, match="faces index"):
        scan_coverage(v, f + len(v), T, K, DT_S)
    with pytest.raises(ConfigError, match=r"\(K, 4, 4\)"):
        scan_coverage(v, f, np.eye(3), K, DT_S)
    with pytest.raises(ConfigError, match="orthonormal"):
        scan_coverage(v, f, 2 * T, K, DT_S)
    with pytest.raises(ConfigError, match="eligible"):
        scan_coverage(v, f, T, K, DT_S, eligible=np.ones(3, bool))
    with pytest.raises(ConfigError, match="dt_s"):
        scan_coverage(v, f, T, K, 0.0)


def test_picture_shows_seen_faces_in_colour_and_unseen_in_grey(tmp_path):
    """Half a plate hidden by the occluder: the PNG holds both the grey of never-seen faces
    and the colour of 0 deg, and one panel per scan."""
    import matplotlib.image as mpimg

    from inspect_env.scene import coverage as C

    base = plate(half=0.05, n=21)
    sheet = grid(np.linspace(0.0, 1.0, 3), np.linspace(-1.0, 1.0, 3), z=0.1)
    v, f = merge(base, sheet)
    eligible = np.arange(len(f)) < len(base[1])
    half = scan_coverage(v, f, above(0.3)[None], K, DT_S, eligible=eligible)
    full = scan_coverage(*base, above(0.3)[None], K, DT_S)
    one = C.coverage_picture(*base, full, tmp_path / "one.png")
    scans = {"hidden": _first(half, base), "all": full}
    two = C.coverage_picture(*base, scans, tmp_path / "two.png", title="two scans")
    img_one, img_two = mpimg.imread(one)[..., :3], mpimg.imread(two)[..., :3]
    assert img_two.shape[1] > img_one.shape[1]  # a second panel
    import matplotlib.pyplot as plt

    zero = np.array(plt.get_cmap("viridis_r")(0.0)[:3])

    def share(img, rgb):  # fraction of pixels that are the colour times a shade in [0.55, 1]
        ratio = img / np.maximum(rgb, 1e-3)
        shade = ratio.mean(axis=-1)
        return np.mean((np.ptp(ratio, axis=-1) < 0.06) & (shade > 0.5) & (shade < 1.02))

    grey = np.array(C.UNSEEN_RGB)
    assert share(img_one, zero) > 0.02 and share(img_two, zero) > 0.02
    # Text antialiasing makes a few grey pixels; the hidden half makes many more.
    assert share(img_two, grey) > max(0.02, 4 * share(img_one, grey))


def _first(scan, mesh):
    """The scan restricted to the first mesh's faces (drops the occluder's)."""
    from dataclasses import replace

    n = len(mesh[1])
    return replace(scan, best_incidence_deg=scan.best_incidence_deg[:n], eligible=scan.eligible[:n],
                   face_area_m2=scan.face_area_m2[:n])  # fmt: skip


def test_subdividing_a_coarse_plate_resolves_a_half_occlusion():
    """Two triangles make a plate 0.3 of which (x < 0) the sheet leaves visible: judged at
    their centroids (both at x > 0) it reads 0; split to 5 mm edges it reads the true 0.3."""
    from inspect_env.scene.coverage import face_geometry, subdivide

    coarse = grid([-0.03, 0.07], [-0.05, 0.05])
    sheet = grid(np.linspace(0.0, 1.0, 3), np.linspace(-1.0, 1.0, 3), z=0.1)

    def coverage(plate_mesh):
        v, f = merge(plate_mesh, sheet)
        eligible = np.arange(len(f)) < len(plate_mesh[1])
        return scan_coverage(v, f, above(0.3)[None], K, DT_S, eligible=eligible)

    assert coverage(coarse).coverage_in_spec == 0.0
    v, f, parent = subdivide(*coarse, max_edge_m=0.005)
    _, normals, areas = face_geometry(v, f)
    assert areas.sum() == pytest.approx(0.01)  # the same plate
    assert np.all(normals[:, 2] > 0.999)  # the same winding
    assert set(parent) == {0, 1} and np.bincount(parent).min() > 100
    tri = v[f]
    assert np.linalg.norm(tri - np.roll(tri, -1, axis=1), axis=2).max() <= 0.005
    assert coverage((v, f)).coverage_in_spec == pytest.approx(0.3, abs=0.02)
