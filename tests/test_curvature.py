"""Curvature feed-forward (controllers/curvature.py): the predicted normal rate against the
true one on a sphere and on cylinders (finite differences of exact ray casts), the standoff
rate, the fall-backs, and the policy's closed loop on a known sphere with perfect perception."""

from __future__ import annotations

import math

import numpy as np
import pytest

from inspect_env.controllers.admittance import AdmittanceConfig
from inspect_env.controllers.curvature import (
    CurvatureConfig,
    CurvatureFeedforwardPolicy,
    feedforward_rate,
    shape_operator_cam,
    standoff_rate,
)
from inspect_env.controllers.policy import AdmittancePolicy
from inspect_env.core.errors import ConfigError
from inspect_env.core.frames import T_to_pose, make_T, rotvec_to_matrix

# --- exact geometry: a sphere or a cylinder (axis along world y) about the origin -----------


def _hit(kind: str, radius: float, concave: bool, o, z):
    """Where the ray ``o + t z`` meets the surface first (t > 0) and the normal there toward
    the ray's origin. The surface is ``|q| = radius`` with ``q = (x, y, z)`` for a sphere,
    ``(x, 0, z)`` for a cylinder; convex: the camera outside, concave: inside."""
    mask = np.array([1.0, 1.0, 1.0]) if kind == "sphere" else np.array([1.0, 0.0, 1.0])
    om, zm = o * mask, z * mask
    a, b, c = zm @ zm, 2 * om @ zm, om @ om - radius**2
    disc = math.sqrt(b * b - 4 * a * c)
    roots = sorted(((-b - disc) / (2 * a), (-b + disc) / (2 * a)))
    t = roots[0] if not concave else roots[1]
    p = o + t * z
    n = (p * mask) / radius
    return p, (n if not concave else -n), t


def _camera(kind, radius, concave, standoff, tilt_deg, az):
    """A camera over the surface point (0, 0, radius) [convex] or (0, 0, -radius) [concave]
    at ``standoff`` along its axis, tilted by ``tilt_deg`` about a tangent axis."""
    top = np.array([0.0, 0.0, radius if not concave else -radius])
    n0 = np.array([0.0, 0.0, 1.0])  # toward the camera in both cases
    axis = np.array([math.cos(az), math.sin(az), 0.0])
    z = rotvec_to_matrix(axis * math.radians(tilt_deg)) @ (-n0)
    x = np.array([1.0, 0.0, 0.0]) - z * z[0]
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z])
    return R, top - standoff * z


def _true_rate(kind, radius, concave, R, o, v_cam, w_cam, dt=1e-5):
    """Angular velocity [rad/s, cam axes] of the normal at the axis hit, and ds/dt [m/s] of
    the hit distance, under the camera twist (v, w) [cam frame], by central differences."""
    out = []
    for sign in (-1.0, 1.0):
        Rn = R @ rotvec_to_matrix(sign * dt * w_cam)
        on = o + sign * dt * (R @ v_cam)
        out.append(_hit(kind, radius, concave, on, Rn[:, 2]))
    (_, n0, t0), (_, n1, t1) = out
    omega_world = np.cross(0.5 * (n0 + n1), (n1 - n0) / (2 * dt))
    return R.T @ omega_world, (t1 - t0) / (2 * dt)


def _perception(kind, radius, concave, R, o):
    """Perfect perception: normal and pivot in cam, and K in cam."""
    p, n, _ = _hit(kind, radius, concave, o, R[:, 2])
    sign = 1.0 if not concave else -1.0
    if kind == "sphere":
        K_world = sign * (np.eye(3) - np.outer(n, n)) / radius
    else:
        t = np.cross(n, [0.0, 1.0, 0.0])
        t /= np.linalg.norm(t)
        K_world = sign * np.outer(t, t) / radius
    return R.T @ n, R.T @ (p - o), R.T @ K_world @ R


