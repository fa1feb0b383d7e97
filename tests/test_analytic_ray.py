"""The analytic ROI ray cast (inspect_env.sensing.analytic_ray) against mj_multiRay: the same
hits on every surface kind (to rounding on the closed forms, within the triangulation's sag on
the height fields), MuJoCo kept for the rays it cannot decide, and the env option."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from inspect_env.controllers.policy import AdmittancePolicy
from inspect_env.core.errors import ConfigError
from inspect_env.envs.env import InspectSurfaceEnv
from inspect_env.scene.surfaces import height_field
from inspect_env.sensing.analytic_ray import AnalyticScene, ray_cylinder

# The height field's triangulation against its smooth function: kappa * cell^2 / 8 along the
# normal (cell 4.6 mm); the most curved concave cylinder (r 5 cm) sags ~0.05 mm, more along
# a tilted ray. Measured worst over these states: 7.7e-5 m (cyl_concave), 2.3e-5 (wavy).
HFIELD_TOL_M = 1.5e-4
SMOOTH_TOL_M = 1e-9


def _states(kind: str, seeds: range, steps: int = 24):
    """(env, dirs, origin) at states the reference controller visits on ``kind``."""
    env = InspectSurfaceEnv(include_depth=False, surface_kinds=(kind,))
    rc = env.sensor._raycaster
    site = env.sim.idx.site_camera
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        policy = AdmittancePolicy(ctrl_dt_s=env.cfg.ctrl_dt_s)
        for k in range(steps):
            if k % 8 == 0:
                R = env.data.site_xmat[site].reshape(3, 3)
                yield env, rc._rays_cam @ R.T, env.data.site_xpos[site].copy()
            obs, *_ = env.step(policy.act(obs))
    env.close()


def _mujoco(env, origin, dirs) -> np.ndarray:
    n = len(dirs)
    dist, gid = np.zeros(n), np.zeros(n, dtype=np.int32)
    group = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)
    mujoco.mj_multiRay(
        env.model, env.data, origin, dirs.ravel(), group, 1, -1, gid, dist, None, n, 2.0
    )
    return dist


@pytest.mark.parametrize(
    "kind, tol",
    [
        ("plane", SMOOTH_TOL_M),
        ("cyl_convex", SMOOTH_TOL_M),
        ("sphere", SMOOTH_TOL_M),
        ("cyl_concave", HFIELD_TOL_M),
        ("wavy", HFIELD_TOL_M),
        ("freeform", HFIELD_TOL_M),
    ],
)
def test_analytic_hits_agree_with_mj_multiray(kind, tol):
    frames = 0
    for env, dirs, origin in _states(kind, range(4)):
        scene = AnalyticScene(env.model)
        scene.set_height_field(height_field(env.episode.surface))
        assert scene.supported()
        got = scene.cast(env.data, origin, dirs, 2.0)
        want = _mujoco(env, origin, dirs)
        np.testing.assert_array_equal(got >= 0, want >= 0)  # the same rays hit something
        hit = want >= 0
        assert hit.mean() > 0.5  # the ROI sees the scene
        assert np.abs(got[hit] - want[hit]).max() <= tol
        frames += 1
    assert frames == 12


def test_height_field_rays_at_the_edge_go_to_mujoco():
    """A ray entering a height field through its side wall is MuJoCo's (the wall is not in the
    smooth height function): the analytic cast returns MuJoCo's distance for it."""
    env = InspectSurfaceEnv(include_depth=False, surface_kinds=("wavy",))
    env.reset(seed=3)
    g = env.scene.geoms["hfield"]
    pos, R = env.data.geom_xpos[g], env.data.geom_xmat[g].reshape(3, 3)
    size = env.model.hfield_size[env.model.geom_dataid[g]]
    # from outside the +x wall, slightly below the field's top, aimed inward and down
    origin = pos + R @ np.array([0.4, 0.0, float(size[2]) * 0.5])
    d = R @ np.array([-1.0, 0.0, -0.02])
    dirs = (d / np.linalg.norm(d))[None, :]
    scene = AnalyticScene(env.model)
    scene.set_height_field(height_field(env.episode.surface))
    got = scene.cast(env.data, origin, dirs, 2.0)
    want = _mujoco(env, origin, dirs)
    assert scene.fallback_rays == 1
    assert want[0] >= 0 and got[0] == pytest.approx(want[0], abs=1e-12)


