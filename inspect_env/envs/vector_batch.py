"""The rest of a control step (``InspectSurfaceEnv.finish_step``) for many envs at once.

:class:`SurrogateFinish` does what ``finish_step`` does for each env of a batch whose
perception is the surrogate (``perception_model="surrogate"``, image-free, no fusion, no
part): the TCP pose and twist, the ground truth at the optical axis, the surrogate estimate,
the observation, the info record, the termination and the reward, with the arithmetic on
``(N, ...)`` arrays instead of one env at a time, and the same results bit for bit
(``tests/test_vector_env.py``). How it keeps the bits: every product is the same BLAS call per
env (``np.matmul`` over a stack calls the routine a single ``@`` calls, once per item, with the
same strides), every other operation is elementwise, the transcendental functions are the
ones the single env calls (numpy's where it calls numpy's, ``math``'s per env where it calls
``math``'s), and every env's generator draws what, and in the order, its own step would.

What stays per env (a Python loop over N): the MuJoCo calls (``mj_jac``, the axis ray
``mj_ray``), the surface's analytic normal at the hit, the generator draws, the rotation
vectors of the poses (scalar ``math``), the operator's command, the termination checks and the
info dicts the API hands back.
"""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from inspect_env.core.frames import alignment_error, matrix_to_rotvec
from inspect_env.envs.env import InspectSurfaceEnv
from inspect_env.envs.observation import flat_layout
from inspect_env.envs.rewards import IN_BAND_DEG, MISSING_ERROR_DEG
from inspect_env.scene.truth import axis_truths
from inspect_env.sensing.sim_d405 import Frame

F = NDArray[np.float64]
_POSE_ROWS = (0, 1)  # in the site stack: the flange (for the TCP), the true camera


def supports(envs: list[InspectSurfaceEnv]) -> bool:
    """True if :class:`SurrogateFinish` can finish these envs' steps (the surrogate source, no
    depth image, no fused estimator, no part, one observation layout)."""
    first = envs[0]
    return all(
        env.sensor.source == "surrogate"
        and env.sensor.surrogate is not None
        and not env.cfg.include_depth
        and env._fusion is None
        and not env.part_kinds
        and env.obs_cfg == first.obs_cfg
        for env in envs
    )


