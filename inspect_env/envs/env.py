"""``InspectSurfaceEnv``: a UR5e with an eye-in-hand D405 over randomised surfaces.

Action: ``Box(-1, 1, (6,), float32)``, a camera-frame twist ``(v, w)`` about the camera optical
origin: ``v = a[:3] * ACTION_LINEAR_SCALE_MPS`` (0.25 m/s),
``w = a[3:] * ACTION_ANGULAR_SCALE_RADPS``
(1.0 rad/s). The env turns it into a base-frame speedL twist with the TCP pose and the servo
executes it at the 2 ms physics step (acceleration ``servo_acceleration``).

Observation: see :mod:`inspect_env.envs.observation` (one builder, shared with the real arm).

Timing: the D405 frame clock (``ctrl_hz`` = 30/60/90) and the UR's 2 ms servo clock are not
commensurate (1/30 s = 16.67 steps), as on the real system, so each control step runs the
physics steps up to the next frame time (17, 17, 16, ...): the mean control period is exactly
``1 / ctrl_hz`` and no step drifts more than one servo period. Rendering happens once per
control step, never per physics step; the estimate in an observation is
``perception_latency_frames``
frames old (1 by default).

``info`` carries ground truth: ``error_deg`` (true angle between the optical axis and -n at the
optical-axis hit point; NaN if the axis misses the surface), ``n_true_cam``, ``surface_kind``,
``surface_params``, ``reward_terms``, speeds, the termination reason.

A part (option ``part=FILE``, a mesh; ``docs/parts.md``) replaces the analytic kinds: its start
is drawn by ``scene.part_start`` (the reset's info adds ``part``, ``T_world_part`` and
``start_rejections``) and the arm-part contact is a clearance test against its triangles
(``scene.part_contact``), not MuJoCo's convex hull.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from numpy.typing import NDArray

from inspect_env.core import constants as C
from inspect_env.core.errors import ActionError, ConfigError, ModelError
from inspect_env.core.frames import (
    R_OPT_MJCAM,
    T_to_pose,
    matrix_to_quat,
    quat_to_matrix,
    rotate_twist,
    rotvec_to_matrix,
)
from inspect_env.core.intrinsics import Intrinsics
from inspect_env.core.vectors import finite_vector
from inspect_env.envs.config import EnvConfig, make_config
from inspect_env.envs.observation import ObservationConfig, build_observation, observation_space
from inspect_env.envs.rewards import reward_terms, weighted_sum
from inspect_env.perception.fusion import NormalFusion
from inspect_env.robot.ik import solve_ik
from inspect_env.robot.model import point_jacobian_base, site_T_world
from inspect_env.robot.servo import ServoConfig
from inspect_env.robot.sim import ArmSim
from inspect_env.scene.builder import SceneIndex, apply_surface, build_model, place_surface
from inspect_env.scene.episode import Episode, sample_episode
from inspect_env.scene.operators import Operator
from inspect_env.scene.part import load_part
from inspect_env.scene.part_contact import ArmClearance
from inspect_env.scene.part_start import PartStartSampler, Rejection, aligned_pose, describe
from inspect_env.scene.part_surface import PartKind, register_part
from inspect_env.scene.surfaces import height_field
from inspect_env.scene.truth import AxisTruth, axis_truth
from inspect_env.sensing.sim_d405 import Frame, SimD405

MAX_RESET_TRIES = 30
MAX_PART_DRAWS = 4000  # start draws on a part before the reset gives up (most are cheap)


def _load_parts(cfg: EnvConfig) -> list[PartKind]:
    """The config's part files, loaded and registered as surface kinds (duplicates once)."""
    kinds: dict[str, PartKind] = {}
    for path in cfg.part:
        part = load_part(path, cfg.part_units, cfg.part_scale, cfg.part_normals)
        kind = register_part(part)
        kinds.setdefault(kind.name, kind)
    return list(kinds.values())