def test_cylinder_closed_form_hits_side_and_cap():
    size = np.array([0.1, 0.25, 0.0])
    o = np.array([0.0, 0.0, 1.0])
    down = np.array([[0.0, 0.0, -1.0]])  # along the axis: the +z cap at 0.75
    side_o = np.array([1.0, 0.0, 0.0])
    inward = np.array([[-1.0, 0.0, 0.0]])  # perpendicular: the side at 0.9
    assert ray_cylinder(o, down, size)[0] == pytest.approx(0.75)
    assert ray_cylinder(side_o, inward, size)[0] == pytest.approx(0.9)
    assert np.isinf(ray_cylinder(side_o, -inward, size)[0])


def test_env_option_analytic_runs_and_is_checked():
    env = InspectSurfaceEnv(include_depth=False, raycast_method="analytic")
    obs, _ = env.reset(seed=5)
    policy = AdmittancePolicy(ctrl_dt_s=env.cfg.ctrl_dt_s)
    errors = []
    for _ in range(30):
        obs, _, terminated, _, info = env.step(policy.act(obs))
        errors.append(info["error_deg"])
        if terminated:
            break
    assert np.isfinite(errors).all()
    env.close()
    with pytest.raises(ConfigError, match="raycast_method"):
        InspectSurfaceEnv(include_depth=False, raycast_method="optix")


def test_analytic_and_mujoco_estimates_agree_on_smooth_kinds():
    """On the closed-form kinds both casts give the same depth to float32, so the env's
    observations agree to the estimator's sensitivity."""
    runs = []
    for method in ("mujoco", "analytic"):
        env = InspectSurfaceEnv(
            include_depth=False, surface_kinds=("sphere",), raycast_method=method
        )
        obs, _ = env.reset(seed=11)
        policy = AdmittancePolicy(ctrl_dt_s=env.cfg.ctrl_dt_s)
        trace = []
        for _ in range(20):
            obs, *_ = env.step(policy.act(obs))
            trace.append(np.concatenate([np.ravel(v) for v in obs.values()]))
        runs.append(np.array(trace))
        env.close()
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-6)


@pytest.mark.parametrize("kind", ["plane", "sphere", "cyl_concave", "wavy", "freeform"])
def test_full_field_of_view_agrees_with_mj_multiray(kind):
    """The depth observation's 60 x 106 rays over the whole view (table, edges, far hits beyond
    the range kept as MuJoCo keeps them): the same rays hit; distances within the sag, and
    within a few mm only where rays graze the concave cylinder's clipped rim (a kink)."""
    from inspect_env.sensing.raycast import PixelRaycaster

    env = InspectSurfaceEnv(
        include_depth=False, surface_kinds=(kind,), initial_error_deg=(30.0, 45.0)
    )
    us, vs = np.arange(0, 424, 4), np.arange(0, 240, 4)
    ref = PixelRaycaster(env.model, env.intrinsics, us, vs)
    got = PixelRaycaster(env.model, env.intrinsics, us, vs, method="analytic")
    site = env.sim.idx.site_camera
    for seed in range(4):
        env.reset(seed=seed)
        got.set_height_field(height_field(env.episode.surface))
        z_ref, z_got = ref.capture(env.data, site), got.capture(env.data, site)
        np.testing.assert_array_equal(z_ref > 0, z_got > 0)
        dz = np.abs(z_ref - z_got)[z_ref > 0]
        if kind in ("plane", "sphere"):
            assert dz.max() == 0.0
        elif kind == "cyl_concave":
            assert dz.max() < 5e-3 and np.mean(dz > HFIELD_TOL_M) < 0.05  # the rim rays
        else:
            assert dz.max() < HFIELD_TOL_M
    env.close()


def test_eval_raycast_flag_reaches_the_env():
    """``inspect-env eval --raycast analytic`` gives the episode jobs the env option; the
    default leaves the jobs as they were."""
    from inspect_env.evaluation import parallel
    from inspect_env.evaluation.harness import build_parser, raycast_override

    args = build_parser().parse_args(["--raycast", "analytic"])
    assert raycast_override(args) == (("raycast_method", "analytic"),)
    assert raycast_override(build_parser().parse_args([])) == ()
    job = parallel.EpisodeJob(
        "paper-15", "admittance", "d405", False, env=(("raycast_method", "analytic"),)
    )
    env = parallel.make_env(job)
    assert env.cfg.raycast_method == "analytic"
    env.close()
