"""The ``Policy`` protocol and the admittance controller as a policy of the env's action space.

Action space (the env's, ``Box(-1, 1, (6,), float32)``): a camera-frame twist ``(v, w)`` about
the camera origin, divided by ``(linear_scale_mps,) * 3 + (angular_scale_radps,) * 3`` (defaults
``constants.ACTION_LINEAR_SCALE_MPS`` = 0.25 m/s and ``ACTION_ANGULAR_SCALE_RADPS`` = 1 rad/s)
and clipped to [-1, 1].
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from inspect_env.controllers.admittance import (
    AdmittanceConfig,
    AdmittanceController,
    ControllerOutput,
)
from inspect_env.core.config import require
from inspect_env.core.constants import ACTION_ANGULAR_SCALE_RADPS, ACTION_LINEAR_SCALE_MPS
from inspect_env.core.errors import ActionError

Observation = Mapping[str, NDArray[np.floating]]
ErrorRate = Literal["model", "difference"]

REQUIRED_KEYS: tuple[str, ...] = ("error_cam", "perception_valid", "operator_cmd")


def env_ctrl_dt_s(env: Any, options: Mapping[str, Any]) -> float:
    """``env.unwrapped.cfg.ctrl_dt_s`` [s] of an ``InspectSurfaceEnv`` (wrapped or not), for a
    policy's ``for_env``; ``ActionError`` if ``env`` has none or ``options`` sets it too."""
    cfg = getattr(getattr(env, "unwrapped", env), "cfg", None)
    dt = getattr(cfg, "ctrl_dt_s", None)
    if dt is None:
        raise ActionError(f"{env!r} has no cfg.ctrl_dt_s: not an InspectSurfaceEnv")
    if "ctrl_dt_s" in options:
        raise ActionError("for_env takes ctrl_dt_s from the env; do not pass it")
    return float(dt)


@runtime_checkable
class Policy(Protocol):
    """Anything that maps an observation to an action: ``a = pi(o)``.

    ``act`` returns a float32 (6,) action in [-1, 1] (see the module docstring); ``reset`` is
    called at the start of every episode and clears any internal state.
    """

    def act(self, observation: Observation) -> NDArray[np.float32]: ...

    def reset(self) -> None: ...


class AdmittancePolicy:
    """The paper's controller (``AdmittanceController``) as a ``Policy`` for the env.

    Per call: error ``e`` = ``observation["error_cam"]`` [rad, camera frame], operator command
    ``observation["operator_cmd"]`` (6,) [m/s, rad/s, camera frame]; one controller step of
    ``ctrl_dt_s``; the twist scaled into the action space.

    Error rate ``e'``: ``"model"`` (default) uses ``-w`` of the last command, exact under ideal
    execution and free of noise; a finite difference of the perceived error multiplies the
    normal's jitter by ``1 / ctrl_dt_s`` (30x at 30 Hz) before the D-gain sees it. ``"difference"``
    uses ``(e_k - e_{k-1}) / ctrl_dt_s`` (the model rate on the first valid sample); prefer
    ``negative_k2="clamp"`` with it. In the ideal 1-DOF loop both are identical.

    Perception dropout (``perception_valid`` = 0): no alignment torque, so the tilt rate decays
    passively (time constant ``I_A / b``, 0.59 s nominal); the stale error is never acted on,
    and operator motion continues. ``reset()`` puts the sphere at rest (every episode).
    """

    def __init__(
        self,
        config: AdmittanceConfig | None = None,
        ctrl_dt_s: float = 1.0 / 30.0,
        linear_scale_mps: float = ACTION_LINEAR_SCALE_MPS,
        angular_scale_radps: float = ACTION_ANGULAR_SCALE_RADPS,
        error_rate: ErrorRate = "model",
    ) -> None:
        for name, value in (
            ("ctrl_dt_s", ctrl_dt_s),
            ("linear_scale_mps", linear_scale_mps),
            ("angular_scale_radps", angular_scale_radps),
        ):
            require(math.isfinite(value) and value > 0, f"{name} must be > 0, got {value!r}")
        require(
            error_rate in ("model", "difference"),
            f"error_rate must be 'model' or 'difference', got {error_rate!r}",
        )
        self.controller = AdmittanceController(config)
        self.ctrl_dt_s = float(ctrl_dt_s)
        self.error_rate: ErrorRate = error_rate
        self._inv_scale = 1.0 / np.array([linear_scale_mps] * 3 + [angular_scale_radps] * 3)
        self.last_output: ControllerOutput | None = None
        self._prev_error: NDArray[np.float64] | None = None

    @classmethod
    def for_env(cls, env: Any, config: AdmittanceConfig | None = None, **options: Any):
        """The policy for ``env`` (an ``InspectSurfaceEnv``, wrapped or not), at the env's
        control period ``env.unwrapped.cfg.ctrl_dt_s`` [s], so a 60 or 90 Hz env is not driven
        by a 30 Hz law; ``options`` as for the constructor (``ctrl_dt_s`` excepted)."""
        return cls(config, env_ctrl_dt_s(env, options), **options)

    @property
    def config(self) -> AdmittanceConfig:
        return self.controller.config

    def reset(self) -> None:
        """Start an episode: sphere at rest, no previous error, no last output."""
        self.controller.reset()
        self.last_output = None
        self._prev_error = None

    def act(self, observation: Observation) -> NDArray[np.float32]:
        """Action (6,) float32 in [-1, 1] for ``observation`` (keys: ``REQUIRED_KEYS``)."""
        missing = [k for k in REQUIRED_KEYS if k not in observation]
        if missing:
            raise ActionError(
                f"observation lacks {missing}; AdmittancePolicy needs {REQUIRED_KEYS}"
            )
        valid = float(np.asarray(observation["perception_valid"]).reshape(-1)[0]) > 0.5
        if valid:
            error = np.asarray(observation["error_cam"], dtype=float)
            rate = self._error_rate(error)
        else:  # no torque: never act on a stale error; the tilt coasts down
            error = rate = np.zeros(3)
        out = self.controller.step(error, rate, observation["operator_cmd"], self.ctrl_dt_s)
        self._prev_error = error.copy() if valid else None
        self.last_output = out
        return np.clip(out.twist_cam * self._inv_scale, -1.0, 1.0).astype(np.float32)

    def _error_rate(self, error: NDArray[np.float64]) -> NDArray[np.float64]:
        if self.error_rate == "model" or self._prev_error is None:
            return self.controller.model_error_rate_cam()
        return (error - self._prev_error) / self.ctrl_dt_s
