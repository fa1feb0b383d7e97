"""The batched env (inspect_env.envs.vector) against N single envs: same seeds, same actions,
the same observations, rewards, terminations, truncations and infos, bit for bit; bad actions
refused per env before any physics; the SB3 adapter against DummyVecEnv."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import inspect_env  # noqa: F401  (registers the ids)
from inspect_env.core.errors import ActionError
from inspect_env.envs.vector import BatchActionError, InspectSurfaceVectorEnv
from inspect_env.robot.sim import ArmBatch, ArmSim

SURROGATE = {"perception_model": "surrogate"}


def _same(a, b, where: str) -> None:
    """Recursive equality of batched results (NaN equal to NaN, dtypes included)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and sorted(a) == sorted(b), (where, sorted(a), sorted(b))
        for key in a:
            _same(a[key], b[key], f"{where}.{key}")
        return
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape, (where, a.dtype, b.dtype, a.shape, b.shape)
    if a.dtype == object:
        for x, y in zip(a.ravel(), b.ravel(), strict=True):
            if isinstance(x, (dict, np.ndarray)):
                _same(x, y, where)
            else:
                assert type(x) is type(y) and (x == y or x != x and y != y), (where, x, y)
    elif a.dtype.kind in "fc":
        np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        assert np.array_equal(a, b), where


def _pair(env_id: str, n: int, **kwargs):
    batched = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)
    sync = gym.make_vec(env_id, num_envs=n, vectorization_mode="sync", **kwargs)
    return batched, sync


def _actions(rng: np.random.Generator, n: int) -> np.ndarray:
    a = rng.uniform(-0.4, 0.4, (n, 6))
    a[rng.random(n) < 0.1] *= 4.0  # some out of [-1, 1]: clipped alike
    return a.astype(np.float32)


def test_make_vec_returns_the_batched_env():
    envs = gym.make_vec("InspectSurfaceLite-v1", num_envs=3, **SURROGATE)
    try:
        assert isinstance(envs.unwrapped, InspectSurfaceVectorEnv)
        assert envs.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
        assert envs.action_space.shape == (3, 6)
        assert envs.observation_space["normal_cam"].shape == (3, 3)
        assert envs.unwrapped.max_episode_steps == 450
    finally:
        envs.close()


@pytest.mark.parametrize(
    ("env_id", "kwargs", "n", "steps"),
    [
        ("InspectSurfaceLite-v1", SURROGATE, 5, 130),
        ("InspectSurfaceLite-v1", {}, 3, 45),
        ("InspectSurface-v1", {}, 2, 25),
    ],
)
def test_batched_equals_sync_over_random_scenes_and_autoresets(env_id, kwargs, n, steps):
    """Short episodes (max_episode_steps 20) so every env autoresets several times."""
    batched, sync = _pair(env_id, n, max_episode_steps=20, **kwargs)
    try:
        _same(batched.reset(seed=11), sync.reset(seed=11), "reset")
        rng = np.random.default_rng(5)
        ended = 0
        for k in range(steps):
            a = _actions(rng, n)
            out_b, out_s = batched.step(a), sync.step(a)
            names = ("obs", "rew", "term", "trunc", "info")
            for name, x, y in zip(names, out_b, out_s, strict=True):
                _same(x, y, f"step {k} {name}")
            ended += int(np.sum(out_b[2] | out_b[3]))
        assert ended >= n  # autoreset was exercised
    finally:
        batched.close()
        sync.close()


def test_reset_mask_and_seed_list_match_sync():
    batched, sync = _pair("InspectSurfaceLite-v1", 3, **SURROGATE)
    try:
        _same(batched.reset(seed=[4, 7, 9]), sync.reset(seed=[4, 7, 9]), "reset")
        a = np.zeros((3, 6), np.float32)
        batched.step(a), sync.step(a)
        mask = np.array([False, True, False])
        _same(
            batched.reset(options={"reset_mask": mask}),
            sync.reset(options={"reset_mask": mask}),
            "masked",
        )
    finally:
        batched.close()
        sync.close()