def _config(
    preset: str, include_depth: bool, config: EnvConfig | None, options: dict[str, Any]
) -> EnvConfig:
    """The env's config: ``config`` as given, or ``preset`` with ``options`` on top; both at
    once is refused (an option would be dropped silently)."""
    if config is None:
        return make_config(preset, include_depth=include_depth, **options)
    if not isinstance(config, EnvConfig):
        raise ConfigError(f"config must be an EnvConfig, got {type(config).__name__}")
    if options:
        raise ConfigError(
            f"config= was given together with options {sorted(options)}: put them into the "
            "config (dataclasses.replace(config, ...)) or pass options without config="
        )
    if config.include_depth != include_depth:
        raise ConfigError(
            f"config.include_depth={config.include_depth} disagrees with this env id's "
            f"include_depth={include_depth} (InspectSurface-v1 has the depth image, "
            "InspectSurfaceLite-v1 has not)"
        )
    return config


def _load_calibration(path: str | None) -> Any:
    """The ``calibration`` file as the env uses it (``inspect_env.envs.calibration_file``), or
    None."""
    if path is None:
        return None
    from inspect_env.envs.calibration_file import load_calibration

    return load_calibration(path)


def _calibrated(episode: Episode, calibration: Any) -> Episode:
    """``episode`` with the calibration's servo values and depth terms (the draws are kept, so
    the rest of the episode is the one its seed gives)."""
    if calibration is None:
        return episode
    servo = calibration.servo_overrides
    return replace(
        episode,
        noise=calibration.noise(episode.noise),
        servo_latency_s=servo.get("latency_s", episode.servo_latency_s),
        servo_gain=servo.get("velocity_gain", episode.servo_gain),
    )


def _calibrated_lag(calibration: Any) -> dict[str, float]:
    tau = None if calibration is None else calibration.servo_overrides.get("time_constant_s")
    return {} if tau is None else {"time_constant_s": tau}