CASES = [
    # kind, radius [m], concave, standoff [m], tilt [deg]
    ("sphere", 0.1, False, 0.3, 0.0),
    ("sphere", 0.1, False, 0.3, 8.0),
    ("sphere", 0.5, False, 0.25, 3.0),
    ("cylinder", 0.05, False, 0.3, 0.0),
    ("cylinder", 0.2, False, 0.3, 6.0),
    ("cylinder", 0.5, True, 0.3, 0.0),
    ("cylinder", 0.5, True, 0.3, 5.0),
    ("cylinder", 0.1, True, 0.3, 4.0),  # the camera beyond the centre of curvature
    ("sphere", 0.45, True, 0.3, 2.0),
]


@pytest.mark.parametrize("kind,radius,concave,standoff,tilt", CASES)
def test_predicted_normal_rate_matches_the_true_one(kind, radius, concave, standoff, tilt):
    rng = np.random.default_rng(7)
    R, o = _camera(kind, radius, concave, standoff, tilt, az=0.7)
    n_cam, p_cam, K_cam = _perception(kind, radius, concave, R, o)
    for _ in range(5):
        v = np.array([*rng.normal(0.0, 0.02, 2), 0.0])  # an operator's lateral scan
        w = np.array([*rng.normal(0.0, 0.05, 2), 0.0])  # the law's own tilt rate
        w_ff, _ = feedforward_rate(n_cam, p_cam, K_cam, v, w)
        true, _ = _true_rate(kind, radius, concave, R, o, v, w + w_ff)
        assert np.linalg.norm(w_ff - true) <= 0.02 * np.linalg.norm(true) + 1e-9


def test_aligned_sphere_closed_form():
    """Aligned over a convex sphere: |w_ff| = |v| / (R + s); concave: |v| / (R - s)."""
    for concave, expect in ((False, 0.02 / 0.4), (True, 0.02 / (0.5 - 0.3))):
        radius = 0.1 if not concave else 0.5
        R, o = _camera("sphere", radius, concave, 0.3, 0.0, 0.0)
        n, p, K = _perception("sphere", radius, concave, R, o)
        w_ff, _ = feedforward_rate(n, p, K, np.array([0.02, 0.0, 0.0]), np.zeros(3))
        assert np.linalg.norm(w_ff) == pytest.approx(expect, rel=1e-9)
        assert abs(w_ff[0]) < 1e-12 and w_ff[2] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("kind,radius,concave,standoff,tilt", CASES)
def test_standoff_rate_matches_the_ray_cast(kind, radius, concave, standoff, tilt):
    rng = np.random.default_rng(3)
    R, o = _camera(kind, radius, concave, standoff, tilt, az=1.9)
    n_cam, p_cam, K_cam = _perception(kind, radius, concave, R, o)
    v = np.array([*rng.normal(0.0, 0.02, 2), 0.01])
    w = np.array([*rng.normal(0.0, 0.05, 2), 0.1])
    w_ff, _ = feedforward_rate(n_cam, p_cam, K_cam, v, w)
    _, ds_true = _true_rate(kind, radius, concave, R, o, v, w + w_ff)
    ds = standoff_rate(n_cam, p_cam, v, w + w_ff, w_ff)
    assert ds == pytest.approx(ds_true, abs=2e-4 * max(1.0, abs(ds_true) / 1e-3))


def test_min_lever_caps_the_surface_speed_at_the_centre_of_curvature():
    R, o = _camera("cylinder", 0.3, True, 0.3, 0.0, 0.0)  # the camera at the axis
    n, p, K = _perception("cylinder", 0.3, True, R, o)
    v = np.array([0.02, 0.0, 0.0])
    _, v_s = feedforward_rate(n, p, K, v, np.zeros(3), min_lever=0.25)
    assert np.linalg.norm(v_s) <= 0.02 / 0.25 + 1e-12


def test_shape_operator_from_the_fusion_basis():
    B = np.column_stack([[1.0, 0, 0], [0, 1.0, 0]])
    R = rotvec_to_matrix([0.0, 0.0, 0.5])
    K = shape_operator_cam(np.array([2.0, 0.0, 0.0]), B, R)
    assert np.allclose(K, 2.0 * np.outer(R.T[:, 0], R.T[:, 0]))


