"""Configuration of ``InspectSurfaceEnv``: one frozen dataclass, presets, reward weights."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any

from inspect_env.core.config import from_mapping, require
from inspect_env.core.constants import CONTROLLER_PERIOD_S
from inspect_env.core.errors import ConfigError
from inspect_env.core.task import CTRL_RATES_HZ, TASK, TaskSpec
from inspect_env.perception.estimator import PerceptionConfig
from inspect_env.scene.operators import OperatorConfig
from inspect_env.scene.surfaces import SURFACE_KINDS, SURFACE_REGISTRY
from inspect_env.sensing.depth_noise import NOISE_PRESETS

PRESETS = ("paper", "randomised")
__all__ = ["CTRL_RATES_HZ", "EnvConfig", "RewardWeights", "make_config", "paper_overrides"]


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the named reward terms (``info["reward_terms"]`` holds the unscaled terms).

    reward = sum(weight[k] * term[k]); terms: ``alignment_deg`` true error [deg] (90 when the
    optical axis misses the surface), ``in_band`` 1 if the true error is within the 1 deg
    convergence band, ``terminated`` 1 on the step that ends the episode (collision, lost view,
    joint limit, workspace exit; never on truncation), ``action_effort`` |a|^2,
    ``speed_violation`` camera speed above v_max [m/s], ``standoff`` |distance to surface along
    the axis - standoff| [m], ``operator_tracking`` |executed - commanded operator motion| [m/s]
    (roll scaled by standoff).

    Why these defaults (issue 14; see :mod:`inspect_env.envs.rewards`): ``in_band`` pays for what
    the harness judges (convergence time, success); ``terminated`` makes ending early cost more than
    any continuation; ``alignment_deg`` at -0.02 keeps a step's reward within about [-2, 1]
    (it was -0.1, -4.5 per step at 45 deg, with a free termination). ``operator_tracking`` was
    -10: the orbit about the pivot itself moves the camera sideways (|v| = d |w|), so at v_max
    it cost 1 per step, as much as being aligned earns, and paid the policy to converge slowly;
    at -1 it still penalises lateral drift without outweighing the task.
    """

    alignment_deg: float = -0.02
    in_band: float = 1.0
    terminated: float = -100.0
    action_effort: float = -0.01
    speed_violation: float = -50.0
    standoff: float = -5.0
    operator_tracking: float = -1.0


def _require_range(name: str, value: Any, low: float = -math.inf, high: float = math.inf) -> None:
    """``value`` is a (lo, hi) pair of numbers with low <= lo <= hi <= high, or ConfigError."""
    ok = (
        isinstance(value, tuple | list)
        and len(value) == 2
        and all(isinstance(v, int | float) and math.isfinite(v) for v in value)
    )
    require(ok, f"{name} must be a (low, high) pair of numbers, got {value!r}")
    require(
        low <= value[0] <= value[1] <= high,
        f"{name} must satisfy {low} <= low <= high <= {high}, got {tuple(value)}",
    )