class InspectSurfaceEnv(gym.Env):
    """Gymnasium env of surface alignment; see the module docstring for spaces and timing.

    Registered as ``InspectSurface-v1`` (depth image in the observation) and
    ``InspectSurfaceLite-v1`` (without); :mod:`inspect_env.envs.registration`.

    Version History:

    - v1: the reward of issue 14 (``RewardWeights()``): +1 a step within the 1 deg band
      (``in_band``), -100 on the step that terminates (``terminated``), -0.02 per degree of
      error (was -0.1), operator tracking -1 (was -10). Observations, actions, dynamics,
      termination and ``info`` but the reward are those of v0 (``scripts/dev/behaviour_hash.py
      --no-reward`` prints the same hashes for both). The shipped RL policies are trained on it.
    - v0: first release. Still registered, with its reward
      (:data:`inspect_env.envs.rewards.REWARD_WEIGHTS_V0`: every step negative, ending an
      episode free); ``info["reward_terms"]`` carries v1's terms, weighted 0 where v0 had none.
    """

    metadata = {"render_modes": ["rgb_array", "depth_array"], "render_fps": 30}

    def __init__(
        self,
        preset: str = "randomised",
        include_depth: bool = True,
        render_mode: str | None = None,
        config: EnvConfig | None = None,
        **options: Any,
    ) -> None:
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None")
        self.cfg = _config(preset, include_depth, config, options)
        self.calibration = _load_calibration(self.cfg.calibration)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": self.cfg.ctrl_hz}
        self.intrinsics = Intrinsics.d405(*self.cfg.resolution)
        self.perception_cfg = self.cfg.perception
        self.part_kinds = _load_parts(self.cfg)
        self.model = build_model(self.intrinsics, parts=self.part_kinds)
        self.model.opt.timestep = self.cfg.sim_dt_s
        self.sim = ArmSim(model=self.model)
        self.data = self.sim.data
        self.scene = SceneIndex.of(self.model)
        self._cam_site_nominal = (
            self.model.site_pos[self.sim.idx.site_camera].copy(),
            self.model.site_quat[self.sim.idx.site_camera].copy(),
        )
        self._cam_pos_nominal = self.model.cam_pos[self.sim.idx.camera_id].copy()
        self.obs_cfg = ObservationConfig(include_depth=self.cfg.include_depth)
        self.observation_space = observation_space(self.obs_cfg)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
        self.sensor = SimD405(
            self.model,
            self.intrinsics,
            self.perception_cfg,
            self.cfg.depth_source_resolved,
            self.sim.idx.site_camera,
            keep_depth=self.cfg.include_depth,
            raycast_method=self.cfg.raycast_method,
            obs_pixels=self._obs_pixels(),
        )
        self._truth_now: AxisTruth | None = None
        self._rgb: Any = None
        self.operator = Operator(self.cfg.operator)
        self._fusion = NormalFusion() if self.cfg.estimator == "fused" else None
        self._step_index = 0
        self._surface_geoms = frozenset(self.scene.geoms.values())
        self._surface_geom_ids = np.array(sorted(self._surface_geoms))
        jnt = [self.model.dof_jntid[a] for a in self.sim.idx.dof_adr]
        lo, hi = self.model.jnt_range[jnt].T
        self._joint_margin_range = (lo + 1e-3, hi - 1e-3)  # termination band
        self.task = self.cfg.task
        self._action_scale = self.task.action_scale
        self._workspace = np.asarray(self.task.workspace_m, dtype=float)
        self._active_part: PartKind | None = None  # the part of this episode, if any
        self._part_by_name = {k.name: k for k in self.part_kinds}
        self._part_sampler: PartStartSampler | None = None
        self._clearance: ArmClearance | None = None
        if self.part_kinds:
            self._part_sampler = PartStartSampler(
                self.part_kinds, self.cfg, self.intrinsics, self.perception_cfg,
                self.sim.T_base_world,
            )  # fmt: skip
            self._clearance = ArmClearance(self.model, self.scene.mocap_id)
            body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, C.SURFACE_BODY)
            self.sensor.cast_mesh_apart(self._part_hits, body)

    def _obs_pixels(self) -> tuple[NDArray, NDArray] | None:
        """The full-frame pixels the depth observation samples (``encode_depth``'s), when the
        observation is ray-cast (``depth_obs_source="raycast"``)."""
        if not (self.cfg.include_depth and self.cfg.depth_obs_source == "raycast"):
            return None
        h, w = self.obs_cfg.depth_shape
        H, W = self.intrinsics.height, self.intrinsics.width
        return (np.arange(w) * W) // w, (np.arange(h) * H) // h

    # --- episode -----------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options:
            raise ValueError(f"reset options are not supported, got {sorted(options)}")
        rejections: Counter = Counter()
        if self._part_sampler is not None:
            episode = self._part_episode(rejections)
        else:
            for _ in range(MAX_RESET_TRIES):
                episode = _calibrated(sample_episode(self.cfg, self.np_random), self.calibration)
                if self._start(episode):
                    break
            else:
                raise ModelError(
                    f"no reachable start pose in {MAX_RESET_TRIES} draws; "
                    "narrow initial_error_deg / plane_tilt_deg"
                )
        self.episode = episode
        self.sensor.reset(episode.noise, self.np_random)
        self.sensor.set_height_field(height_field(episode.surface))
        self.operator.reset(self.np_random)
        self._prev_action = np.zeros(6)
        self._step_index = 0
        self._lost_s = 0.0
        self._operator_saw = True  # the operator's view of the perception (part scan)
        if self._fusion is not None:
            self._fusion.reset()
        self._read_arm()
        self._operator_cmd = self._operator_command()
        first = self._perceive()
        n = self.cfg.perception_latency_frames + 1
        self._frames: deque[Frame] = deque([first] * n, maxlen=n)
        info = self._info()
        info["initial_error_deg"] = episode.initial_error_deg
        if self._active_part is not None:
            info.update(self._part_info(rejections))
            if self.cfg.operator.kind != "none":
                info["operator_speed_mps"] = self.operator.speed_mps
        if self.calibration is not None:  # which calibration this episode ran with
            info["calibration"] = self.calibration.record()
        return self._observation(), info

    def _part_episode(self, rejections: Counter) -> Episode:
        """Draw part episodes until one starts (``scene.part_start``); a ``ModelError``
        naming the refusals by reason when none does in ``MAX_PART_DRAWS``."""
        sampler = self._part_sampler
        if sampler is None:
            raise ModelError("this env has no part (option part=FILE)")
        i = sampler.choose_part(self.np_random)
        for _ in range(MAX_PART_DRAWS):
            episode = sampler.draw(self.np_random, i, rejections)
            if episode is None:
                continue
            episode = _calibrated(episode, self.calibration)
            reason = self._start_refusal(episode)
            if reason is None:
                return episode
            rejections[reason] += 1
        raise ModelError(
            f"no valid start pose on {Path(sampler.kinds[i].part.path).name} in "
            f"{MAX_PART_DRAWS} draws (refused: "
            f"{describe(rejections)}); scale the part (part_scale), widen part_tilt_deg or "
            "narrow initial_error_deg"
        )

    def _operator_command(self) -> NDArray:
        """The operator's next command; on a part with ``part_scan_turn_frac`` > 0, at the
        speed that keeps the truth normal under the axis turning at no more than that fraction
        of the law's rotation limit ``v_max_mps / standoff_m``, where it is now:
        ``PartStartSampler.turn_rate_along`` the operator's line of travel; with
        ``part_scan_lookahead_m`` > 0, turned around or held first where the part ahead is not
        inspectable (:meth:`_keep_operator_on_part`)."""
        cfg, kind = self.cfg, self._active_part
        if kind is not None and cfg.part_scan_lookahead_m > 0 and self._part_sampler is not None:
            if not self._keep_operator_on_part(kind):
                return self.operator.command(cfg.ctrl_dt_s)  # held: both ways leave the part
        if kind is not None and cfg.part_scan_turn_frac > 0 and self._part_sampler is not None:
            T = site_T_world(self.data, self.sim.idx.site_camera)
            ep = self.episode
            rate = self._part_sampler.turn_rate_along(
                kind, ep.R_world_surface, ep.p_world_surface, T[:3, 3], T[:3, 2],
                T[:3, :2] @ self.operator.direction_cam,
            )  # fmt: skip
            omega_radps = cfg.v_max_mps / cfg.standoff_m
            self.operator.cap_speed(cfg.part_scan_turn_frac * omega_radps / rate if rate > 0
                                    else math.inf)  # fmt: skip
        return self.operator.command(cfg.ctrl_dt_s)

    def _keep_operator_on_part(self, kind: PartKind) -> bool:
        """Turn the operator around where the camera, moved ``part_scan_lookahead_m`` the way
        its next command goes, would not see inspectable surface
        (``PartStartSampler.inspectable``) and the other way would; hold it (speed 0 for the
        next command; False) where neither would. And turn it around when the live view has
        just lost the surface (the newest frame's estimate invalid, the one before valid), as
        an operator watching the perception status backs off to where it measured."""
        sampler, ep, cfg = self._part_sampler, self.episode, self.cfg
        assert sampler is not None
        self.operator.cap_speed(math.inf)  # a hold lasts one command
        seen = self._step_index == 0 or self._frames[-1].estimate.valid
        lost, self._operator_saw = self._step_index > 0 and self._operator_saw and not seen, seen
        if lost:  # the live view just lost the surface: back off the way it came
            self.operator.turn_around(cfg.ctrl_dt_s)
            return True
        T = site_T_world(self.data, self.sim.idx.site_camera)
        ahead = T[:3, :2] @ self.operator.heading_cam(cfg.ctrl_dt_s)
        step = cfg.part_scan_lookahead_m * ahead
        R_wp, p_wp = ep.R_world_surface, ep.p_world_surface
        if sampler.inspectable(kind, R_wp, p_wp, T[:3, :3], T[:3, 3] + step):
            return True
        if sampler.inspectable(kind, R_wp, p_wp, T[:3, :3], T[:3, 3] - step):
            self.operator.turn_around(cfg.ctrl_dt_s)
            return True
        self.operator.cap_speed(0.0)
        return False

    def _part_hits(self, data: mujoco.MjData, origin: NDArray, dirs: NDArray) -> NDArray:
        """Distances [m] along world rays from ``origin`` to this episode's part (inf: miss)."""
        kind = self._active_part
        if kind is None:
            return np.full(len(dirs), np.inf)
        R_ws = quat_to_matrix(data.mocap_quat[self.scene.mocap_id])
        o = (origin - data.mocap_pos[self.scene.mocap_id]) @ R_ws
        t, _, _ = kind.geometry.cast(np.broadcast_to(o, dirs.shape), dirs @ R_ws)
        return t

    def _part_info(self, rejections: Counter) -> dict[str, Any]:
        """What a reset tells about the part: its record, its pose, the refused draws."""
        ep, kind = self.episode, self._part_by_name[self.episode.surface.kind]
        return {
            "part": kind.part.record(),
            "T_world_part": {
                "p_m": [float(v) for v in ep.p_world_surface],
                "q_wxyz": [float(v) for v in matrix_to_quat(ep.R_world_surface)],
            },
            "start_rejections": {Rejection(k).value: int(n) for k, n in rejections.items()},
        }

    def _start(self, ep: Episode) -> bool:
        """Apply an episode to model and data; False if its start pose is unreachable."""
        return self._start_refusal(ep) is None

    def _start_refusal(self, ep: Episode) -> Rejection | None:
        """Apply an episode to model and data; why its start pose is refused, or None."""
        self._active_part = self._part_by_name.get(ep.surface.kind)
        hfield_changed = apply_surface(self.model, self.scene, ep.surface)
        self._apply_mount_error(ep)
        self.sim.servo.config = replace(
            ServoConfig(),
            acceleration=self.cfg.servo_acceleration,
            latency_s=ep.servo_latency_s,
            velocity_gain=ep.servo_gain,
            **_calibrated_lag(self.calibration),
        )
        idx = self.sim.idx
        q, ok = solve_ik(
            self.model, idx, idx.site_camera, ep.R_world_cam, ep.p_world_cam, C.UR5E_HOME_Q
        )
        if not ok:
            return Rejection.IK
        if self._near_singular(q):
            return Rejection.SINGULAR
        if self._active_part is not None:  # on a part: also where the law takes the camera
            R_al, p_al = aligned_pose(
                ep.R_world_cam, ep.normal_world, ep.anchor_world, self.cfg.standoff_m
            )
            q_al, ok = solve_ik(self.model, idx, idx.site_camera, R_al, p_al, q)
            if not ok:
                return Rejection.IK
            if self._near_singular(q_al):
                return Rejection.SINGULAR
        self.sim.reset_to(q)  # resets data (mocap included): place the surface after it
        place_surface(self.data, self.scene, ep.R_world_surface, ep.p_world_surface)
        mujoco.mj_forward(self.model, self.data)
        if self._contact_with_surface():
            return Rejection.CONTACT
        if hfield_changed:
            self._upload_hfield()
        return None

    def _upload_hfield(self) -> None:
        """Re-upload the height field to the GL contexts that already exist (others build fresh)."""
        self.sensor.upload_hfield(self.scene.hfield_id)
        context = getattr(getattr(self._rgb, "_renderer", None), "_mjr_context", None)
        if context is not None:
            mujoco.mjr_uploadHField(self.model, context, self.scene.hfield_id)

    def _near_singular(self, q: NDArray) -> bool:
        """True if the start pose is already where the servo slows down (no room to move)."""
        self.sim.reset_to(q)
        J = point_jacobian_base(
            self.model,
            self.data,
            self.sim.idx,
            self.data.site_xpos[self.sim.idx.site_camera].copy(),
        )
        s = np.linalg.svd(J, compute_uv=False)
        return bool(s[0] / s[-1] > 0.5 * self.sim.servo.config.cond_slowdown)

    def _apply_mount_error(self, ep: Episode) -> None:
        """Perturb the true camera on its bracket; the servo's TCP stays nominal."""
        idx = self.sim.idx
        dR = rotvec_to_matrix(ep.mount_rotvec)
        pos, quat = self._cam_site_nominal
        self.model.site_pos[idx.site_camera] = pos + ep.mount_offset_m
        self.model.site_quat[idx.site_camera] = matrix_to_quat(quat_to_matrix(quat) @ dR)
        self.model.cam_pos[idx.camera_id] = self._cam_pos_nominal + ep.mount_offset_m
        # The MuJoCo camera is the optical frame turned pi about x (R_OPT_MJCAM).
        self.model.cam_quat[idx.camera_id] = matrix_to_quat(quat_to_matrix(quat) @ dR @ R_OPT_MJCAM)

    # --- step --------------------------------------------------------------------------------
    def step(self, action):
        a = self.check_action(action)
        self.command(a)
        self.sim.step(self.physics_substeps())
        return self.finish_step(a)

    # The step in its public parts, for a caller that runs the physics of many envs at once
    # (the batched env, inspect_env.envs.vector): check_action, command, then the physics
    # (physics_substeps() steps of self.sim), then finish_step; step() is exactly these.
    def command(self, a: NDArray[np.float32]) -> None:
        """Send a checked action (:meth:`check_action`) to the servo as a base-frame speedL
        twist; no physics yet."""
        twist_cam = a.astype(float) * self._action_scale
        self.sim.servo.speed_l(rotate_twist(twist_cam, self._T_base_tcp[:3, :3]))

    def finish_step(self, a: NDArray[np.float32]):
        """The rest of :meth:`step` once the physics of this control step has run:
        ``(obs, reward, terminated, False, info)``."""
        self._step_index += 1
        self._read_arm()
        self._frames.append(self._perceive())
        self._prev_action = a.astype(float)
        obs = self._observation()
        info = self._info()
        terminated, reason = self._termination(info)  # first: the reward charges for it
        terms = reward_terms(self._truth(), info, a, self._operator_cmd, self.cfg, terminated)
        reward = weighted_sum(terms, self.cfg.reward)
        info["reward_terms"] = terms
        self._operator_cmd = self._operator_command()
        info["termination_reason"] = reason
        return obs, float(reward), terminated, False, info

    def check_action(self, action) -> NDArray[np.float32]:
        """The action clipped to [-1, 1] as float32; a refused one (not numeric, not (6,), NaN
        or Inf) halts the arm first, so nothing is left moving on bad input."""
        try:
            arr = finite_vector(action, 6, "action")
        except ActionError as exc:
            self.sim.servo.halt()
            raise ActionError(f"{exc}; the arm was halted") from None
        return np.clip(arr, -1.0, 1.0).astype(np.float32)

    def physics_substeps(self) -> int:
        """Physics steps of this control step (17, 17, 16, ... at 30 Hz; module docstring)."""
        k = self._step_index
        dt = self.cfg.ctrl_dt_s / self.cfg.sim_dt_s
        return int(round((k + 1) * dt) - round(k * dt))

    # --- perception and observation ----------------------------------------------------------
    def _perceive(self) -> Frame:
        """Capture a frame now (see ``Frame``)."""
        truth = self._truth() if self.sensor.source == "surrogate" else None
        return self.sensor.capture(self.data, self._T_base_tcp, self.sim.time_s, truth)

    def _read_arm(self) -> None:
        """The TCP pose and twist for this control step, read once (as RTDE state would be)."""
        self._T_base_tcp, self._twist_base = self.sim.tcp_state_base()
        self._truth_now = None  # the optical axis' truth, computed once when first asked for

    def _truth(self) -> AxisTruth:
        """Ground truth at the true optical axis now (computed once per control step)."""
        if self._truth_now is None:
            self._truth_now = axis_truth(
                self.model,
                self.data,
                self.sim.idx.site_camera,
                self.scene,
                self.episode.surface,
                self._surface_geoms,
            )
        return self._truth_now

    def _observation(self) -> dict[str, NDArray]:
        frame = self._frames[0]  # delivered now: latency frames old
        est = frame.estimate
        if self._fusion is not None:  # fused at its capture pose, mapped to the pose now
            fused = self._fusion.update(est, frame.T_base_tcp, frame.t_s)
            est = fused.in_camera(self._T_base_tcp, self.sim.time_s)
        return build_observation(
            self.obs_cfg,
            est,
            T_to_pose(self._T_base_tcp),
            self._twist_base,
            self._operator_cmd,
            self._prev_action,
            frame.depth_m,
        )

    def _info(self) -> dict[str, Any]:
        truth = self._truth()
        tw = self._twist_base
        return {
            "twist_cam": rotate_twist(tw, self._T_base_tcp[:3, :3].T),
            "error_deg": truth.error_deg,
            "n_true_cam": truth.n_cam,
            "in_view": truth.in_view,
            "standoff_m": truth.standoff_m,
            "surface_kind": self.episode.surface.kind,
            "surface_params": dict(self.episode.surface.params),
            "t_s": self.sim.time_s,
            "camera_speed_mps": float(np.linalg.norm(tw[:3])),
            "camera_angular_speed_radps": float(np.linalg.norm(tw[3:])),
            "perception_valid": bool(self._frames[0].estimate.valid),
            "collision": self._contact_with_surface(),
            "T_base_cam_true": T_to_pose(
                self.sim.T_base_world @ site_T_world(self.data, self.sim.idx.site_camera)
            ),
        }

    def _contact_with_surface(self) -> bool:
        if self._active_part is not None and self._clearance is not None:  # the real triangles
            return self._clearance.touching(self.data, self._active_part.geometry)
        if self.data.ncon == 0:
            return False
        return bool(np.isin(self.data.contact.geom, self._surface_geom_ids).any())

    def _termination(self, info: dict[str, Any]) -> tuple[bool, str]:
        if info["collision"]:
            return True, "collision"
        valid = self._frames[-1].estimate.valid
        self._lost_s = 0.0 if valid else self._lost_s + self.cfg.ctrl_dt_s
        if self.cfg.terminate_on_lost_view and self._lost_s > self.cfg.lost_view_timeout_s:
            return True, "surface lost from view"
        q = self.data.qpos[self.sim.idx.qpos_adr]
        lo, hi = self._joint_margin_range
        if (q <= lo).any() or (q >= hi).any():
            return True, "joint limit"
        p = self._T_base_tcp[:3, 3]
        box = self._workspace
        if (p < box[:, 0]).any() or (p > box[:, 1]).any():
            return True, "workspace exit"
        return False, ""

    # --- rendering -----------------------------------------------------------------------------
    def render(self):
        if self.render_mode == "depth_array":
            return self.sensor.render_depth(self.data)
        if self.render_mode == "rgb_array":
            from inspect_env.envs.viewer import ExternalView

            if self._rgb is None:
                self._rgb = ExternalView(self.model)
            base = self.data.site_xpos[self.sim.idx.site_base].copy()
            return self._rgb.render(
                self.data, self.episode.anchor_world, self._overlay(), base, self.cfg.standoff_m
            )
        return None

    def _overlay(self):
        """What the rgb view draws (``inspect_env.envs.viewer.Overlay``): the true optical axis
        and its hit, the true normal there, and the delivered estimate turned into the world
        with the camera's rotation now (what the controller aligns to)."""
        from inspect_env.envs.viewer import Overlay

        truth = self._truth()
        R_wc, n_world = truth.R_world_cam, truth.n_world
        p_cam = self.data.site_xpos[self.sim.idx.site_camera].copy()
        z = R_wc[:, 2].copy()
        hit = None if n_world is None else p_cam + truth.distance_m * z
        est = self._frames[0].estimate
        n_est = R_wc @ np.asarray(est.normal, float) if est.valid else None
        return Overlay(p_cam, z, hit, None if n_world is None else n_world.copy(), n_est)

    def close(self) -> None:
        self.sensor.close()
        if self._rgb is not None:
            self._rgb.close()
        self._rgb = None