def test_config_rejects_bad_values():
    with pytest.raises(ConfigError):
        CurvatureConfig(error_source="magic")
    with pytest.raises(ConfigError):
        CurvatureConfig(min_lever=0.0)


# --- the policy on a sphere with perfect perception --------------------------------------------


def _obs(n_cam, p_cam, R, o, cmd, valid=True):
    return {
        "normal_cam": n_cam.astype(np.float32),
        "pivot_cam": p_cam.astype(np.float32),
        "perception_valid": np.array([1.0 if valid else 0.0], np.float32),
        "perception_quality": np.array([1.0, 0.05, 1.0], np.float32),
        "error_cam": np.zeros(3, np.float32),
        "tcp_pose_base": T_to_pose(make_T(R, o)).astype(np.float32),
        "operator_cmd": cmd.astype(np.float32),
    }


def _scan(policy, radius: float, steps: int, dt: float = 1 / 30, latency: int = 1, speed=0.02):
    """Ideal execution over a convex sphere: the camera moves by each action's twist; the
    observation is the exact surface under the pose ``latency`` steps before. Returns the
    true error [deg] per step (and the twists in ``policy.twists``)."""
    R, o = _camera("sphere", radius, False, 0.3, 0.0, 0.0)
    history = [(R, o)] * (latency + 1)
    cmd = np.array([speed, 0.0, 0.0, 0.0, 0.0, 0.0])
    errors, policy.twists = [], []
    policy.reset()
    for _ in range(steps):
        Rc, oc = history[0]
        n, p, _ = _perception("sphere", radius, False, Rc, oc)
        a = policy.act(_obs(n, p, R, o, cmd))
        twist = a.astype(float) * np.array([0.25] * 3 + [1.0] * 3)
        policy.twists.append(twist)
        o = o + dt * (R @ twist[:3])
        R = R @ rotvec_to_matrix(dt * twist[3:])
        history = history[1:] + [(R, o)]
        _, n_now, _ = _hit("sphere", radius, False, o, R[:, 2])
        errors.append(math.degrees(math.acos(min(1.0, -float(n_now @ R[:, 2])))))
    return np.array(errors)


def test_policy_tracks_a_scanned_sphere_the_law_alone_lags():
    plain = _scan(AdmittancePolicy(AdmittanceConfig()), 0.1, 150)
    ff = _scan(CurvatureFeedforwardPolicy(AdmittanceConfig()), 0.1, 150)
    # The law alone lags the normal that turns at 0.02 / 0.4 rad/s (2.9 deg/s) under the scan.
    assert plain[-30:].mean() > 1.0
    assert ff[-30:].mean() < 0.1 * plain[-30:].mean()


def test_policy_without_perception_is_the_law():
    law, policy = AdmittancePolicy(AdmittanceConfig()), CurvatureFeedforwardPolicy()
    R, o = _camera("sphere", 0.2, False, 0.3, 5.0, 0.0)
    n, p, _ = _perception("sphere", 0.2, False, R, o)
    for valid in (False, True):  # invalid frames, then too few fused frames
        obs = _obs(n, p, R, o, np.array([0.01, 0, 0, 0, 0, 0.0]), valid)
        obs["error_cam"] = np.array([0.05, -0.02, 0.0], np.float32) * valid
        assert np.array_equal(policy.act(obs), law.act(obs))
        assert not np.any(policy.last_feedforward)


def test_named_policy_for_eval_and_bridge():
    from inspect_env.training.policies import NAMED_POLICIES, resolve_policy

    assert "admittance-curvature" in NAMED_POLICIES
    policy = resolve_policy("admittance-curvature").make(AdmittanceConfig(v_max_mps=0.08), 1 / 60)
    assert isinstance(policy, CurvatureFeedforwardPolicy)
    assert policy.inner.config.v_max_mps == 0.08 and policy.ctrl_dt_s == pytest.approx(1 / 60)


