"""What a learned policy sees and commands: fixed observation scales and a v_max-sized action.

The env's observation and action (``inspect_env.envs.observation``, ``inspect_env.envs.env``) are
in SI units for controllers and the real arm; a neural policy trained on them directly sees numbers
of very different sizes and acts in a space mostly outside the task's limits. This module is
the policy side of that boundary, shared by training (:class:`PolicyIO`, a Gymnasium wrapper)
and by loading a saved model (:mod:`inspect_env.training.policies`), so both compute the same thing.

Observation: a flat float32 vector (``Box(-OBS_CLIP, OBS_CLIP)``) of ``feature_names(cfg)``:

==================== === ==============================================================
feature              n   scale (why)
==================== === ==============================================================
error_coarse         2   error_cam x, y / 10 deg (z is 0 by construction): O(1) over 5-45 deg
error_fine           2   error_cam x, y / 1 deg, clipped to +-5: resolution inside the 1 deg
                         band (a rotation vector in rad is 0.017 there, invisible to an MLP)
error_norm           1   |error_cam| / 10 deg
normal_cam           3   as is (unit vector, camera frame)
pivot_cam            3   / 0.3 m (the standoff): z about 1
perception_valid     1   as is
perception_quality   3   inlier ratio, plane rms / 1 mm, points / 1000
operator_cmd         6   v / v_max, w / w_max (camera frame)
prev_twist           6   the previous env action as a twist, v / v_max, w / w_max
base_twist           6   (residual only) the base controller's action, same scales
==================== === ==============================================================

``tcp_pose_base`` and ``tcp_twist_base`` are left out: they are in the base frame, so they say
where the scene was drawn rather than how to align (the camera-frame motion is in
``prev_twist``). Every entry is clipped to ``+-OBS_CLIP``.

Action (the policy's, ``[-1, 1]^2`` for ``dofs="tilt"``, the default: ``(w_x, w_y)``, or
``[-1, 1]^6`` for ``"twist"``: ``(v_P, w)``): a camera-frame twist about the point ``P``
of ``twist_point``: ``"pivot"`` (default) the nominal pivot ``A = (0, 0, d)`` on the optical axis
at the standoff ``d``, or ``"camera"`` the camera origin B (the env's own reference point). The
env's twist about B is ``v_B = v_A + w x r_AB`` with ``r_AB = (0, 0, -d)``, i.e.
``v_B = v_A + (-d w_y, d w_x, 0)``: a pure tilt ``w`` about the pivot is the orbit that keeps the
pivot on the surface still, which is what alignment needs (the paper's law moves exactly so).
About the camera origin a policy must discover that coupling between six noisy outputs; PPO
without it learnt to turn in place, which on a concave cylinder of radius < d (the camera beyond
the axis) turns the wrong way (issue 14: 7/20 concave failures, every other kind aligned).
With all six DOFs about the pivot it still failed every concave scene (0/7 at 200 k steps, 13/13
on the other kinds): the observation has no curvature, and moving the pivot sideways helps on
convex surfaces (the majority) and hurts on concave ones, so the policy learnt the average. Tilt
alone (2-D), the degrees of freedom the task gives the policy (translation and roll are the
operator's), has no such trade-off.

Mode ``direct`` (no base controller): ``v_P = a[:3] v_max``, ``w = a[3:] w_max`` (``v_max``
0.095 m/s, ``w_max`` = v_max / d); the whole twist is then scaled down (screw axis kept) until
``|v_B| <= v_max``. The action box is within the task's speed limit, so exploration with a
Gaussian cannot fling the camera off the surface (the env's own scale is 0.25 m/s and 1 rad/s
per unit, 2.5 and 3 times the task's limits).

Mode ``pixels`` (issue 26): the direct action map, but the observation is a Dict of the depth
image alone and the policy's previous action, nothing from the perception pipeline::

    "depth":       (h, w, 1) uint8, the env's depth image (``observation.encode_depth``, 2.4 mm a
                   level): as it is (``depth_gain`` 0) or relative to its centre (below)
    "prev_action": (2,) float32, the executed tilt of the previous step over w_max, in [-1, 1]
                   (read back from the env's ``prev_action``, so it needs no state)

Relative (``depth_gain`` g > 0): ``128 + g (code - ref)``, clipped to 1-255, with ``ref`` the
median code of the valid pixels in the image's central 12 x 12 (of all valid pixels if none
there; valid: neither 0, no data, nor 255, beyond the encoded range), and every invalid pixel
set to 128 (the centre's level). The tilt is in the image's gradient; in the raw code it rides
on the standoff's level (about 128) and on holes (0) and far pixels (255) that are each
hundreds of times one pixel's step of the gradient at a few degrees.

It needs the image env (``InspectSurface-v1``); SB3's ``MultiInputPolicy`` puts its NatureCNN on
the image (scaled by 1/255) and concatenates the previous action.

Mode ``residual``: the policy's twist about P in the env's action units (``a[:3]`` x 0.25 m/s,
``a[3:]`` x 1 rad/s), moved to B, is the residual ``r`` of
:class:`inspect_env.training.residual.ResidualWrapper` (executed = ``limit(a_base + scale * gate *
r)``), with
``ResidualConfig`` from ``residual``; its ``bound`` defaults to the largest ``|r_i|`` the move
can give (``1 + d * 1.0 / 0.25`` = 2.2 for the pivot), so the residual's box is never cut.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from inspect_env.core.config import from_mapping, require
from inspect_env.core.constants import ACTION_ANGULAR_SCALE_RADPS, ACTION_LINEAR_SCALE_MPS
from inspect_env.core.errors import ActionError, ConfigError
from inspect_env.core.task import TASK
from inspect_env.envs.observation import ObservationConfig
from inspect_env.training.residual import BASE_KEY, ResidualConfig, ResidualWrapper, limit_action

MODES = ("direct", "residual", "pixels")
TWIST_POINTS = ("pivot", "camera")
DOFS = ("tilt", "twist")
OBS_CLIP = 10.0
DEPTH_KEY, PREV_KEY = "depth", "prev_action"  # the keys of mode pixels' observation
_COMMON = (
    ("error_coarse", 2), ("error_fine", 2), ("error_norm", 1), ("normal_cam", 3),
    ("pivot_cam", 3), ("perception_valid", 1), ("perception_quality", 3),
    ("operator_cmd", 6), ("prev_twist", 6),
)  # fmt: skip


@dataclass(frozen=True)
class PolicyIOConfig:
    """The policy's interface.

    Attributes:
        mode: ``"direct"`` (the policy commands the twist), ``"residual"`` (on the
            admittance law, through ``ResidualWrapper``) or ``"pixels"`` (the direct action
            from the depth image and the previous action alone; ``dofs`` tilt only).
        dofs: ``"tilt"``: the policy's action is ``(w_x, w_y)`` only (2-D: roll and the
            translation of P stay 0, they are the operator's); ``"twist"``: all six.
        twist_point: ``"pivot"`` or ``"camera"``, the point the policy's twist is about.
        v_max_mps: camera speed limit [m/s] of the direct action (5 % under the task's 0.1,
            for the servo's randomised gain of up to 1.05).
        standoff_m: the pivot distance d [m]; ``w_max = v_max / d`` and the pivot's scale.
        coarse_deg, fine_deg: error scales [deg] of ``error_coarse`` and ``error_fine``.
        fine_clip: clip of ``error_fine`` (in units of ``fine_deg``).
        residual: ``ResidualConfig`` fields (mode ``residual`` only).
        smooth_penalty: training only, 0 (off) by default: the reward loses ``smooth_penalty *
            |a_t - a_{t-1}|^2`` of the policy's action (clipped to its box; ``a_{-1} = 0``), so
            a policy whose output jumps from step to step pays for it (SAC's residual jitter
            made the servo overshoot, issue 26). A saved policy acts the same with any value.
        action_penalty: training only, 0 (off) by default: the reward loses ``action_penalty *
            |a_t|^2`` (clipped), a pull towards the zero residual where the critic has nothing
            to say (a stray constant residual holds the camera off the normal).
        depth_gain: mode ``pixels``: 0 (default) observes the env's depth image as it is; a
            gain > 0 the image relative to its centre, ``128 + depth_gain * (code - ref)``
            (module docstring).
    """

    mode: str = "direct"
    dofs: str = "tilt"
    twist_point: str = "pivot"
    v_max_mps: float = 0.095
    standoff_m: float = TASK.standoff_m
    coarse_deg: float = 10.0
    fine_deg: float = 1.0
    fine_clip: float = 5.0
    residual: Mapping[str, Any] = field(default_factory=dict)
    smooth_penalty: float = 0.0
    action_penalty: float = 0.0
    depth_gain: float = 0.0

    def __post_init__(self) -> None:
        require(self.mode in MODES, f"mode must be one of {MODES}, got {self.mode!r}")
        require(self.dofs in DOFS, f"dofs must be one of {DOFS}, got {self.dofs!r}")
        require(
            self.twist_point in TWIST_POINTS,
            f"twist_point must be one of {TWIST_POINTS}, got {self.twist_point!r}",
        )
        for name in ("v_max_mps", "standoff_m", "coarse_deg", "fine_deg", "fine_clip"):
            value = getattr(self, name)
            require(
                isinstance(value, int | float) and math.isfinite(value) and value > 0,
                f"PolicyIOConfig.{name} must be a finite number > 0, got {value!r}",
            )
        for name in ("smooth_penalty", "action_penalty", "depth_gain"):
            value = getattr(self, name)
            require(
                isinstance(value, int | float) and math.isfinite(value) and value >= 0,
                f"PolicyIOConfig.{name} must be a finite number >= 0, got {value!r}",
            )
        require(
            self.mode == "residual" or not self.residual,
            "residual options are for mode 'residual' only",
        )
        require(
            self.mode == "pixels" or self.depth_gain == 0,
            "depth_gain is for mode 'pixels' only",
        )
        require(
            self.mode != "pixels" or self.dofs == "tilt",
            f"mode 'pixels' commands the tilt only (dofs 'tilt'), got dofs {self.dofs!r}",
        )
        self.residual_config()  # validate

    @property
    def w_max_radps(self) -> float:
        return self.v_max_mps / self.standoff_m

    @property
    def action_size(self) -> int:
        return 2 if self.dofs == "tilt" else 6

    def residual_config(self) -> ResidualConfig | None:
        """The residual wrapper's config (None in mode ``direct``)."""
        if self.mode != "residual":
            return None
        bound = float(np.abs(to_camera_matrix(self)).sum(axis=1).max())
        cfg = ResidualConfig.from_dict(
            {"v_max_mps": self.v_max_mps, "w_max_radps": self.w_max_radps, "bound": bound,
             **self.residual}
        )  # fmt: skip
        require(
            cfg.bound >= bound - 1e-9,
            f"residual bound {cfg.bound} would cut the residual's box (needs >= {bound:.3g})",
        )
        return cfg

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["residual"] = dict(self.residual)
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PolicyIOConfig:
        """Inverse of :meth:`as_dict`; unknown keys raise ``ConfigError`` listing valid ones."""
        return from_mapping(cls, dict(data))


def feature_names(cfg: PolicyIOConfig) -> list[tuple[str, int]]:
    """``(name, size)`` of the observation vector's parts, in order (module docstring)."""
    if cfg.mode == "pixels":
        raise ConfigError("mode 'pixels' has no observation vector: see pixels_space")
    return [*_COMMON, ("base_twist", 6)] if cfg.mode == "residual" else list(_COMMON)


def observation_size(cfg: PolicyIOConfig) -> int:
    return sum(n for _, n in feature_names(cfg))


def pixels_space(
    cfg: PolicyIOConfig, depth_shape: tuple[int, ...] | None = None
) -> gym.spaces.Dict:
    """Mode pixels' observation space; ``depth_shape`` (h, w) of the env's image (default: the
    env's default layout, ``ObservationConfig``)."""
    h, w = depth_shape[:2] if depth_shape is not None else ObservationConfig().depth_shape
    return gym.spaces.Dict(
        {
            DEPTH_KEY: gym.spaces.Box(0, 255, (h, w, 1), np.uint8),
            PREV_KEY: gym.spaces.Box(-1.0, 1.0, (cfg.action_size,), np.float32),
        }
    )


CENTRE_PX = 12  # side of the central patch whose median is the relative image's reference


def relative_depth(code: NDArray[np.uint8], gain: float) -> NDArray[np.uint8]:
    """The depth image ``code`` (h, w, 1) relative to its centre (module docstring)."""
    c = np.asarray(code, dtype=np.float64)
    valid = (c > 0) & (c < 255)
    h, w = c.shape[:2]
    r0, c0 = (h - CENTRE_PX) // 2, (w - CENTRE_PX) // 2
    centre = c[r0 : r0 + CENTRE_PX, c0 : c0 + CENTRE_PX][
        valid[r0 : r0 + CENTRE_PX, c0 : c0 + CENTRE_PX]
    ]
    pool = centre if centre.size else c[valid]
    ref = float(np.median(pool)) if pool.size else 128.0
    out = np.where(valid, 128.0 + gain * (c - ref), 128.0)
    return np.clip(np.rint(out), 1, 255).astype(np.uint8)


def observation_space(cfg: PolicyIOConfig) -> gym.spaces.Box | gym.spaces.Dict:
    """The policy's observation space: the scaled vector, or mode pixels' Dict."""
    if cfg.mode == "pixels":
        return pixels_space(cfg)
    n = observation_size(cfg)
    return gym.spaces.Box(-OBS_CLIP, OBS_CLIP, (n,), np.float32)


def pixels_observation(obs: Mapping[str, NDArray], cfg: PolicyIOConfig) -> dict[str, NDArray]:
    """Mode pixels' observation from an env observation: the depth image (as it is, or
    relative to its centre with ``depth_gain`` > 0: :func:`relative_depth`) and the previous
    executed tilt over w_max (``prev_action``'s w_x, w_y), clipped to [-1, 1]."""
    if DEPTH_KEY not in obs:
        raise ConfigError(
            "a pixels policy needs the depth image: use the image env (InspectSurface-v1, "
            "include_depth=True)"
        )
    tilt = _twist_scaled(obs[PREV_KEY], cfg)[3:5]
    tilt[~np.isfinite(tilt)] = 0.0
    depth = np.asarray(obs[DEPTH_KEY], dtype=np.uint8)
    return {
        DEPTH_KEY: depth if cfg.depth_gain == 0 else relative_depth(depth, cfg.depth_gain),
        PREV_KEY: np.clip(tilt, -1.0, 1.0).astype(np.float32),
    }


def _twist_scaled(action: NDArray, cfg: PolicyIOConfig) -> NDArray:
    """An env action (6,) in [-1, 1] as a twist over (v_max, w_max)."""
    a = np.asarray(action, dtype=np.float64).reshape(6)
    return np.concatenate(
        [
            a[:3] * (ACTION_LINEAR_SCALE_MPS / cfg.v_max_mps),
            a[3:] * (ACTION_ANGULAR_SCALE_RADPS / cfg.w_max_radps),
        ]
    )


def policy_observation(
    obs: Mapping[str, NDArray], cfg: PolicyIOConfig, base_action: NDArray | None = None
) -> NDArray[np.float32]:
    """The policy's vector from an env observation (and, residual, the base action)."""
    e = np.asarray(obs["error_cam"], dtype=np.float64).reshape(3)[:2]
    coarse, fine = math.radians(cfg.coarse_deg), math.radians(cfg.fine_deg)
    q = np.asarray(obs["perception_quality"], dtype=np.float64).reshape(3)
    op = np.asarray(obs["operator_cmd"], dtype=np.float64).reshape(6)
    op_scaled = np.concatenate([op[:3] / cfg.v_max_mps, op[3:] / cfg.w_max_radps])
    parts = [
        e / coarse,
        np.clip(e / fine, -cfg.fine_clip, cfg.fine_clip),
        [float(np.linalg.norm(e)) / coarse],
        np.asarray(obs["normal_cam"], dtype=np.float64).reshape(3),
        np.asarray(obs["pivot_cam"], dtype=np.float64).reshape(3) / cfg.standoff_m,
        np.asarray(obs["perception_valid"], dtype=np.float64).reshape(1),
        q,
        op_scaled,
        _twist_scaled(obs["prev_action"], cfg),
    ]
    if cfg.mode == "residual":
        if base_action is None:
            raise ConfigError("a residual policy's observation needs the base action")
        parts.append(_twist_scaled(base_action, cfg))
    flat = np.concatenate([np.asarray(p, dtype=np.float64).ravel() for p in parts])
    flat[~np.isfinite(flat)] = 0.0
    return np.clip(flat, -OBS_CLIP, OBS_CLIP).astype(np.float32)


def to_camera_matrix(cfg: PolicyIOConfig) -> NDArray:
    """(6, 6) map of a twist about P to the twist about the camera origin, in the env's action
    units: ``v_B = v_P + w x r_PB`` (identity for ``twist_point == "camera"``)."""
    M = np.eye(6)
    if cfg.twist_point == "pivot":
        k = cfg.standoff_m * ACTION_ANGULAR_SCALE_RADPS / ACTION_LINEAR_SCALE_MPS
        M[0, 4], M[1, 3] = -k, k  # w x (0, 0, -d) = (-d w_y, d w_x, 0)
    return M


def _checked(action: NDArray, cfg: PolicyIOConfig) -> NDArray:
    """The policy's action, checked and clipped, as a 6-D twist ``(v_P, w)`` in [-1, 1]."""
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    n = cfg.action_size
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ActionError(
            f"action must be {n} finite numbers ({cfg.dofs}), got {np.asarray(action).tolist()}"
        )
    a = np.clip(a, -1.0, 1.0)
    return np.array([0.0, 0.0, 0.0, a[0], a[1], 0.0]) if n == 2 else a


def residual_action(action: NDArray, cfg: PolicyIOConfig) -> NDArray:
    """The ``ResidualWrapper`` residual (camera origin, env units) of a residual policy's
    ``action`` in [-1, 1]^6 (module docstring)."""
    return to_camera_matrix(cfg) @ _checked(action, cfg)


def direct_action(action: NDArray, cfg: PolicyIOConfig) -> NDArray[np.float32]:
    """The env action of a direct policy's ``action`` in [-1, 1]^6 (module docstring)."""
    a = _checked(action, cfg)
    twist_p = np.concatenate(
        [
            a[:3] * (cfg.v_max_mps / ACTION_LINEAR_SCALE_MPS),
            a[3:] * (cfg.w_max_radps / ACTION_ANGULAR_SCALE_RADPS),
        ]
    )
    env_a = to_camera_matrix(cfg) @ twist_p
    v_norm = float(np.linalg.norm(env_a[:3])) * ACTION_LINEAR_SCALE_MPS
    if v_norm > cfg.v_max_mps:  # scale the whole twist: the screw axis is kept
        env_a *= (1.0 - 1e-6) * cfg.v_max_mps / v_norm
    limits = ResidualConfig(v_max_mps=cfg.v_max_mps, w_max_radps=cfg.w_max_radps)
    return limit_action(env_a, limits)  # a no-op backstop (float32, |v|, |w_xy|)


class PolicyIO(gym.Wrapper):
    """An ``InspectSurfaceEnv`` (possibly under Monitor/TimeLimit) as a learned policy sees it:
    flat scaled observation, v_max-sized direct action or a residual on the admittance law.

    Keyword arguments are :class:`PolicyIOConfig` fields (so rl-zoo3's ``env_wrapper`` can
    pass them from YAML); unknown ones raise ``ConfigError`` with the valid names.
    """

    def __init__(self, env: gym.Env, **options: Any) -> None:
        self.io = PolicyIOConfig.from_dict(options)
        res = self.io.residual_config()
        inner = env if res is None else ResidualWrapper(env, res)
        super().__init__(inner)
        depth = getattr(env.observation_space, "spaces", {}).get(DEPTH_KEY)
        if self.io.mode == "pixels":
            if depth is None:
                raise ConfigError(
                    "PolicyIO mode 'pixels' needs the depth image: wrap the image env "
                    "(InspectSurface-v1), not the image-free one"
                )
            self.observation_space = pixels_space(self.io, depth.shape)
        else:
            self.observation_space = observation_space(self.io)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.io.action_size,), np.float32)
        self._last_action = np.zeros(self.io.action_size)

    def _obs(self, obs: Mapping[str, NDArray]) -> NDArray[np.float32] | dict[str, NDArray]:
        if self.io.mode == "pixels":
            return pixels_observation(obs, self.io)
        return policy_observation(obs, self.io, obs.get(BASE_KEY))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._last_action = np.zeros(self.io.action_size)
        return self._obs(obs), info

    def step(self, action):
        policy_action = action
        if self.io.mode in ("direct", "pixels"):
            action = direct_action(action, self.io)
        else:
            action = residual_action(action, self.io)
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.io.smooth_penalty > 0 or self.io.action_penalty > 0:  # training-only shaping
            a = np.clip(np.asarray(policy_action, dtype=np.float64).reshape(-1), -1.0, 1.0)
            smooth = self.io.smooth_penalty * float(np.sum((a - self._last_action) ** 2))
            size = self.io.action_penalty * float(np.sum(a**2))
            self._last_action = a
            info.update(smooth_penalty=smooth, action_penalty=size)
            reward = float(reward) - smooth - size
        return self._obs(obs), reward, terminated, truncated, info