def test_bad_actions_are_refused_per_env_before_any_physics():
    envs = InspectSurfaceVectorEnv(3, include_depth=False, **SURROGATE)
    envs.reset(seed=0)
    before = [(e.data.time, e.data.qpos.copy()) for e in envs.envs]
    a = np.zeros((3, 6), np.float32)
    a[1, 2] = np.nan
    a[2, 0] = np.inf
    with pytest.raises(BatchActionError) as err:
        envs.step(a)
    assert sorted(err.value.failures) == [1, 2]
    assert "env 1" in str(err.value) and "NaN or Inf" in str(err.value)
    for env, (t, q) in zip(envs.envs, before, strict=True):
        assert env.data.time == t and np.array_equal(env.data.qpos, q)
    assert not envs.envs[1].sim.servo.executed_twist_base.any()  # halted, as a single env
    with pytest.raises(ActionError, match=r"shape \(3, 6\)"):
        envs.step(np.zeros((2, 6)))
    with pytest.raises(BatchActionError, match="numeric"):
        envs.step(np.full((3, 6), "x"))
    obs, reward, *_ = envs.step(np.zeros((3, 6)))  # the batch goes on after a refusal
    assert reward.shape == (3,) and np.isfinite(obs["tcp_pose_base"]).all()
    envs.close()


def test_one_c_call_for_all_arms_equals_each_arm_stepped_alone():
    rng = np.random.default_rng(2)
    batch_sims = [ArmSim() for _ in range(3)]
    alone = [ArmSim() for _ in range(3)]
    batch = ArmBatch(batch_sims)
    for k in range(40):
        n = rng.integers(0, 18, 3)
        active = rng.random(3) < 0.8
        for a, b in zip(batch_sims, alone, strict=True):
            tw = np.concatenate([rng.uniform(-0.05, 0.05, 3), rng.uniform(-0.3, 0.3, 3)])
            a.servo.speed_l(tw)
            b.servo.speed_l(tw)
        batch.step(n, active)
        for i, sim in enumerate(alone):
            if active[i] and n[i]:
                sim.step(int(n[i]))
        for a, b in zip(batch_sims, alone, strict=True):
            assert np.array_equal(a.data.qpos, b.data.qpos), k
            assert np.array_equal(a.data.qvel, b.data.qvel), k
            assert np.array_equal(a.data.xpos, b.data.xpos), k
            assert a.servo._time == b.servo._time and len(a.servo._queue) == len(b.servo._queue)


def test_python_servo_fallback_steps_each_arm():
    sims = [ArmSim() for _ in range(2)]
    sims[1].servo._native = None
    batch = ArmBatch(sims)
    assert not batch.native
    ref = ArmSim()
    ref.servo._native = None
    tw = np.array([0.02, 0.0, 0.0, 0.0, 0.1, 0.0])
    sims[1].servo.speed_l(tw)
    ref.servo.speed_l(tw)
    batch.step([0, 17])
    ref.step(17)
    assert np.array_equal(sims[1].data.qpos, ref.data.qpos)
    assert sims[0].data.time == 0.0


def _sb3_lockstep(a_env, b_env, n: int, steps: int, seed: int) -> None:
    """Step two SB3 VecEnvs with the same random actions; the same results each step."""
    _same(a_env.reset(), b_env.reset(), "reset")
    rng = np.random.default_rng(seed)
    for k in range(steps):
        a = _actions(rng, n)
        a_env.step_async(a)
        b_env.step_async(a)
        (o1, r1, d1, i1), (o2, r2, d2, i2) = a_env.step_wait(), b_env.step_wait()
        _same(o1, o2, f"obs {k}")
        _same(r1, r2, f"rew {k}")
        _same(d1, d2, f"done {k}")
        for x, y in zip(i1, i2, strict=True):
            assert sorted(x) == sorted(y), k
            _same(x.get("terminal_observation", {}), y.get("terminal_observation", {}), k)
            assert x["TimeLimit.truncated"] == y["TimeLimit.truncated"]
            _same(x["error_deg"], y["error_deg"], f"info {k}")


def test_sb3_adapter_equals_dummy_vec_env():
    from stable_baselines3.common.vec_env import DummyVecEnv

    from inspect_env.training.sb3_vec_env import InspectSurfaceSB3VecEnv

    n = 3
    ours = InspectSurfaceSB3VecEnv(n, include_depth=False, max_episode_steps=15, **SURROGATE)

    def make():
        return gym.make("InspectSurfaceLite-v1", max_episode_steps=15, **SURROGATE)

    ref = DummyVecEnv([make] * n)
    try:
        ours.seed(21)
        ref.seed(21)
        _sb3_lockstep(ours, ref, n, 35, seed=1)
    finally:
        ours.close()
        ref.close()