class SurrogateFinish:
    """``finish_step`` of many surrogate envs in one pass (see the module docstring)."""

    def __init__(self, envs: list[InspectSurfaceEnv]) -> None:
        if not supports(envs):
            raise ValueError("SurrogateFinish needs surrogate, image-free, unfused envs")
        self.envs = envs
        self._surrogate = envs[0].sensor.surrogate
        self.slices, self._lo, self._hi = flat_layout()
        nv = envs[0].model.nv
        self._jac = np.zeros((len(envs), 2, 3, nv))
        self._weights = [
            [(f.name, getattr(env.cfg.reward, f.name)) for f in fields(env.cfg.reward)]
            for env in envs
        ]

    def finish(
        self, rows: list[int], actions: NDArray[np.float32]
    ) -> tuple[NDArray[np.float32], F, NDArray[np.bool_], list[dict[str, Any]]]:
        """``finish_step(actions[i])`` of each env ``i`` in ``rows`` (their physics has run):
        the flat observation rows ``(len(rows), D)`` float32 (the layout of
        :func:`inspect_env.envs.observation.flat_layout`), rewards, terminations and the
        info dicts, in the order of ``rows``."""
        envs = [self.envs[i] for i in rows]
        m = len(rows)
        a = actions[rows]
        sites = np.zeros((m, 2, 4, 4))
        sites[:, :, 3, 3] = 1.0
        R_wb = np.empty((m, 3, 3))
        T_ft = np.empty((m, 4, 4))
        T_bw = np.empty((m, 4, 4))
        qd = np.empty((m, 6))
        for j, env in enumerate(envs):
            d, idx = env.data, env.sim.idx
            env._step_index += 1
            for k, site in zip(_POSE_ROWS, (idx.site_flange, idx.site_camera), strict=True):
                sites[j, k, :3, :3] = d.site_xmat[site].reshape(3, 3)
                sites[j, k, :3, 3] = d.site_xpos[site]
            R_wb[j] = d.site_xmat[idx.site_base].reshape(3, 3)
            qd[j] = d.qvel[idx.dof_adr]
            T_ft[j] = env.sim.servo.T_flange_tcp
            T_bw[j] = env.sim.T_base_world
        T_world_tcp = np.matmul(sites[:, 0], T_ft)
        T_base_tcp = np.matmul(T_bw, T_world_tcp)
        T_base_cam = np.matmul(T_bw, sites[:, 1])
        # The TCP twist from the joint speeds (ArmSim._twist_at), the Jacobians per env.
        jac = self._jac[:m]
        for j, env in enumerate(envs):
            mujoco.mj_jac(
                env.model, env.data, jac[j, 0], jac[j, 1], T_world_tcp[j, :3, 3],
                env.sim.idx.body_tool,
            )  # fmt: skip
        dof = envs[0].sim.idx.dof_adr
        R_bw_T = R_wb.transpose(0, 2, 1)
        J = np.empty((m, 6, 6))
        J[:, :3] = np.matmul(R_bw_T, jac[:, 0][:, :, dof])
        J[:, 3:] = np.matmul(R_bw_T, jac[:, 1][:, :, dof])
        twist_base = np.matmul(J, qd[:, :, None])[:, :, 0]
        # Ground truth at the optical axis (one mj_ray per env) and what is read from it.
        truths = axis_truths(
            [env.model for env in envs],
            [env.data for env in envs],
            sites[:, 1],
            [env.scene for env in envs],
            [env.episode.surface for env in envs],
            [env._surface_geoms for env in envs],
        )
        for j, env in enumerate(envs):
            env._T_base_tcp, env._twist_base = T_base_tcp[j], twist_base[j]
            env._truth_now = truths[j]
        in_view = np.array([t.n_world is not None for t in truths])
        distance = np.array([t.distance_m for t in truths])
        n_world = np.full((m, 3), np.nan)
        for j in np.flatnonzero(in_view).tolist():
            n_world[j] = truths[j].n_world
        R_wc = sites[:, 1, :3, :3]
        n_cam = np.matmul(R_wc.transpose(0, 2, 1), n_world[:, :, None])[:, :, 0]
        n_cam[~in_view] = np.nan
        error_deg = _angle_deg(R_wc[:, :, 2], -n_world)
        error_deg[~in_view] = np.nan
        # Perception: the surrogate over the batch; each env keeps its frames as before.
        sensors = [env.sensor for env in envs]
        estimates = self._surrogate.estimate_batch(
            distance,
            n_cam,
            in_view,
            [s.surrogate.noise_for_grid(s.noise) for s in sensors],  # type: ignore[union-attr]
            [s.rng for s in sensors],
            [s.episode_error for s in sensors],
        )
        delivered = []
        for j, env in enumerate(envs):
            env._frames.append(Frame(estimates[j], None, T_base_tcp[j], env.sim.time_s))
            env._prev_action = a[j].astype(float)
            delivered.append(env._frames[0].estimate)
        obs = self._observations(envs, delivered, T_base_tcp, twist_base, a)
        # info, termination, reward.
        twist_cam = _rotate_twists(twist_base, T_base_tcp[:, :3, :3].transpose(0, 2, 1))
        speed = np.sqrt(_dots(twist_base[:, :3], twist_base[:, :3]))
        angular = np.sqrt(_dots(twist_base[:, 3:], twist_base[:, 3:]))
        op = np.array([env._operator_cmd for env in envs])
        dxy = twist_cam[:, :2] - op[:, :2]
        lateral = np.sqrt(_dots(dxy, dxy))
        roll_diff = twist_cam[:, 5] - op[:, 5]
        effort = _dots(a, a)
        standoff = np.where(in_view, distance, np.nan)
        rewards = np.zeros(m)
        terminated = np.zeros(m, dtype=bool)
        infos = []
        err_l, standoff_l = error_deg.tolist(), standoff.tolist()
        speed_l, angular_l = speed.tolist(), angular.tolist()
        lateral_l, roll_l, effort_l = lateral.tolist(), roll_diff.tolist(), effort.tolist()
        for j, env in enumerate(envs):
            info = {
                "twist_cam": twist_cam[j],
                "error_deg": err_l[j],
                "n_true_cam": n_cam[j],
                "in_view": bool(in_view[j]),
                "standoff_m": standoff_l[j],
                "surface_kind": env.episode.surface.kind,
                "surface_params": dict(env.episode.surface.params),
                "t_s": env.sim.time_s,
                "camera_speed_mps": speed_l[j],
                "camera_angular_speed_radps": angular_l[j],
                "perception_valid": bool(delivered[j].valid),
                "collision": env._contact_with_surface(),
                "T_base_cam_true": _pose(T_base_cam[j]),
            }
            done, reason = env._termination(info)
            cfg = env.cfg
            err, stand = err_l[j], standoff_l[j]
            finite = math.isfinite(err)
            terms = {
                "alignment_deg": err if finite else MISSING_ERROR_DEG,
                "in_band": 1.0 if finite and err <= IN_BAND_DEG else 0.0,
                "terminated": 1.0 if done else 0.0,
                "action_effort": effort_l[j],
                "speed_violation": max(0.0, speed_l[j] - cfg.v_max_mps),
                "standoff": abs(stand - cfg.standoff_m) if math.isfinite(stand) else cfg.standoff_m,
                "operator_tracking": lateral_l[j] + abs(roll_l[j]) * cfg.standoff_m,
            }
            rewards[j] = float(sum(w * terms[name] for name, w in self._weights[rows[j]]))
            terminated[j] = done
            info["reward_terms"] = terms
            env._operator_cmd = env.operator.command(cfg.ctrl_dt_s)
            info["termination_reason"] = reason
            infos.append(info)
        return obs, rewards, terminated, infos

    def _observations(
        self,
        envs: list[InspectSurfaceEnv],
        estimates: list[Any],
        T_base_tcp: F,
        twist_base: F,
        a: NDArray[np.float32],
    ) -> NDArray[np.float32]:
        """``build_observation`` of each env, as flat float32 rows (``flat_layout``)."""
        m = len(envs)
        sl = self.slices
        flat = np.empty((m, self._lo.size))
        for j, (env, est) in enumerate(zip(envs, estimates, strict=True)):
            valid = bool(est.valid)
            row = flat[j]
            row[sl["normal_cam"]] = est.normal
            row[sl["pivot_cam"]] = est.point
            row[sl["perception_valid"]] = 1.0 if valid else 0.0
            row[sl["perception_quality"]] = (
                est.inlier_ratio, 1e3 * est.rms_m, est.n_points / 1000.0,
            )  # fmt: skip
            row[sl["error_cam"]] = alignment_error(est.normal) if valid else 0.0
            row[sl["tcp_pose_base"]] = _pose(T_base_tcp[j])
            row[sl["operator_cmd"]] = env._operator_cmd
        flat[:, sl["tcp_twist_base"]] = twist_base
        flat[:, sl["prev_action"]] = a
        flat[np.isnan(flat)] = 0.0
        return np.minimum(np.maximum(flat, self._lo), self._hi).astype(np.float32)


def _dots(a: F, b: F) -> F:
    """Row-wise ``a[i] @ b[i]`` (the BLAS dot a single env's ``@`` / ``norm`` calls)."""
    return np.matmul(a[:, None, :], b[:, :, None])[:, 0, 0]


def _angle_deg(u: F, v: F) -> F:
    """``frames.angle_between_deg`` row by row."""
    cross = np.stack(
        [
            u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1],
            u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2],
            u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0],
        ],
        axis=1,
    )
    return np.degrees(np.arctan2(np.sqrt(_dots(cross, cross)), _dots(u, v)))


def _rotate_twists(twists: F, R: F) -> F:
    """``frames.rotate_twist`` row by row (``R`` (N, 3, 3) the new axes from the old)."""
    out = np.empty_like(twists)
    out[:, :3] = np.matmul(R, twists[:, :3, None])[:, :, 0]
    out[:, 3:] = np.matmul(R, twists[:, 3:, None])[:, :, 0]
    return out


def _pose(T: F) -> F:
    """``frames.T_to_pose`` of one transform."""
    return np.concatenate([T[:3, 3], matrix_to_rotvec(T[:3, :3])])
