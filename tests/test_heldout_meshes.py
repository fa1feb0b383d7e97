"""The held-out meshes (tests/heldout_meshes.py) are where it says, as it says."""

from __future__ import annotations

import math

import numpy as np
import pytest
from heldout_meshes import HELDOUT, heldout_mesh, read_mesh

from inspect_env.core.frames import make_T
from inspect_env.core.intrinsics import Intrinsics
from inspect_env.scene.coverage import camera_facing_faces, face_geometry, scan_coverage

UNIT_M = {"mm": 1e-3, "m": 1.0}


@pytest.mark.parametrize("entry", HELDOUT, ids=lambda m: m.name)
def test_heldout_mesh_matches_its_entry(entry):
    _, path = heldout_mesh(entry.name)
    vertices, faces = read_mesh(path)
    assert len(faces) == entry.n_triangles
    np.testing.assert_allclose(np.ptp(vertices, axis=0), entry.extent, rtol=2e-3)
    size_m = np.ptp(vertices, axis=0).max() * UNIT_M[entry.units] * entry.scale
    assert 0.15 <= size_m <= 0.6  # the stated scale gives a part an inspection cell holds
    # Outward winding: the faces at the bottom of the up axis face down, those at its top up.
    centroids, normals, areas = face_geometry(vertices, faces)
    z = centroids[:, 2]
    low, high = z < z.min() + 0.05 * np.ptp(z), z > z.max() - 0.05 * np.ptp(z)
    assert np.average(normals[low, 2], weights=areas[low]) < -0.3
    assert np.average(normals[high, 2], weights=areas[high]) > 0.3


def test_ring_gear_scanned_from_above_is_mostly_covered_but_not_its_tooth_flanks():
    """Coverage on a real concave part: one head-on view 0.3 m above the scaled ring gear."""
    entry, path = heldout_mesh("ring_gear")
    vertices, faces = read_mesh(path)
    vertices = vertices * UNIT_M[entry.units] * entry.scale
    eligible = camera_facing_faces(vertices, faces)
    assert 0.2 < eligible.mean() < 0.8
    top = vertices[:, 2].max()
    T = make_T(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, top + 0.3])[None]
    cov = scan_coverage(vertices, faces, T, Intrinsics.d405(), 1 / 30, eligible=eligible)
    assert 0.3 < cov.coverage_in_spec < cov.coverage_seen <= 1.0


@pytest.mark.slow
@pytest.mark.parametrize("name", ["pinion", "duck"])
def test_the_controller_aligns_on_a_heldout_part(name):
    """The whole path on a mesh nobody here made, in its file units at the scale a user would
    pick: load, place, start pose, ray-cast perception, truth on the triangles, the paper's law,
    seeds 0-5 for 15 s. A regression guard at the issue's level (90 %: every one of six, and a
    median final error of 0.4 deg); docs/parts.md has the 12-episode figures."""
    import gymnasium as gym

    import inspect_env  # noqa: F401  (registers the ids)
    from inspect_env.controllers.policy import AdmittancePolicy

    entry, path = heldout_mesh(name)
    env = gym.make(
        "InspectSurfaceLite-v1", part=str(path), part_units=entry.units, part_scale=entry.scale
    )
    policy = AdmittancePolicy.for_env(env)
    final = []
    for seed in range(6):
        obs, info = env.reset(seed=seed)
        policy.reset()
        assert np.isfinite(info["error_deg"]) and 4.0 <= info["error_deg"] <= 46.0
        for _ in range(450):
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
            if terminated:
                break
        final.append(math.inf if terminated else info["error_deg"])
    env.close()
    aligned = sum(e <= 1.0 for e in final)
    assert aligned == 6, f"{aligned}/6 aligned within 1 deg: {np.round(final, 2)}"
    assert np.median(final) <= 0.4, f"median final error {np.median(final):.2f} deg"


@pytest.mark.slow
def test_the_scanning_operator_stays_on_the_heldout_duck():
    """part-scan on the duck (scale 0.15), the curvature feed-forward policy, seeds 0-2 (3
    episodes, for the suite's 15 minutes; 25 s here on a quiet machine) through
    the evaluation's own episode path: every episode succeeds and the mean tracking error is at
    most 1 deg (the issue's part-scan level; docs/parts.md has the 12-episode figures: 12/12,
    0.53 deg)."""
    from inspect_env.evaluation import harness, parallel

    entry, path = heldout_mesh("duck")
    job = parallel.EpisodeJob(
        "part-scan", policy="admittance-curvature", noise="d405", image=False,
        env=(("part", (str(path),)), ("part_scale", entry.scale), ("part_units", entry.units)),
    )  # fmt: skip
    env, policy, scenario, n_steps = parallel._prepared(job)
    records = [harness.run_episode(env, policy, scenario, seed, n_steps, reference=False)[0]
               for seed in range(3)]  # fmt: skip
    parallel.release_worker_cache()
    tracking = [r["tracking_error_deg"] for r in records]
    reasons = [r["termination_reason"] for r in records]
    assert all(r["success"] for r in records), list(zip(reasons, tracking, strict=True))
    assert np.mean(tracking) <= 1.0, np.round(tracking, 2)