def test_sb3_learns_on_the_adapter():
    from stable_baselines3 import PPO

    from inspect_env.training.sb3_vec_env import InspectSurfaceSB3VecEnv

    venv = InspectSurfaceSB3VecEnv(2, include_depth=False, max_episode_steps=10, **SURROGATE)
    model = PPO("MultiInputPolicy", venv, n_steps=8, batch_size=16, n_epochs=1, seed=0)
    model.learn(total_timesteps=32)
    assert model.num_timesteps >= 32
    venv.close()


# --- the batched env over processes (inspect_env.envs.vector_procs) ------------------------------
def test_split_is_even_and_in_order():
    from inspect_env.envs.vector_procs import split

    assert split(32, 2) == [(0, 16), (16, 32)]
    assert split(5, 3) == [(0, 2), (2, 4), (4, 5)]
    with pytest.raises(ValueError, match="workers"):
        split(3, 4)


def test_process_spread_env_equals_the_in_process_batch():
    """2 workers of 2 and 1 scenes against one in-process batch of 3: the same results bit for
    bit over autoresets, a masked reset and a refused action (envs named by global index)."""
    kwargs = dict(include_depth=False, max_episode_steps=12, **SURROGATE)
    procs = gym.make_vec(
        "InspectSurfaceLite-v1",
        num_envs=3,
        vectorization_mode="vector_entry_point",
        workers=2,
        **kwargs,
    )
    local = InspectSurfaceVectorEnv(3, **kwargs)
    try:
        from inspect_env.envs.vector_procs import InspectSurfaceProcVectorEnv

        assert isinstance(procs.unwrapped, InspectSurfaceProcVectorEnv)
        assert procs.unwrapped.ranges == [(0, 2), (2, 3)]
        _same(procs.reset(seed=30), local.reset(seed=30), "reset")
        rng = np.random.default_rng(8)
        for k in range(30):
            a = _actions(rng, 3)
            for name, x, y in zip("otruI", procs.step(a), local.step(a), strict=True):
                _same(x, y, f"step {k} {name}")
        mask = np.array([False, False, True])
        _same(
            procs.reset(options={"reset_mask": mask}),
            local.reset(options={"reset_mask": mask}),
            "masked",
        )
        bad = np.zeros((3, 6), np.float32)
        bad[2, 1] = np.nan
        with pytest.raises(BatchActionError) as err:
            procs.step(bad)
        assert sorted(err.value.failures) == [2]
        assert procs.unwrapped.env_attr("_step_index", [0, 2]) == [
            e._step_index for e in (local.envs[0], local.envs[2])
        ]
    finally:
        procs.close()
        local.close()


def test_sb3_adapter_with_workers_equals_in_process():
    from inspect_env.training.sb3_vec_env import InspectSurfaceSB3VecEnv

    kwargs = dict(include_depth=False, max_episode_steps=9, **SURROGATE)
    two = InspectSurfaceSB3VecEnv(4, workers=2, **kwargs)
    one = InspectSurfaceSB3VecEnv(4, **kwargs)
    try:
        two.seed(3)
        one.seed(3)
        _sb3_lockstep(two, one, 4, 20, seed=4)
        assert two.get_attr("_step_index") == one.get_attr("_step_index")
        assert two.env_is_wrapped(gym.Env) == [True] * 4
    finally:
        two.close()
        one.close()


def test_step_is_its_public_parts():
    """check_action, command, physics_substeps steps of the sim, finish_step: step() exactly."""
    from inspect_env.envs.env import InspectSurfaceEnv

    a_env = InspectSurfaceEnv(include_depth=False, **SURROGATE)
    b_env = InspectSurfaceEnv(include_depth=False, **SURROGATE)
    a_env.reset(seed=2)
    b_env.reset(seed=2)
    rng = np.random.default_rng(0)
    for k in range(20):
        act = rng.uniform(-1.2, 1.2, 6)
        out_a = a_env.step(act)
        a = b_env.check_action(act)
        b_env.command(a)
        b_env.sim.step(b_env.physics_substeps())
        out_b = b_env.finish_step(a)
        for x, y in zip(out_a, out_b, strict=True):
            _same(x, y, f"step {k}")