@dataclass(frozen=True)
class EnvConfig:
    """Everything an episode depends on. Presets: ``paper`` (flat plane, the paper's set-up)
    and ``randomised`` (every surface kind, camera error terms, servo and mount errors)."""

    preset: str = "randomised"
    surface_kinds: tuple[str, ...] = SURFACE_KINDS
    plane_tilt_deg: tuple[float, float] = (0.0, 60.0)
    radius_m: tuple[float, float] | None = None  # curved kinds' radius range (None: theirs)
    initial_error_deg: tuple[float, float] = (5.0, 45.0)
    roll_deg: tuple[float, float] = (-30.0, 30.0)
    anchor_jitter_m: float = 0.06
    standoff_m: float = TASK.standoff_m  # the task's (core.task), here and in .task
    ctrl_hz: int = TASK.ctrl_hz
    sim_dt_s: float = 0.002
    perception_latency_frames: int = 1
    resolution: tuple[int, int] = (424, 240)
    noise: str = "d405"
    randomise_noise: bool = True  # scale each error term by U(0.5, 1.5) per episode
    # multiplies the scales of the random error terms (axial, correlated, systematic, flying
    # pixels, holes) on top of the preset and the per-episode draw; for sweeps of sensor quality
    noise_scale: float = 1.0
    servo_latency_s: tuple[float, float] = (0.0, 0.02)
    servo_gain: tuple[float, float] = (0.95, 1.05)
    mount_error_deg: float = 0.3  # camera-mount rotation error unknown to the controller
    mount_error_m: float = 0.002
    servo_acceleration: float = 1.0  # speedL a [m/s^2, rad/s^2]
    v_max_mps: float = TASK.v_max_mps  # camera speed limit (speed_violation term)
    include_depth: bool = True
    depth_source: str = "auto"  # "render" | "raycast" (ROI only, fast) | "auto"
    estimator: str = "raw"  # "raw" per-frame estimates | "fused" (inspect_env.perception.fusion)
    # "pipeline": depth (rendered or ray-cast) + estimate_normal; "surrogate": the fast stand-in
    # of inspect_env.sensing.surrogate (image-free only)
    perception_model: str = "pipeline"
    operator: OperatorConfig = field(default_factory=OperatorConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)  # the estimator's
    lost_view_timeout_s: float = 1.0
    terminate_on_lost_view: bool = True
    workspace_m: tuple[tuple[float, float], ...] = TASK.workspace_m
    reward: RewardWeights = field(default_factory=RewardWeights)
    # --- a part given as a mesh file (issue 23; inspect_env.scene.part, part_start) ----------
    # Mesh files (STL, OBJ, PLY), one drawn per episode instead of surface_kinds; () for none.
    part: tuple[str, ...] = ()
    part_units: str = "m"  # the files' units: m, mm or in
    part_scale: float = 1.0  # times the units
    part_normals: str = "auto"  # truth normals: auto (smooth, sharp at creases), smooth, faceted
    part_yaw_deg: tuple[float, float] = (-180.0, 180.0)  # about the world vertical
    part_tilt_deg: tuple[float, float] = (0.0, 10.0)  # away from the file's +z up
    part_jitter_m: float = 0.05  # of the part's centre in x, y
    part_scan_margin_m: float = 0.0  # room around a start the optical axis must find on the part

    # --- calibration (issue 25; inspect_env.envs.calibration_file) ---------------------------
    # A calibration file (inspect-env calibrate ... --out FILE): its servo block replaces the
    # episode's servo latency / gain draws (and adds its time constant), its depth terms go on
    # top of the noise preset. None: the scenario's own distributions.
    calibration: str | None = None

    def __post_init__(self) -> None:
        _check_part_options(self)
        _check_calibration(self.calibration)
        require(self.preset in PRESETS, f"preset must be one of {PRESETS}, got {self.preset!r}")
        for name in ("plane_tilt_deg", "initial_error_deg", "roll_deg"):
            _require_range(name, getattr(self, name))
        _require_range("servo_latency_s", self.servo_latency_s, low=0.0, high=0.2)
        _require_range("servo_gain", self.servo_gain, low=0.5, high=1.5)
        require(
            0 < self.sim_dt_s <= CONTROLLER_PERIOD_S,
            f"sim_dt_s must lie in (0, {CONTROLLER_PERIOD_S}] s (the UR servo period), "
            f"got {self.sim_dt_s!r}",
        )
        require(
            0 <= self.mount_error_deg <= 10,
            f"mount_error_deg must lie in [0, 10] deg, got {self.mount_error_deg!r}",
        )
        require(
            0 <= self.mount_error_m <= 0.05,
            f"mount_error_m must lie in [0, 0.05] m, got {self.mount_error_m!r}",
        )
        require(
            0 <= self.anchor_jitter_m <= 0.2,
            f"anchor_jitter_m must lie in [0, 0.2] m, got {self.anchor_jitter_m!r}",
        )
        require(
            math.isfinite(self.servo_acceleration) and self.servo_acceleration > 0,
            f"servo_acceleration must be > 0 m/s^2, got {self.servo_acceleration!r}",
        )
        self.task  # noqa: B018  (TaskSpec checks v_max, standoff, rate and workspace)
        kinds = self.surface_kinds
        require(
            isinstance(kinds, tuple | list),
            f"surface_kinds must be a tuple of names, e.g. ({kinds!r},); "
            f"valid: {', '.join(SURFACE_REGISTRY)}",
        )
        require(
            len(kinds) > 0, f"surface_kinds must not be empty; valid: {', '.join(SURFACE_REGISTRY)}"
        )
        bad = [k for k in kinds if k not in SURFACE_REGISTRY]
        require(not bad, f"unknown surface kinds {bad}; valid: {', '.join(SURFACE_REGISTRY)}")
        require(self.noise in NOISE_PRESETS, f"noise must be one of {tuple(NOISE_PRESETS)}")
        require(self.estimator in ("raw", "fused"), "estimator must be 'raw' or 'fused'")
        require(
            self.depth_source in ("auto", "render", "raycast"),
            "depth_source must be 'auto', 'render' or 'raycast'",
        )
        lo, hi = self.initial_error_deg
        require(
            0 <= lo <= hi <= 80, f"initial_error_deg must satisfy 0 <= lo <= hi <= 80, got {lo, hi}"
        )
        require(
            0 <= self.plane_tilt_deg[0] <= self.plane_tilt_deg[1] <= 75, "plane_tilt_deg in [0, 75]"
        )
        if self.radius_m is not None:
            r_lo, r_hi = self.radius_m
            require(
                0.02 <= r_lo <= r_hi <= 2.0,
                f"radius_m must be 0.02 <= lo <= hi <= 2 m, got {r_lo, r_hi}",
            )
        require(self.perception_latency_frames >= 0, "perception_latency_frames must be >= 0")
        require(
            isinstance(self.noise_scale, int | float) and 0 <= self.noise_scale <= 10,
            f"noise_scale must be a number in [0, 10], got {self.noise_scale!r}",
        )
        require(
            self.sim_dt_s > 0 and self.lost_view_timeout_s > 0, "sim_dt_s, lost_view_timeout_s > 0"
        )
        require(
            self.perception_model in ("pipeline", "surrogate"),
            f"perception_model must be 'pipeline' or 'surrogate', got {self.perception_model!r}",
        )
        if self.include_depth and self.perception_model == "surrogate":
            raise ConfigError(
                "perception_model 'surrogate' makes no depth image: use include_depth=False"
            )
        if self.include_depth and self.depth_source == "raycast":
            raise ConfigError(
                "include_depth needs the full frame: use depth_source 'render' or 'auto'"
            )

    @property
    def task(self) -> TaskSpec:
        """The task of this env (speed limit, standoff, rate, action scale, workspace)."""
        return TaskSpec(
            v_max_mps=self.v_max_mps,
            standoff_m=self.standoff_m,
            ctrl_hz=self.ctrl_hz,
            workspace_m=self.workspace_m,
        )

    @property
    def ctrl_dt_s(self) -> float:
        return 1.0 / self.ctrl_hz

    @property
    def uses_raycast(self) -> bool:
        return self.depth_source == "raycast" or (
            self.depth_source == "auto" and not self.include_depth
        )

    @property
    def depth_source_resolved(self) -> str:
        """The sensor's source: ``surrogate``, ``raycast`` (ROI only) or ``render``."""
        if self.perception_model == "surrogate":
            return "surrogate"
        return "raycast" if self.uses_raycast else "render"


