"""The batched parts of the batched env (inspect_env.envs.vector_batch and the batched variants
in sensing/ and perception/) against the single ones they stand for: the same values bit for
bit, the same generator states after, and the batched env's two paths (``batched_finish``)
against each other."""

from __future__ import annotations

import numpy as np
import pytest
from test_vector_env import _same as _same_batch

import inspect_env  # noqa: F401  (registers the ids)
from inspect_env.core.frames import alignment_error, matrix_to_rotvec, rotvec_to_matrix
from inspect_env.core.intrinsics import Intrinsics
from inspect_env.envs.vector import InspectSurfaceVectorEnv
from inspect_env.envs.vector_batch import _alignment_errors, _rotvecs
from inspect_env.perception.estimator import PerceptionConfig
from inspect_env.perception.surface_fit import pca_plane, pca_planes
from inspect_env.sensing.depth_noise import (
    DepthNoiseConfig,
    apply_depth_noise,
    apply_depth_noise_batch,
    sample_episode_error,
)
from inspect_env.sensing.surrogate import SurrogatePerception

INTR = Intrinsics.d405(424, 240)


def _same(a, b, where: str) -> None:
    """``test_vector_env._same`` through tuples and lists (a step's result, per-env infos)."""
    if isinstance(a, (tuple, list)):
        assert isinstance(b, (tuple, list)) and len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{k}]")
        return
    _same_batch(a, b, where)


def _estimates_equal(a, b) -> bool:
    return (
        a.valid == b.valid
        and a.reason == b.reason
        and a.point_kind == b.point_kind
        and np.array_equal(a.normal, b.normal)
        and np.array_equal(a.point, b.point)
        and a.rms_m == b.rms_m
        and a.n_points == b.n_points
        and a.inlier_ratio == b.inlier_ratio
    )


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_depth_noise_batch_equals_one_call_per_frame(dtype):
    """Every term on (flying pixels, holes, quantisation at several scales), mixed range and
    systematic switches, one frame without an episode error; the generators end alike."""
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.1, 0.6, (5, 60, 106)).astype(dtype)
    depth[:, :8] = 0.0
    depth[:, 20:30, 10:90] *= 1.3  # depth edges: flying pixels
    depth[1, 5, 5] = np.nan
    intr = Intrinsics(INTR.fx / 4, INTR.fy / 4, INTR.cx / 4, INTR.cy / 4, 106, 60)
    configs = [
        DepthNoiseConfig(quantise_scale=float(i + 1), range_on=bool(i % 2), systematic_on=i != 2)
        for i in range(5)
    ]
    episodes = [sample_episode_error(c, np.random.default_rng(i)) for i, c in enumerate(configs)]
    episodes[3] = None
    one = [np.random.default_rng(10 + i) for i in range(5)]
    many = [np.random.default_rng(10 + i) for i in range(5)]
    out = apply_depth_noise_batch(depth, intr, configs, many, episodes)
    assert out.dtype == dtype and out.shape == depth.shape
    for i in range(5):
        single = apply_depth_noise(depth[i], intr, configs[i], one[i], episodes[i])
        np.testing.assert_array_equal(out[i], single)
        assert one[i].random() == many[i].random()
    assert np.count_nonzero(out == 0) > np.count_nonzero(depth == 0)  # holes and range cut


def test_surrogate_estimate_batch_equals_the_single_estimate():
    """Misses, normals pointing away, hits out of range (too few grid points), partly out of
    range (the per-env finish) and grazing views, with per-env noise scales."""
    sur = SurrogatePerception(INTR, PerceptionConfig())
    n = 48
    rng = np.random.default_rng(3)
    dist = rng.uniform(0.05, 1.2, n)
    normals = rng.standard_normal((n, 3))
    normals[:, 2] = -3 * np.abs(normals[:, 2])
    normals[7] = [1.0, 0.0, -0.02]  # grazing
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    normals[3] *= -1.0  # pointing away from the camera
    seen = rng.random(n) > 0.1
    noises = [
        sur.noise_for_grid(DepthNoiseConfig(axial_scale=float(s), correlated_on=i % 7 > 0))
        for i, s in enumerate(rng.uniform(0.5, 1.5, n))
    ]
    episodes = [
        sample_episode_error(c, np.random.default_rng(i)) if i % 5 else None
        for i, c in enumerate(noises)
    ]
    one = [np.random.default_rng(100 + i) for i in range(n)]
    many = [np.random.default_rng(100 + i) for i in range(n)]
    batch = sur.estimate_batch(dist, normals, seen, noises, many, episodes)
    reasons = set()
    for i in range(n):
        hit = np.array([0.0, 0.0, dist[i]]) if seen[i] else None
        single = sur.estimate(
            hit, normals[i] if seen[i] else None, _unscaled(noises[i], sur), one[i], episodes[i]
        )
        assert _estimates_equal(batch[i], single), (i, batch[i], single)
        assert one[i].random() == many[i].random()
        reasons.add(single.reason.split(" (")[0])
    assert sum(e.valid for e in batch) > n // 2
    assert {"the optical axis does not meet the surface", "too few points in range"} <= reasons


