"""The rest of a control step (``InspectSurfaceEnv.finish_step``) for many envs at once.

:class:`BatchedFinish` does what ``finish_step`` does for each env of a batch of image-free
envs (no fused estimator, no part): the TCP pose and twist, the ground truth at the optical
axis, the perception estimate, the observation, the info record, the termination and the
reward, with the arithmetic on ``(N, ...)`` arrays instead of one env at a time, and the same
results bit for bit (``tests/test_vector_env.py``). Perception: the surrogate
(``perception_model="surrogate"``) over the batch (``SurrogatePerception.estimate_batch``:
plane images, the depth error model and a batched 3 x 3 ``eigh``); the pipeline (the ROI ray
cast) with the depth error model over the batch and the ray cast and the estimator per env
(``sim_d405.estimate_raycast_batch``).

How it keeps the bits: every product is the same BLAS call per env (``np.matmul`` over a
stack calls the routine a single ``@`` calls, once per item, with the same strides), every
other operation is elementwise, the transcendental functions are the ones the single env
calls (numpy's where it calls numpy's, ``math``'s per element where it calls ``math``'s), and
every env's generator draws what, and in the order, its own step would.

What stays per env (a Python loop over N): the MuJoCo calls (``mj_jac``, the axis ray
``mj_ray``: each scene has its own ``MjData``, so no one ``mj_multiRay`` serves them all), the
surface's analytic normal at the hit, the generator draws, the operator's command, the
lost-view clock and the info dicts ``step_envs`` hands back (``step`` builds the batched infos
from the arrays).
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
from inspect_env.envs.rewards import IN_BAND_DEG, MISSING_ERROR_DEG, below_band_term
from inspect_env.scene.truth import axis_truths
from inspect_env.sensing.sim_d405 import Frame, estimate_raycast_batch

F = NDArray[np.float64]


def supports(envs: list[InspectSurfaceEnv]) -> bool:
    """True if :class:`BatchedFinish` can finish these envs' steps (one image-free depth
    source, the surrogate or the ROI ray cast; no fused estimator, no part, one observation
    layout)."""
    first = envs[0]
    return all(
        env.sensor.source == first.sensor.source
        and env.sensor.source in BATCHED_SOURCES
        and not env.cfg.include_depth
        and env._fusion is None
        and not env.part_kinds
        and env.obs_cfg == first.obs_cfg
        and _same_layout(env.sim.idx, first.sim.idx)
        for env in envs
    )


def _same_layout(a: Any, b: Any) -> bool:
    """Two ``RobotIndex`` with the same sites and joint addresses."""
    return (
        (a.site_flange, a.site_camera, a.site_base, a.body_tool)
        == (b.site_flange, b.site_camera, b.site_base, b.body_tool)
        and np.array_equal(a.dof_adr, b.dof_adr)
        and np.array_equal(a.qpos_adr, b.qpos_adr)
    )


BATCHED_SOURCES = ("surrogate", "raycast")  # depth sources whose perception runs batched


class BatchedFinish:
    """``finish_step`` of many image-free envs in one pass (see the module docstring).

    It reads and writes each env's step state as ``finish_step`` does (``_step_index``, the
    TCP pose and twist, the truth record, the frames, the previous action, the lost-view
    clock, the operator's command), so a change to ``InspectSurfaceEnv.finish_step`` must be
    made here too: ``tests/test_vector_batch.py`` runs both paths side by side and
    ``tests/test_vector_env.py`` compares this one with N single envs. The per-env settings
    it reads (reward weights, bounds, action scale) are fixed at the envs' construction."""

    def __init__(self, envs: list[InspectSurfaceEnv]) -> None:
        if not supports(envs):
            raise ValueError("BatchedFinish needs image-free, unfused envs of one depth source")
        self.envs = envs
        self._surrogate = envs[0].sensor.surrogate  # None for the ray-cast source
        self.slices, self._lo, self._hi = flat_layout()
        idx = envs[0].sim.idx  # the same model layout in every env (one scene builder)
        self._sites = np.array([idx.site_flange, idx.site_camera, idx.site_base])
        self._dof = idx.dof_adr
        self._qpos = idx.qpos_adr
        nv = envs[0].model.nv
        self._jac = np.zeros((len(envs), 2, 3, nv))
        self._reward_names = [f.name for f in fields(envs[0].cfg.reward)]
        self._w = np.array(
            [[getattr(env.cfg.reward, name) for name in self._reward_names] for env in envs]
        )
        self._cfg = np.array([(env.cfg.standoff_m, env.cfg.v_max_mps) for env in envs])
        self._q_lo = np.array([env._joint_margin_range[0] for env in envs])
        self._q_hi = np.array([env._joint_margin_range[1] for env in envs])
        self._box = np.array([env._workspace for env in envs])  # (N, 3, 2) [m, base]
        self._action_scale = np.array([env._action_scale for env in envs])

    def command(self, rows: list[int], actions: NDArray[np.float32]) -> None:
        """``command(actions[i])`` of each env ``i`` in ``rows``: the camera twists turned into
        base-frame speedL twists over the batch (``rotate_twist``'s products), sent per env."""
        envs = [self.envs[i] for i in rows]
        twist_cam = actions[rows].astype(float) * self._action_scale[rows]
        R = np.array([env._T_base_tcp for env in envs])[:, :3, :3]
        twist_base = _rotate_twists(twist_cam, R)
        for j, env in enumerate(envs):
            env.sim.servo.speed_l(twist_base[j])

    def finish(
        self, rows: list[int], actions: NDArray[np.float32]
    ) -> tuple[NDArray[np.float32], F, NDArray[np.bool_], FinishedInfos]:
        """``finish_step(actions[i])`` of each env ``i`` in ``rows`` (their physics has run):
        the flat observation rows ``(len(rows), D)`` float32 (the layout of
        :func:`inspect_env.envs.observation.flat_layout`), rewards, terminations and the
        infos (:class:`FinishedInfos`), in the order of ``rows``."""
        envs = [self.envs[i] for i in rows]
        m = len(rows)
        a = actions[rows]
        datas = [env.data for env in envs]
        sel = self._sites
        xmat = np.array([d.site_xmat[sel] for d in datas])  # flange, camera, base
        sites = np.zeros((m, 2, 4, 4))  # site_T_world of the flange and the true camera
        sites[:, :, :3, :3] = xmat[:, :2].reshape(m, 2, 3, 3)
        sites[:, :, :3, 3] = [d.site_xpos[sel[:2]] for d in datas]
        sites[:, :, 3, 3] = 1.0
        R_wb = xmat[:, 2].reshape(m, 3, 3)
        dof = self._dof
        qd = np.array([d.qvel[dof] for d in datas])
        T_ft = np.array([env.sim.servo.T_flange_tcp for env in envs])
        T_bw = np.array([env.sim.T_base_world for env in envs])
        for env in envs:
            env._step_index += 1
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
        if self._surrogate is None:  # the ROI ray cast and the full estimator
            estimates = estimate_raycast_batch(sensors, datas)
        else:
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
        # info, termination, reward (reward_terms, weighted_sum), as arrays over the batch.
        twist_cam = _rotate_twists(twist_base, T_base_tcp[:, :3, :3].transpose(0, 2, 1))
        speed = np.sqrt(_dots(twist_base[:, :3], twist_base[:, :3]))
        op = np.array([env._operator_cmd for env in envs])
        dxy = twist_cam[:, :2] - op[:, :2]
        standoff = np.where(in_view, distance, np.nan)
        collision = np.array([env._contact_with_surface() for env in envs])
        terminated, reasons = self._termination(rows, envs, collision, estimates, T_base_tcp)
        cfg = self._cfg[rows]  # standoff_m, v_max_mps
        finite = np.isfinite(error_deg)
        over = speed - cfg[:, 1]
        terms = {
            "alignment_deg": np.where(finite, error_deg, MISSING_ERROR_DEG),
            "in_band": np.where(finite & (error_deg <= IN_BAND_DEG), 1.0, 0.0),
            "terminated": np.where(terminated, 1.0, 0.0),
            "action_effort": _dots(a, a).astype(float),
            "speed_violation": np.where(over > 0.0, over, 0.0),  # max(0.0, over)
            "standoff": np.where(np.isfinite(standoff), np.abs(standoff - cfg[:, 0]), cfg[:, 0]),
            "operator_tracking": np.sqrt(_dots(dxy, dxy))
            + np.abs(twist_cam[:, 5] - op[:, 5]) * cfg[:, 0],
        }
        weights = self._w[rows]
        k_below = self._reward_names.index("below_band")
        if np.any(weights[:, k_below] != 0.0):  # an option: in the info only when weighted
            terms["below_band"] = below_band_term(error_deg)
        total: Any = 0
        for k, name in enumerate(self._reward_names):  # rewards.weighted_sum: a term left
            total = total + weights[:, k] * terms.get(name, 0.0)  # out counts 0
        rewards = np.asarray(total, dtype=float)
        info = {
            "twist_cam": twist_cam,
            "error_deg": error_deg,
            "n_true_cam": n_cam,
            "in_view": in_view,
            "standoff_m": standoff,
            "surface_kind": [env.episode.surface.kind for env in envs],
            "surface_params": [dict(env.episode.surface.params) for env in envs],
            "t_s": np.array([env.data.time for env in envs]),
            "camera_speed_mps": speed,
            "camera_angular_speed_radps": np.sqrt(_dots(twist_base[:, 3:], twist_base[:, 3:])),
            "perception_valid": np.array([bool(est.valid) for est in delivered]),
            "collision": collision,
            "T_base_cam_true": _poses(T_base_cam),
            "reward_terms": terms,
            "termination_reason": reasons,
        }
        for env in envs:
            env._operator_cmd = env.operator.command(env.cfg.ctrl_dt_s)
        return obs, rewards, terminated, FinishedInfos(info, m)

    def _termination(
        self,
        rows: list[int],
        envs: list[InspectSurfaceEnv],
        collision: NDArray[np.bool_],
        estimates: list[Any],
        T_base_tcp: F,
    ) -> tuple[NDArray[np.bool_], list[str]]:
        """``InspectSurfaceEnv._termination`` of each env (its lost-view clock included)."""
        q = np.array([env.data.qpos[self._qpos] for env in envs])
        joint = ((q <= self._q_lo[rows]) | (q >= self._q_hi[rows])).any(axis=1)
        p, box = T_base_tcp[:, :3, 3], self._box[rows]
        outside = ((p < box[:, :, 0]) | (p > box[:, :, 1])).any(axis=1)
        done = np.zeros(len(envs), dtype=bool)
        reasons = []
        for j, env in enumerate(envs):
            reason = ""
            if collision[j]:
                reason = "collision"
            else:
                cfg = env.cfg
                env._lost_s = 0.0 if estimates[j].valid else env._lost_s + cfg.ctrl_dt_s
                if cfg.terminate_on_lost_view and env._lost_s > cfg.lost_view_timeout_s:
                    reason = "surface lost from view"
                elif joint[j]:
                    reason = "joint limit"
                elif outside[j]:
                    reason = "workspace exit"
            done[j] = bool(reason)
            reasons.append(reason)
        return done, reasons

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
        valid = np.array([bool(est.valid) for est in estimates])
        normal = np.array([est.normal for est in estimates])
        flat[:, sl["normal_cam"]] = normal
        flat[:, sl["pivot_cam"]] = [est.point for est in estimates]
        flat[:, sl["perception_valid"]] = np.where(valid, 1.0, 0.0)[:, None]
        flat[:, sl["perception_quality"]] = [
            (est.inlier_ratio, 1e3 * est.rms_m, est.n_points / 1000.0) for est in estimates
        ]
        flat[:, sl["error_cam"]] = 0.0
        if valid.any():
            flat[valid, sl["error_cam"]] = _alignment_errors(normal[valid])
        flat[:, sl["tcp_pose_base"]] = _poses(T_base_tcp)
        flat[:, sl["tcp_twist_base"]] = twist_base
        flat[:, sl["operator_cmd"]] = [env._operator_cmd for env in envs]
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