def _check_part_options(cfg: EnvConfig) -> None:
    """Normalise ``part`` to a tuple of path strings and check the part options' ranges (the
    files themselves are read by the env: ``inspect_env.scene.part.load_part``)."""
    from pathlib import Path

    from inspect_env.scene.part import PART_NORMALS, PART_UNITS

    part = cfg.part
    if isinstance(part, str | Path):
        part = (part,)
    require(
        isinstance(part, tuple | list) and all(isinstance(p, str | Path) for p in part),
        f"part must be a mesh file or a list of them, got {cfg.part!r}",
    )
    object.__setattr__(cfg, "part", tuple(str(p) for p in part))
    require(cfg.part_units in PART_UNITS, f"part_units must be one of {tuple(PART_UNITS)}")
    require(
        isinstance(cfg.part_scale, int | float) and math.isfinite(cfg.part_scale)
        and cfg.part_scale > 0,
        f"part_scale must be a number > 0, got {cfg.part_scale!r}",
    )  # fmt: skip
    require(cfg.part_normals in PART_NORMALS, f"part_normals must be one of {PART_NORMALS}")
    _require_range("part_yaw_deg", cfg.part_yaw_deg, low=-360.0, high=360.0)
    _require_range("part_tilt_deg", cfg.part_tilt_deg, low=0.0, high=90.0)
    require(0 <= cfg.part_jitter_m <= 0.3, "part_jitter_m must lie in [0, 0.3] m")
    require(0 <= cfg.part_scan_margin_m <= 0.5, "part_scan_margin_m must lie in [0, 0.5] m")


def _check_calibration(path: Any) -> None:
    """``calibration`` must be None or a readable calibration file (``ConfigError`` says why)."""
    if path is None:
        return
    if not isinstance(path, str | os.PathLike):
        raise ConfigError(f"calibration must be a file path, got {path!r}")
    from inspect_env.envs.calibration_file import load_calibration

    load_calibration(path)


def paper_overrides() -> dict[str, Any]:
    """The paper's conditions: a flat horizontal plane, nominal hardware, no randomisation."""
    return {
        "surface_kinds": ("plane",),
        "plane_tilt_deg": (0.0, 0.0),
        "roll_deg": (0.0, 0.0),
        "anchor_jitter_m": 0.0,
        "randomise_noise": False,
        "servo_latency_s": (0.0, 0.0),
        "servo_gain": (1.0, 1.0),
        "mount_error_deg": 0.0,
        "mount_error_m": 0.0,
    }


def make_config(preset: str = "randomised", **options: Any) -> EnvConfig:
    """An ``EnvConfig`` of ``preset`` with ``options`` on top (unknown keys are rejected)."""
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; valid: {', '.join(PRESETS)}")
    base = paper_overrides() if preset == "paper" else {}
    if isinstance(options.get("operator"), dict):
        options["operator"] = from_mapping(OperatorConfig, options["operator"])
    if isinstance(options.get("reward"), dict):
        options["reward"] = from_mapping(RewardWeights, options["reward"])
    if isinstance(options.get("perception"), dict):
        options["perception"] = from_mapping(PerceptionConfig, options["perception"])
    return from_mapping(EnvConfig, {**base, "preset": preset}, **options)
