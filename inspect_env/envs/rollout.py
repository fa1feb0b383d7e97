"""One episode of a policy in the env, recorded as the harness's trace.

Used by the evaluation harness and by training's periodic evaluation, so both judge a policy
by the same rows (``inspect_env.envs.metrics.EpisodeTrace``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from inspect_env.core.frames import invert_T, matrix_to_quat, pose_to_T, rotvec_to_matrix
from inspect_env.envs import metrics as M


class _NoTorque:
    last_output = None


def _T_world_base(env: Any) -> NDArray[np.float64] | None:
    """The env's (fixed) base pose in the world, if it is a simulated one."""
    sim = getattr(getattr(env, "unwrapped", env), "sim", None)
    T = getattr(sim, "T_base_world", None)
    return None if T is None else invert_T(np.asarray(T, dtype=float))


def _pose_world(info: dict[str, Any], T_world_base: NDArray[np.float64] | None) -> list[float]:
    """The true camera pose in the world: p [m] and q (w, x, y, z); NaN off the sim."""
    if T_world_base is None:
        return [math.nan] * 7
    T = T_world_base @ pose_to_T(np.asarray(info["T_base_cam_true"], dtype=float))
    return [*T[:3, 3], *matrix_to_quat(T[:3, :3])]


def _row(
    info: dict[str, Any], policy: Any, obs: dict[str, Any], T_world_base: Any = None
) -> list[float]:
    out = getattr(policy, "last_output", None)
    tau, sat = (out.torque_norm_nm, float(out.saturated)) if out is not None else (math.nan, 0.0)
    R_base_cam = rotvec_to_matrix(np.asarray(info["T_base_cam_true"])[3:6])
    n_base = R_base_cam @ np.asarray(info["n_true_cam"], dtype=float)
    t_s = round(float(info["t_s"]), 9)  # the sim clock sums 2 ms steps: drop the float dust
    return [
        t_s,
        info["error_deg"],
        tau,
        sat,
        info["camera_speed_mps"],
        info["camera_angular_speed_radps"],
        float(info["perception_valid"]),
        *R_base_cam[:, 2],
        *n_base,
        info["standoff_m"],
        *np.asarray(info["twist_cam"], dtype=float),
        *np.asarray(obs["operator_cmd"], dtype=float),
        *_pose_world(info, T_world_base),
    ]


def rollout(
    env: Any, policy: Any, seed: int, n_steps: int
) -> tuple[M.EpisodeTrace, dict[str, Any]]:
    """One episode of at most ``n_steps`` control steps: its trace and the reset info. Row k is
    the state at ``t_k`` and the command issued then; a terminal state is the last row."""
    obs, info = env.reset(seed=seed)
    first_info = info
    T_wb = _T_world_base(env)
    policy.reset()
    rows, reason = [], ""
    for _ in range(n_steps):
        action = policy.act(obs)
        rows.append(_row(info, policy, obs, T_wb))
        obs, _, terminated, _, info = env.step(action)
        if terminated:
            reason = info["termination_reason"] or "terminated"
            rows.append(_row(info, _NoTorque(), obs, T_wb))
            break
    a = np.asarray(rows, dtype=float)
    trace = M.EpisodeTrace(
        t_s=a[:, 0],
        error_deg=a[:, 1],
        torque_nm=a[:, 2],
        saturated=a[:, 3] > 0.5,
        linear_speed_mps=a[:, 4],
        angular_speed_radps=a[:, 5],
        perception_valid=a[:, 6] > 0.5,
        error_base=M.error_vector_base(a[:, 7:10], a[:, 10:13]),
        termination_reason=reason,
        standoff_m=a[:, 13],
        twist_cam=a[:, 14:20],
        operator_cmd=a[:, 20:26],
        pose_world_cam=a[:, 26:33],
    )
    return trace, first_info