def _unscaled(grid_noise: DepthNoiseConfig, sur: SurrogatePerception) -> DepthNoiseConfig:
    """A config whose grid model (``noise_for_grid``) is ``grid_noise``: the single estimate
    takes the episode's model and scales it itself."""
    from dataclasses import replace

    full = replace(grid_noise, axial_scale=grid_noise.axial_scale * sur.block)
    assert sur.noise_for_grid(full) == grid_noise
    return full


def test_pca_planes_equal_pca_plane():
    rng = np.random.default_rng(1)
    pts = rng.standard_normal((20, 36, 3)) * [0.02, 0.02, 0.001] + [0.0, 0.0, 0.3]
    normals, centroids, evals = pca_planes(pts)
    for i in range(20):
        n, c, e = pca_plane(pts[i])
        assert np.array_equal(n, normals[i]) and np.array_equal(c, centroids[i])
        assert np.array_equal(e, evals[i])


def test_batched_rotation_vectors_and_alignment_errors_equal_the_single_ones():
    rng = np.random.default_rng(0)
    rv = rng.standard_normal((60, 3))
    rv[:4] *= 1e-8  # the small-angle branch
    rv[4:8] *= (np.pi - 1e-6) / np.linalg.norm(rv[4:8], axis=1)[:, None]  # near pi
    R = np.array([rotvec_to_matrix(r) for r in rv])
    R[8] = np.eye(3)
    out = _rotvecs(R)
    for i in range(60):
        assert np.array_equal(out[i], matrix_to_rotvec(R[i]))
    n = rng.standard_normal((60, 3))
    n[0], n[1], n[2] = [0, 0, -1], [0, 0, 1], [0, 1e-14, -1]  # aligned, reversed, nearly
    err = _alignment_errors(n)
    for i in range(60):
        assert np.array_equal(err[i], alignment_error(n[i]))


@pytest.mark.parametrize(
    ("kwargs", "n", "steps"),
    [
        ({"perception_model": "surrogate"}, 4, 70),
        ({"raycast_method": "analytic"}, 2, 24),
        ({"perception_model": "surrogate", "reward": {"below_band": 1.0}}, 3, 60),  # an option
    ],
)
def test_batched_finish_equals_the_per_env_path(kwargs, n, steps):
    """``batched_finish=True`` (the default) against ``False`` (each env's finish_step):
    ``step`` (batched infos from the arrays) and ``step_envs`` (per-env dicts), autoresets
    included (episodes of 12 steps)."""
    fast = InspectSurfaceVectorEnv(n, max_episode_steps=12, include_depth=False, **kwargs)
    slow = InspectSurfaceVectorEnv(
        n, max_episode_steps=12, include_depth=False, batched_finish=False, **kwargs
    )
    try:
        assert fast.batched_finish and not slow.batched_finish
        _same(fast.reset(seed=3), slow.reset(seed=3), "reset")
        rng = np.random.default_rng(8)
        for k in range(steps):
            a = rng.uniform(-0.5, 0.5, (n, 6)).astype(np.float32)
            if k % 2:
                _same(fast.step(a), slow.step(a), f"step {k}")
            else:
                _same(fast.step_envs(a), slow.step_envs(a), f"step_envs {k}")
                _same(fast.observations, slow.observations, f"obs {k}")
    finally:
        fast.close()
        slow.close()


def test_batched_finish_option_is_checked():
    with pytest.raises(ValueError, match="batched_finish must be a bool"):
        InspectSurfaceVectorEnv(2, include_depth=False, batched_finish="yes")


@pytest.mark.parametrize(
    "kwargs",
    [
        {"perception_model": "surrogate", "estimator": "fused"},  # the fused estimator's state
        {"include_depth": True},  # the image env renders
    ],
)
def test_batched_finish_falls_back_to_each_env_where_it_does_not_apply(kwargs):
    options = {"include_depth": False, **kwargs}
    envs = InspectSurfaceVectorEnv(2, **options)
    try:
        assert not envs.batched_finish
        envs.reset(seed=0)
        _, rewards, *_ = envs.step(np.zeros((2, 6), np.float32))
        assert np.isfinite(rewards).all()
    finally:
        envs.close()


def test_the_below_band_reward_option_batched_equals_the_per_env_path_where_it_pays():
    """``reward={"below_band": w}`` (off by default): the batched finish computes the term as
    ``rewards.below_band_term`` does, on episodes the paper's law takes well into the band."""
    from inspect_env.controllers.policy import AdmittancePolicy

    kw = {"perception_model": "surrogate", "reward": {"below_band": 1.0}}
    fast = InspectSurfaceVectorEnv(2, max_episode_steps=300, include_depth=False, **kw)
    slow = InspectSurfaceVectorEnv(
        2, max_episode_steps=300, include_depth=False, batched_finish=False, **kw
    )
    policies = [AdmittancePolicy() for _ in range(2)]
    try:
        _same(fast.reset(seed=3), slow.reset(seed=3), "reset")
        paid = 0.0
        for k in range(270):
            obs = fast.observations
            a = np.stack(
                [p.act({key: v[j] for key, v in obs.items()}) for j, p in enumerate(policies)]
            )
            got, want = fast.step_envs(a.astype(np.float32)), slow.step_envs(a.astype(np.float32))
            _same(got, want, f"step_envs {k}")
            paid = max(paid, *(info["reward_terms"]["below_band"] for info in got[-1]))
        assert paid > 0.5  # the term's non-zero branch was compared, not only its zeros
    finally:
        fast.close()
        slow.close()