def test_policy_keeps_v_max_with_a_fast_operator():
    policy = CurvatureFeedforwardPolicy(AdmittanceConfig(v_max_mps=0.1))
    errors = _scan(policy, 0.5, 90, speed=0.12)  # the operator asks for more than v_max
    speeds = np.linalg.norm(np.array(policy.twists)[:, :3], axis=1)
    assert speeds.max() <= 0.1 + 1e-6 and errors[-1] < 1.0


def test_with_a_still_operator_the_tilt_is_the_laws():
    """No operator motion: the orbit keeps the surface point, so no feed-forward, and the law
    aligns on the raw estimate: the rotation commanded is the paper's law's, step for step."""
    law, policy = AdmittancePolicy(AdmittanceConfig()), CurvatureFeedforwardPolicy()
    R, o = _camera("sphere", 0.2, False, 0.3, 12.0, 0.4)
    n, p, _ = _perception("sphere", 0.2, False, R, o)
    obs = _obs(n, p, R, o, np.zeros(6))
    from inspect_env.core.frames import alignment_error

    obs["error_cam"] = alignment_error(n).astype(np.float32)
    for _ in range(20):
        a_law, a = law.act(obs), policy.act(obs)
        np.testing.assert_allclose(a[3:], a_law[3:], atol=1e-6)
    assert not np.any(policy.last_feedforward)


# --- the tracking gain (issue 26 item 3; off by default) ---------------------------------------


def _tilted_pair(gain: float, cmd, steps: int = 10):
    """A camera 3 deg off the normal of a sphere, perfect perception, the same observation each
    step; the actions of the policy without and with the tracking gain ``gain``."""
    from inspect_env.core.frames import alignment_error

    R, o = _camera("sphere", 0.2, False, 0.3, 3.0, 0.4)
    n, p, _ = _perception("sphere", 0.2, False, R, o)
    obs = _obs(n, p, R, o, np.asarray(cmd, dtype=float))
    obs["error_cam"] = alignment_error(n).astype(np.float32)
    off = CurvatureFeedforwardPolicy()
    on = CurvatureFeedforwardPolicy(curvature=CurvatureConfig(tracking_gain_per_s=gain))
    for _ in range(steps):
        a_off, a_on = off.act(obs), on.act(obs)
    scale = np.array([0.25] * 3 + [1.0] * 3)
    return a_off.astype(float) * scale, a_on.astype(float) * scale, alignment_error(n), p


def test_tracking_gain_is_a_tilt_about_the_surface_point():
    """While the operator moves the camera the option adds w = k e (its tilt rate about the
    camera's x/y, proportional to the error) and the orbit that keeps the point on the axis
    still (v_P = v + w x p unchanged)."""
    k = 1.3
    tw_off, tw_on, e, p = _tilted_pair(k, [0.02, 0.0, 0.0, 0.0, 0.0, 0.0])
    dw = tw_on[3:] - tw_off[3:]
    np.testing.assert_allclose(dw[:2], k * e[:2], rtol=0.02, atol=2e-4)
    assert np.linalg.norm(dw[:2]) > 0.05  # 3 deg at 1.3 1/s: 0.068 rad/s
    s = float(p[2])
    v_p = lambda tw: tw[:3] + np.cross(tw[3:], [0.0, 0.0, s])  # noqa: E731
    np.testing.assert_allclose(v_p(tw_on)[:2], v_p(tw_off)[:2], atol=2e-4)


def test_tracking_gain_off_by_default_and_without_operator_motion():
    assert CurvatureConfig().tracking_gain_per_s == 0.0
    tw_off, tw_on, _, _ = _tilted_pair(1.3, np.zeros(6))
    assert np.array_equal(tw_off, tw_on)
    with pytest.raises(ConfigError, match="tracking_gain_per_s"):
        CurvatureConfig(tracking_gain_per_s=-1.0)
