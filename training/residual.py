"""Residual policy on top of the admittance controller: the wrapper and the action composition.

Action of the wrapped env (the residual policy's): ``r`` in ``Box(-bound, bound, (6,), float32)``,
a camera-frame twist residual in the env's action units (``a[:3] * 0.25`` m/s, ``a[3:] * 1.0``
rad/s, see :mod:`inspect_env.envs.env`). The executed action is

    a = clip(a_base + g * scale * clip(r, -bound, bound), -1, 1),

then the linear part limited in norm to ``v_max_mps`` (|v| = 0.25 |a[:3]| [m/s]) and the tilt
part (w_x, w_y) to ``w_max_radps`` (the orbit rate ``v_max / d`` that the base law itself never
exceeds, 0.333 rad/s at d = 0.3 m: without it a residual could spin the camera in place faster
than the orbit the task allows). Roll (w_z) and v_z stay within the action limits only. Both
limits scale the vector (direction kept). ``a_base`` is the admittance controller's action for
the same observation, so a zero residual reproduces the paper's law exactly (the safety net).

Fade ``g`` (``fade_deg`` > 0): ``g = min(1, |e| / fade_deg)`` with ``|e|`` the perceived error
(``error_cam``) [deg], and ``g = 0`` while perception is invalid. The residual then only
accelerates the transient and the base law alone holds the final alignment: with ``g = 1`` a
residual bias ``delta_w`` [rad/s] leaves a steady error ``b delta_w / k1`` (0.26 deg for
0.0024 rad/s at the nominal gains), however small the policy's fitting error. ``fade_deg = 0``
turns it off (``g = 1``).

Hold zone (``hold_deg`` > 0, off by default): ``g = 0`` while ``|e| <= hold_deg``, rising
linearly to 1 at ``fade_deg`` (``g = clip((|e| - hold_deg) / (fade_deg - hold_deg), 0, 1)``;
with ``fade_deg = 0`` a step, 1 above ``hold_deg``). The linear fade alone leaves the residual's
gain near alignment ``scale * r / fade_deg``, larger than the law's own, so a learnt residual
that does not vanish at ``e = 0`` can set the final pose; inside the hold zone the law alone
acts and holds the perceived error at zero wherever the residual left the camera (measured:
docs/rl.md, "Trained on the real perception, with a hold zone").

Observation: the env's Dict restricted to ``ResidualConfig.keys`` plus ``base_action`` (6,) in
[-1, 1], the base controller's action for that observation. The base controller is reset with
the env. ``info`` gains ``base_action``, ``residual`` and ``executed_action``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from inspect_env.controllers.admittance import AdmittanceConfig
from inspect_env.controllers.named import controller_maker
from inspect_env.controllers.policy import AdmittancePolicy
from inspect_env.core.config import from_mapping, require
from inspect_env.core.constants import ACTION_ANGULAR_SCALE_RADPS, ACTION_LINEAR_SCALE_MPS
from inspect_env.core.errors import ActionError, ConfigError
from inspect_env.core.task import TASK

BASE_KEY = "base_action"
DEFAULT_KEYS: tuple[str, ...] = (
    "normal_cam", "pivot_cam", "perception_valid", "perception_quality", "error_cam",
    "tcp_twist_base", "operator_cmd", "prev_action",
)  # fmt: skip
BASES = ("admittance", "admittance-curvature", "admittance-curvature-track")
# tcp_pose_base is left out on purpose: the absolute base-frame pose says where the scene was
# drawn, not how to align, and a policy keyed on it would not transfer to another set-up.


@dataclass(frozen=True)
class ResidualConfig:
    """Residual wrapper parameters.

    Attributes:
        scale: executed action = base + ``scale`` * residual (env action units per unit).
        bound: the residual's limit, ``|r_i| <= bound`` (its action space).
        v_max_mps: camera linear speed limit [m/s] on the executed twist (the task's v_max).
        w_max_radps: tilt-rate limit [rad/s] on the executed (w_x, w_y); default v_max / 0.3 m.
        keys: env observation keys the residual policy sees (``base_action`` is added).
        fade_deg: perceived error [deg] below which the residual fades out linearly; 0 = off.
        hold_deg: perceived error [deg] at and below which the residual is off (the base law
            alone holds the alignment); the fade then runs from ``fade_deg`` down to it; 0 = off.
        base: the base controller, one of ``BASES`` (the named policies of ``inspect-env
            eval``): the admittance law (default), or the curvature feed-forward for scanning
            without or with its tracking gain (``controllers/curvature.py``).
    """

    scale: float = 0.2
    bound: float = 1.0
    v_max_mps: float = TASK.v_max_mps
    w_max_radps: float = TASK.w_tilt_max_radps
    keys: tuple[str, ...] = DEFAULT_KEYS
    fade_deg: float = 0.0
    base: str = "admittance"
    hold_deg: float = 0.0

    def __post_init__(self) -> None:
        require(
            self.base in BASES, f"ResidualConfig.base must be one of {BASES}, got {self.base!r}"
        )
        require(
            isinstance(self.fade_deg, int | float) and 0 <= self.fade_deg < 90,
            f"ResidualConfig.fade_deg must be in [0, 90) deg, got {self.fade_deg!r}",
        )
        require(
            isinstance(self.hold_deg, int | float)
            and 0 <= self.hold_deg < 90
            and (self.fade_deg == 0 or self.hold_deg < self.fade_deg),
            f"ResidualConfig.hold_deg must be in [0, 90) deg and under fade_deg "
            f"({self.fade_deg!r}) when there is a fade, got {self.hold_deg!r}",
        )
        for name in ("scale", "bound", "v_max_mps", "w_max_radps"):
            value = getattr(self, name)
            require(
                isinstance(value, int | float) and math.isfinite(value) and value > 0,
                f"ResidualConfig.{name} must be a finite number > 0, got {value!r}",
            )
        require(
            self.v_max_mps <= math.sqrt(3) * ACTION_LINEAR_SCALE_MPS,
            f"v_max_mps {self.v_max_mps} exceeds what the action space can command",
        )
        require(
            len(self.keys) > 0 and BASE_KEY not in self.keys,
            f"keys must be non-empty env observation keys (not {BASE_KEY!r})",
        )

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["keys"] = list(self.keys)
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ResidualConfig:
        """Inverse of :meth:`as_dict`; unknown keys raise ``ConfigError`` listing valid ones."""
        d = dict(data)
        if "keys" in d:
            d["keys"] = tuple(d["keys"])
        return from_mapping(cls, d)


def base_policy(
    cfg: ResidualConfig, controller: AdmittanceConfig | None, ctrl_dt_s: float
) -> AdmittancePolicy:
    """A fresh base controller of ``cfg.base`` on ``controller`` at ``ctrl_dt_s`` [s]."""
    return controller_maker(cfg.base)(controller, ctrl_dt_s)  # type: ignore[no-any-return]


def limit_action(action: ArrayLike, cfg: ResidualConfig) -> NDArray[np.float32]:
    """Clip to [-1, 1], then scale v to ``|v| <= v_max`` and (w_x, w_y) to ``<= w_max``."""
    a = np.clip(np.asarray(action, dtype=np.float64).reshape(6), -1.0, 1.0)
    v_max = cfg.v_max_mps / ACTION_LINEAR_SCALE_MPS
    w_max = cfg.w_max_radps / ACTION_ANGULAR_SCALE_RADPS
    v_norm, w_norm = float(np.linalg.norm(a[:3])), float(np.linalg.norm(a[3:5]))
    # The 1e-6 margin keeps the float32 result's norm within the limit despite rounding.
    if v_norm > v_max:
        a[:3] *= (1.0 - 1e-6) * v_max / v_norm
    if w_norm > w_max:
        a[3:5] *= (1.0 - 1e-6) * w_max / w_norm
    return a.astype(np.float32)


def residual_gate(obs: Mapping[str, NDArray], cfg: ResidualConfig) -> float:
    """The fade ``g`` in [0, 1] of an env observation (module docstring)."""
    if cfg.fade_deg <= 0 and cfg.hold_deg <= 0:
        return 1.0
    if float(np.asarray(obs["perception_valid"]).reshape(-1)[0]) <= 0.5:
        return 0.0
    error_deg = math.degrees(float(np.linalg.norm(np.asarray(obs["error_cam"], dtype=float))))
    if cfg.hold_deg <= 0:
        return min(1.0, error_deg / cfg.fade_deg)
    if cfg.fade_deg <= 0:
        return 1.0 if error_deg > cfg.hold_deg else 0.0
    return min(1.0, max(0.0, (error_deg - cfg.hold_deg) / (cfg.fade_deg - cfg.hold_deg)))


def compose_action(
    base_action: ArrayLike, residual: ArrayLike, cfg: ResidualConfig, gate: float = 1.0
) -> NDArray[np.float32]:
    """Executed env action for ``base_action`` (6,), ``residual`` (6,) and fade ``gate`` in
    [0, 1] (module docstring)."""
    r = np.asarray(residual, dtype=np.float64).reshape(-1)
    if r.shape != (6,) or not np.all(np.isfinite(r)):
        raise ActionError(f"residual must be 6 finite numbers, got {np.asarray(residual).tolist()}")
    r = np.clip(r, -cfg.bound, cfg.bound) * min(1.0, max(0.0, float(gate)))
    return limit_action(np.asarray(base_action, dtype=np.float64) + cfg.scale * r, cfg)


def residual_observation_space(env_space: gym.spaces.Dict, cfg: ResidualConfig) -> gym.spaces.Dict:
    """The residual policy's Dict space: ``cfg.keys`` of ``env_space`` plus ``base_action``."""
    missing = [k for k in cfg.keys if k not in env_space.spaces]
    if missing:
        raise ConfigError(
            f"residual keys {missing} are not in the env observation; "
            f"valid: {', '.join(env_space.spaces)}"
        )
    entries = {k: env_space.spaces[k] for k in cfg.keys}
    entries[BASE_KEY] = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
    return gym.spaces.Dict(entries)


def residual_observation(
    obs: Mapping[str, NDArray], base_action: NDArray, cfg: ResidualConfig
) -> dict[str, NDArray]:
    """The residual policy's observation from an env observation and the base action."""
    out = {k: np.asarray(obs[k], dtype=np.float32) for k in cfg.keys}
    out[BASE_KEY] = np.asarray(base_action, dtype=np.float32).reshape(6)
    return out


class ResidualWrapper(gym.Wrapper):
    """The env seen by a residual policy (spaces and composition: module docstring).

    ``controller`` configures the base controller (``ResidualConfig.base``: the admittance law
    by default; the scenario's config, nominal by default), run at the env's control period.
    """

    def __init__(
        self,
        env: gym.Env,
        config: ResidualConfig | None = None,
        controller: AdmittanceConfig | None = None,
    ) -> None:
        super().__init__(env)
        self.config = config or ResidualConfig()
        env_cfg = getattr(env.unwrapped, "cfg", None)
        if env_cfg is None or not isinstance(env.observation_space, gym.spaces.Dict):
            raise ConfigError(
                "ResidualWrapper wraps an InspectSurfaceEnv (Dict observation, "
                f"cfg.ctrl_dt_s), got {type(env.unwrapped).__name__}"
            )
        self.base = base_policy(self.config, controller, float(env_cfg.ctrl_dt_s))
        b = self.config.bound
        self.action_space = gym.spaces.Box(-b, b, (6,), np.float32)
        self.observation_space = residual_observation_space(env.observation_space, self.config)
        self._base_action = np.zeros(6, np.float32)
        self._gate = 1.0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.base.reset()
        self._base_action = self.base.act(obs)
        self._gate = residual_gate(obs, self.config)
        return residual_observation(obs, self._base_action, self.config), info

    def step(self, action):
        executed = compose_action(self._base_action, action, self.config, self._gate)
        obs, reward, terminated, truncated, info = self.env.step(executed)
        info["base_action"] = self._base_action
        info["residual"] = np.asarray(action, dtype=np.float32).reshape(6)
        info["executed_action"] = executed
        self._base_action = self.base.act(obs)
        self._gate = residual_gate(obs, self.config)
        return (
            residual_observation(obs, self._base_action, self.config),
            reward,
            terminated,
            truncated,
            info,
        )