def _poses(T: F) -> F:
    """``frames.T_to_pose`` of each transform ``(N, 4, 4)``: ``(N, 6)``."""
    return np.concatenate([T[:, :3, 3], _rotvecs(T[:, :3, :3])], axis=1)


def _rotvecs(R: F) -> F:
    """``frames.matrix_to_rotvec`` of each matrix ``(N, 3, 3)``, the same arithmetic (the
    elementwise parts over the batch, ``math.acos`` / ``math.sin`` per matrix as there; the
    rare angle within 1e-4 rad of pi by the single function)."""
    cos_t = np.minimum(np.maximum((R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2] - 1.0) / 2.0, -1.0), 1.0)
    theta = np.array([math.acos(c) for c in cos_t.tolist()])
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], 1)
    sin = np.array([math.sin(t) for t in theta.tolist()])
    with np.errstate(divide="ignore", invalid="ignore"):  # theta = 0: replaced below
        out = (theta / (2.0 * sin))[:, None] * w
    small = theta < 1e-6
    out[small] = 0.5 * w[small]
    for i in np.flatnonzero(~small & ~(math.pi - theta > 1e-4)).tolist():
        out[i] = matrix_to_rotvec(R[i])
    return out


def _alignment_errors(n_cam: F) -> F:
    """``frames.alignment_error`` of each normal ``(N, 3)``, the same arithmetic
    (``math.atan2`` per normal, as there)."""
    t = -(n_cam / np.sqrt(_dots(n_cam, n_cam))[:, None])  # target = -n
    tx, ty, tz = t[:, 0], t[:, 1], t[:, 2]
    s = np.sqrt(ty * ty + tx * tx)
    c = np.minimum(np.maximum(tz, -1.0), 1.0)
    angle = np.array([math.atan2(a, b) for a, b in zip(s.tolist(), c.tolist(), strict=True)])
    with np.errstate(divide="ignore", invalid="ignore"):  # s = 0: replaced below
        out = np.stack([0.0 * tz - ty, tx - 0.0 * tz, 0.0 * ty - 0.0 * tx], 1) / s[:, None]
        out *= angle[:, None]
    for i in np.flatnonzero(s < 1e-12).tolist():  # aligned or reversed: the single's choice
        out[i] = alignment_error(n_cam[i])
    return out


