"""The C servo loop (inspect_env/robot/_native.c) against the Python servo it mirrors: same
commands, same physics, same state, to rounding, through ramps, latency, singularities, joint
limits and halts."""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np
import pytest

from inspect_env.core import constants as C
from inspect_env.robot import native
from inspect_env.robot.model import point_jacobian_base
from inspect_env.robot.servo import ServoConfig
from inspect_env.robot.sim import ArmSim

pytestmark = pytest.mark.skipif(
    os.environ.get("INSPECT_ENV_NATIVE") == "0", reason="C loop disabled (INSPECT_ENV_NATIVE=0)"
)


def test_the_c_loop_is_built_and_used():
    """`pip install` builds it where a C compiler exists (this project's CI machines do)."""
    assert native.available()
    assert ArmSim().servo.native


def _pair(q=None, config: ServoConfig | None = None) -> tuple[ArmSim, ArmSim]:
    sims = (ArmSim(), ArmSim())
    sims[1].servo._native = None  # the Python reference
    for sim in sims:
        if q is not None:
            sim.reset_to(q)
        if config is not None:
            sim.servo.config = config
    return sims


def _assert_same(a: ArmSim, b: ArmSim) -> None:
    np.testing.assert_allclose(a.data.qpos, b.data.qpos, rtol=0, atol=1e-10)
    np.testing.assert_allclose(a.data.qvel, b.data.qvel, rtol=0, atol=1e-8)
    np.testing.assert_allclose(a.data.ctrl, b.data.ctrl, rtol=0, atol=1e-9)
    sa, sb = a.servo, b.servo
    np.testing.assert_allclose(sa.last_qd, sb.last_qd, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sa.executed_twist_base, sb.executed_twist_base, rtol=0, atol=1e-12)
    assert sa.last_scale == pytest.approx(sb.last_scale, abs=1e-9)
    assert sa.last_cond == pytest.approx(sb.last_cond, rel=1e-9)
    assert (sa._time, sa._cycle, len(sa._queue)) == (sb._time, sb._cycle, len(sb._queue))


def test_random_commands_with_latency_and_gain_match():
    config = replace(ServoConfig(), latency_s=0.011, velocity_gain=1.03)
    a, b = _pair(config=config)
    rng = np.random.default_rng(0)
    for k in range(90):  # 3 s of 30 Hz commands, 16-17 steps each
        twist = np.concatenate([rng.uniform(-0.05, 0.05, 3), rng.uniform(-0.3, 0.3, 3)])
        accel = rng.uniform(0.5, 2.0) if k % 7 else None  # None: the config's
        for sim in (a, b):
            sim.servo.speed_l(twist, acceleration=accel)
            sim.step(17 if k % 3 else 16)
        _assert_same(a, b)
    assert np.linalg.norm(a.q() - C.UR5E_HOME_Q) > 0.1  # it moved


def test_singular_approach_matches():
    q = C.UR5E_HOME_Q.copy()
    q[4] = 0.12
    a, b = _pair(q)
    J = point_jacobian_base(a.model, a.data, a.idx, a.servo.tcp_T_world()[:3, 3])
    direction = np.zeros(6)
    direction[4] = -1.0
    twist = J @ direction
    twist *= 0.2 / np.linalg.norm(twist[:3])
    scales = []
    for sim in (a, b):
        sim.servo.speed_l(twist, acceleration=2.0)
    for _ in range(50):
        for sim in (a, b):
            sim.step(16)
        scales.append(a.servo.last_scale)
        _assert_same(a, b)
    assert min(scales) < 0.5  # the slow-down was exercised


def test_joint_limit_approach_and_halt_match():
    q = C.UR5E_HOME_Q.copy()
    q[5] = C.JOINT_RANGE_RAD[5, 1] - 0.3
    a, b = _pair(q, replace(ServoConfig(), ik_period_steps=1))
    for sim in (a, b):
        sim.servo.speed_l([0, 0, 0, 0, 0, -1.0], acceleration=5.0)
        sim.step(700)
    _assert_same(a, b)
    assert a.q()[5] > C.JOINT_RANGE_RAD[5, 1] - 0.05  # reached the slow-down band
    for sim in (a, b):
        sim.servo.halt()
        sim.step(5)
        sim.servo.speed_l([0.02, 0, 0, 0, 0, 0])
        sim.step(200)
    _assert_same(a, b)


def test_a_pickled_arm_rebuilds_its_loop_and_steps_the_same():
    import pickle

    a = ArmSim()
    a.servo.speed_l([0.02, 0.0, 0.01, 0.0, 0.1, 0.0])
    a.step(40)
    b = pickle.loads(pickle.dumps(a))
    assert b.servo.native and b.servo._native is not a.servo._native
    for sim in (a, b):
        sim.step(100)
    _assert_same(a, b)