class FinishedInfos:
    """The infos of a batch of finished steps as arrays over the batch: one dict per env
    (:meth:`per_env`, what ``finish_step`` returns) or batched as ``VectorEnv`` batches
    them (:meth:`batched`, what ``batch_infos`` makes of :meth:`per_env`), built from the
    arrays without the per-env dicts."""

    _PER_ENV_LISTS = ("surface_kind", "surface_params", "termination_reason")

    def __init__(self, info: dict[str, Any], n: int) -> None:
        self.info, self.n = info, n

    def per_env(self) -> list[dict[str, Any]]:
        """One info dict per env, the types ``finish_step`` gives (Python floats and bools,
        arrays for the vectors)."""
        cols: dict[str, list[Any]] = {}
        for key, value in self.info.items():
            if key == "reward_terms":
                continue
            if key in self._PER_ENV_LISTS:
                cols[key] = value
            elif value.ndim == 1:
                cols[key] = value.tolist()
            else:
                cols[key] = list(value)
        terms = {name: v.tolist() for name, v in self.info["reward_terms"].items()}
        out = []
        for j in range(self.n):
            row = {key: col[j] for key, col in cols.items()}
            row["reward_terms"] = {name: v[j] for name, v in terms.items()}
            row["termination_reason"] = row.pop("termination_reason")  # last, as finish_step
            out.append(row)
        return out

    def batched(self) -> dict[str, Any]:
        """``batch_infos(enumerate(self.per_env()), n)`` for a batch of every env."""
        from inspect_env.envs.vector import batch_infos

        ones = np.ones(self.n, dtype=np.bool_)
        out: dict[str, Any] = {}
        for key, value in self.info.items():
            if key == "surface_params":
                out[key] = batch_infos(list(enumerate(value)), self.n)
            elif key == "reward_terms":
                terms: dict[str, Any] = {}
                for name, v in value.items():
                    terms[name], terms[f"_{name}"] = v, ones.copy()
                out[key] = terms
            elif key in self._PER_ENV_LISTS:
                array = np.empty(self.n, dtype=object)
                array[:] = value
                out[key] = array
            else:
                out[key] = value
            out[f"_{key}"] = ones.copy()
        return out
