"""Configuration of ``InspectSurfaceEnv``: one frozen dataclass, presets, reward weights.

``EnvConfig`` holds the scene's fields and nested groups, each a frozen config of its own:
``servo`` (:class:`ServoOptions`), ``depth_noise`` (:class:`NoiseOptions`), ``observation``
(:class:`ObservationOptions`), ``sensing`` (:class:`SensingOptions`), ``operator``,
``perception`` (the estimator's) and ``reward``. :func:`make_config` (what ``gym.make`` and
``InspectSurfaceEnv(**options)`` call) takes fields, groups (a config, or a mapping of its
fields merged onto the preset's) and the flat keys of ``FLAT_KEYS`` that predate the groups
(``noise="ideal"``, ``servo_gain=(0.9, 1.1)``, ...), which also read through as properties
(``cfg.noise``); :func:`replace_config` changes a built config by the same keys. Unknown keys
are refused with the valid ones; a flat key that disagrees with its group given in the same
call is refused.

Adding an option (one declaration; validation, the CLIs and the sweep read it):

1. Declare it where it belongs, in a group or in ``EnvConfig``, with its range::

       depth_obs_px: int | None = option(
           None, help="side of the observed depth image", units="px", low=8, high=424,
           integer=True, optional=True,
       )

   :func:`~inspect_env.core.config.option` takes ``help``, ``units``, ``low``/``high``
   (``low_open``), ``integer``, ``choices`` (a typed choice: a ``Literal`` and its tuple from
   ``get_args``, as ``Estimator``/``ESTIMATORS`` below), ``pair`` (a ``(lo, hi)`` range drawn
   per episode), ``optional`` (``None`` valid) and ``flag`` (its CLI flag, else ``--name``).
   ``check_options`` in ``__post_init__`` checks the range; a value that is neither a number, a
   pair nor a choice (a (w, h) size, say) is declared with ``help`` only, and it and checks
   across fields go in a small ``_check_<topic>(self)`` helper called from ``__post_init__``.
   Keep new fields in their own block (a comment naming the feature), so parallel additions
   merge as separate hunks.
2. A command line that offers it: ``add_env_options(parser, "depth_obs_px")`` and
   ``env_overrides(args, "depth_obs_px")`` (:mod:`inspect_env.envs.cli_options`).
3. A sweep over it: one ``declared("env", "depth_obs_px")`` line in
   ``evaluation/sweep_params.py`` (with a narrower range and why, if the valid one is too wide).
4. A new group: a frozen dataclass whose ``__post_init__`` calls ``check_options``, a field
   ``name: Group = field(default_factory=Group)`` on ``EnvConfig`` and an entry in ``GROUPS``
   (so a mapping is accepted); flat aliases only for keys that already exist.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

from inspect_env.core.config import (
    Option,
    check_keys,
    check_options,
    from_mapping,
    option,
    options_of,
    require,
)
from inspect_env.core.constants import CONTROLLER_PERIOD_S
from inspect_env.core.errors import ConfigError
from inspect_env.core.task import CTRL_RATES_HZ, TASK, TaskSpec
from inspect_env.perception.estimator import PerceptionConfig
from inspect_env.scene.operators import OperatorConfig
from inspect_env.scene.part import PART_NORMALS, PART_UNITS
from inspect_env.scene.surfaces import SURFACE_KINDS, SURFACE_REGISTRY
from inspect_env.sensing.depth_noise import NOISE_PRESETS
from inspect_env.sensing.raycast import RAYCAST_METHODS

DEPTH_OBS_SOURCES = ("render", "raycast")  # the image env's depth observation

# The typed choices: each ``Literal`` is the field's type, its tuple the valid values.
Preset = Literal["paper", "randomised"]
PRESETS: tuple[Preset, ...] = get_args(Preset)
Estimator = Literal["raw", "fused"]
ESTIMATORS: tuple[Estimator, ...] = get_args(Estimator)
PerceptionModel = Literal["pipeline", "surrogate"]
PERCEPTION_MODELS: tuple[PerceptionModel, ...] = get_args(PerceptionModel)
DepthSource = Literal["auto", "render", "raycast"]
DEPTH_SOURCES: tuple[DepthSource, ...] = get_args(DepthSource)

__all__ = [
    "CTRL_RATES_HZ",
    "DEPTH_SOURCES",
    "ESTIMATORS",
    "PERCEPTION_MODELS",
    "PRESETS",
    "FLAT_KEYS",
    "GROUPS",
    "EnvConfig",
    "NoiseOptions",
    "ObservationOptions",
    "RewardWeights",
    "SensingOptions",
    "ServoOptions",
    "declared_field",
    "declared_option",
    "make_config",
    "paper_overrides",
    "replace_config",
]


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

    ``below_band`` (0 by default, issue 26 item 4): ``in_band`` is flat inside the band, so a
    policy is paid the same at 0.99 deg as at 0.1 deg and nothing pushes a borderline scene
    further in. The term ``below_band`` is ``clip((1 - e) / (1 - 0.2), 0, 1)`` of the true
    error ``e`` [deg] (``inspect_env.envs.rewards.BELOW_BAND_FLOOR_DEG``): 0 at the band's
    edge, 1 at 0.2 deg and under (about the perception's noise floor, where further precision
    cannot be seen). With its weight 0 the term is left out of ``info["reward_terms"]``.
    """

    alignment_deg: float = -0.02
    in_band: float = 1.0
    terminated: float = -100.0
    action_effort: float = -0.01
    speed_violation: float = -50.0
    standoff: float = -5.0
    operator_tracking: float = -1.0
    # --- below the band (issue 26 item 4): off by default, so the ids' reward is unchanged ---
    below_band: float = option(
        0.0, help="weight of the below-band term (0 at the 1 deg band's edge, rising linearly "
        "to 1 at 0.2 deg true error and under): pays for a final error well inside the band",
        low=0.0, high=100.0,
    )  # fmt: skip

    def __post_init__(self) -> None:
        check_options(self)


# --- nested option groups (each a frozen config; flat gym.make keys map into them, FLAT_KEYS) -
@dataclass(frozen=True)
class ServoOptions:
    """The simulated speedL servo, drawn per episode (``scene.episode``): latency and tracking
    gain as ``(lo, hi)`` ranges, the acceleration ``a`` of every ``speedL``."""

    latency_s: tuple[float, float] = option(
        (0.0, 0.02), help="speedL servo latency", units="s", low=0.0, high=0.2, pair=True
    )
    gain: tuple[float, float] = option(
        (0.95, 1.05), help="speedL servo gain", low=0.5, high=1.5, pair=True
    )
    acceleration: float = option(
        1.0, help="speedL acceleration a", units="m/s^2, rad/s^2", low=0.0, low_open=True
    )

    def __post_init__(self) -> None:
        check_options(self, names=_flat_names("servo"))


@dataclass(frozen=True)
class NoiseOptions:
    """The camera's depth error model: a preset of ``sensing.depth_noise``, its random error
    terms' scales drawn per episode (``randomise``), all times ``scale``."""

    preset: str = option(
        "d405", help="camera depth error model (d405-no-systematic: without the per-episode "
        "calibration error, for ablations)", choices=tuple(NOISE_PRESETS), flag="--noise",
    )  # fmt: skip
    randomise: bool = option(True, help="scale each error term by U(0.5, 1.5) per episode")
    # the axial, correlated, systematic, flying-pixel and hole scales, after the episode draw
    scale: float = option(1.0, help="multiplies the random depth error terms", low=0.0, high=10.0)

    def __post_init__(self) -> None:
        check_options(self, names=_flat_names("depth_noise"))


@dataclass(frozen=True)
class ObservationOptions:
    """What the policy observes and where the perception's depth comes from."""

    include_depth: bool = option(True, help="the depth image in the observation")
    depth_source: DepthSource = option(
        "auto", help="depth of the perception: the full-frame render, the ray-cast ROI (fast) "
        "or auto (ray cast unless the image is observed)", choices=DEPTH_SOURCES,
    )  # fmt: skip

    def __post_init__(self) -> None:
        # include_depth with depth_source "raycast" is EnvConfig's to refuse: it is right with
        # depth_obs_source "raycast" (the observation ray-cast too)
        check_options(self, names=_flat_names("observation"))


@dataclass(frozen=True)
class SensingOptions:
    """How the surface normal is estimated: the perception model and the estimator."""

    model: PerceptionModel = option(
        "pipeline", help="depth (rendered or ray-cast) + estimator (pipeline) or the fast "
        "stand-in of inspect_env.sensing.surrogate (surrogate, image-free only)",
        choices=PERCEPTION_MODELS, flag="--perception",
    )  # fmt: skip
    estimator: Estimator = option(
        "raw", help="per-frame normal estimates (raw) or the base-frame fused estimate "
        "(inspect_env.perception.fusion)", choices=ESTIMATORS, flag="--estimator",
    )  # fmt: skip

    def __post_init__(self) -> None:
        check_options(self, names=_flat_names("sensing"))


GROUPS: dict[str, type] = {
    "servo": ServoOptions,
    "depth_noise": NoiseOptions,
    "observation": ObservationOptions,
    "sensing": SensingOptions,
    "operator": OperatorConfig,
    "perception": PerceptionConfig,
    "reward": RewardWeights,
}
# The flat gym.make keywords (as before the groups) -> (group, field): accepted by make_config
# and readable as properties of EnvConfig.
FLAT_KEYS: dict[str, tuple[str, str]] = {
    "servo_latency_s": ("servo", "latency_s"),
    "servo_gain": ("servo", "gain"),
    "servo_acceleration": ("servo", "acceleration"),
    "noise": ("depth_noise", "preset"),
    "randomise_noise": ("depth_noise", "randomise"),
    "noise_scale": ("depth_noise", "scale"),
    "include_depth": ("observation", "include_depth"),
    "depth_source": ("observation", "depth_source"),
    "perception_model": ("sensing", "model"),
    "estimator": ("sensing", "estimator"),
}


def _flat_names(group: str) -> dict[str, str]:
    """Field -> flat key of ``group``: its errors name the key a user most likely typed."""
    return {sub: flat for flat, (g, sub) in FLAT_KEYS.items() if g == group}


@dataclass(frozen=True)
class EnvConfig:
    """Everything an episode depends on. Presets: ``paper`` (flat plane, the paper's set-up)
    and ``randomised`` (every surface kind, camera error terms, servo and mount errors).

    Each field declared with :func:`~inspect_env.core.config.option` carries its range, units
    and help; ``__post_init__`` checks them (``check_options``), the CLIs offer them
    (``cli_options``) and the sweep takes its ranges from them (module docstring).
    """

    preset: Preset = option("randomised", help="scene preset", choices=PRESETS)
    surface_kinds: tuple[str, ...] = SURFACE_KINDS
    plane_tilt_deg: tuple[float, float] = option(
        (0.0, 60.0), help="plane tilt", units="deg", low=0.0, high=75.0, pair=True
    )
    radius_m: tuple[float, float] | None = option(
        None, help="curved kinds' radius range (None: each kind's own)", units="m", low=0.02,
        high=2.0, pair=True, optional=True,
    )  # fmt: skip
    initial_error_deg: tuple[float, float] = option(
        (5.0, 45.0), help="start error", units="deg", low=0.0, high=80.0,
        pair=True,
    )  # fmt: skip
    roll_deg: tuple[float, float] = option(
        (-30.0, 30.0), help="camera roll", units="deg", pair=True
    )
    anchor_jitter_m: float = option(
        0.06, help="jitter of the surface anchor", units="m", low=0.0, high=0.2
    )
    standoff_m: float = TASK.standoff_m  # the task's (core.task), here and in .task
    ctrl_hz: int = TASK.ctrl_hz  # valid: CTRL_RATES_HZ (TaskSpec checks it)
    sim_dt_s: float = option(
        0.002, help="physics step", units="s", low=0.0, high=CONTROLLER_PERIOD_S, low_open=True
    )
    perception_latency_frames: int = option(
        1, help="frames between capture and estimate", low=0, integer=True
    )
    resolution: tuple[int, int] = (424, 240)
    mount_error_deg: float = option(
        0.3, help="camera-mount rotation error unknown to the controller", units="deg", low=0.0,
        high=10.0,
    )  # fmt: skip
    mount_error_m: float = option(
        0.002, help="camera-mount offset error unknown to the controller", units="m", low=0.0,
        high=0.05,
    )  # fmt: skip
    v_max_mps: float = TASK.v_max_mps  # camera speed limit (speed_violation term)
    servo: ServoOptions = field(default_factory=ServoOptions)
    depth_noise: NoiseOptions = field(default_factory=NoiseOptions)
    observation: ObservationOptions = field(default_factory=ObservationOptions)
    sensing: SensingOptions = field(default_factory=SensingOptions)
    operator: OperatorConfig = field(default_factory=OperatorConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)  # the estimator's
    lost_view_timeout_s: float = option(
        1.0, help="time without a view of the surface that ends the episode", units="s",
        low=0.0, high=math.inf, low_open=True,
    )  # fmt: skip
    terminate_on_lost_view: bool = True
    workspace_m: tuple[tuple[float, float], ...] = TASK.workspace_m
    reward: RewardWeights = field(default_factory=RewardWeights)
    # --- speed options (issue 24; their pairing checked in _check_speed_options) --------------
    raycast_method: str = option(
        "mujoco", help="the image-free pipeline's ROI ray cast: mujoco (mj_multiRay) or analytic "
        "(closed forms, Newton steps on the smooth height field: inspect_env.sensing.analytic_ray)",
        choices=RAYCAST_METHODS,
    )  # fmt: skip
    depth_obs_source: str = option(
        "render", help="the image env's depth observation: render (the rendered frame, "
        "decimated) or raycast (only its pixels ray-cast, perception on the ray-cast ROI)",
        choices=DEPTH_OBS_SOURCES,
    )  # fmt: skip
    # --- a part given as a mesh file (issue 23; inspect_env.scene.part, part_start) ----------
    # Declared options (their flags: cli_options.add_part_arguments); part is normalised to a
    # tuple of path strings and checked in _check_part_options.
    part: tuple[str, ...] = option(
        (), help="mesh files (STL, OBJ, PLY), one drawn per episode instead of surface_kinds",
    )  # fmt: skip
    part_units: str = option(
        "m", help="units of the part files' coordinates (CAD exports are often mm)",
        choices=tuple(PART_UNITS),
    )  # fmt: skip
    part_scale: float = option(
        1.0, help="scale the part by this on top of its units", low=0.0, low_open=True,
        high=math.inf,
    )  # fmt: skip
    part_normals: str = option(
        "auto", help="truth normals: auto (smooth, sharp at creases), smooth or faceted",
        choices=PART_NORMALS,
    )  # fmt: skip
    part_yaw_deg: tuple[float, float] = option(
        (-180.0, 180.0), help="part yaw about the world vertical", units="deg", low=-360.0,
        high=360.0, pair=True,
    )  # fmt: skip
    part_tilt_deg: tuple[float, float] = option(
        (0.0, 10.0), help="part tilt away from the file's +z up", units="deg", low=0.0,
        high=90.0, pair=True,
    )  # fmt: skip
    part_jitter_m: float = option(
        0.05, help="jitter of the part's centre in x, y", units="m", low=0.0, high=0.3
    )
    part_scan_margin_m: float = option(
        0.0, help="part around a start that the optical axis must find", units="m", low=0.0,
        high=0.5,
    )  # fmt: skip
    part_scan_turn_frac: float = option(
        0.0, help="cap a scanning operator's speed on a part so the normal under the axis turns "
        "at most this fraction of the law's rotation limit v_max / standoff (0: no cap)",
        low=0.0, high=1.0,
    )  # fmt: skip
    part_scan_lookahead_m: float = option(
        0.0, help="a scanning operator on a part turns around where the optical axis, this far "
        "ahead, leaves the inspectable surface (the start sampler's rules; holds where both "
        "ways do; 0: never)", units="m", low=0.0, high=0.2,
    )  # fmt: skip

    # --- calibration (issue 25; inspect_env.envs.calibration_file) ---------------------------
    # A calibration file (inspect-env calibrate ... --out FILE): its servo block replaces the
    # episode's servo latency / gain draws (and adds its time constant), its depth terms go on
    # top of the noise preset. None: the scenario's own distributions.
    calibration: str | None = option(
        None, help="play the servo and depth error terms of this calibration file (inspect-env "
        "calibrate ... --out FILE) instead of the scenario's draws; results record its path "
        "and SHA-256", optional=True, path=True,
    )  # fmt: skip

    def __post_init__(self) -> None:
        _check_part_options(self)
        _check_calibration(self.calibration)
        for group, cls in GROUPS.items():
            require(isinstance(getattr(self, group), cls),
                    f"{group} must be a {cls.__name__} (or a mapping of its fields), "
                    f"got {type(getattr(self, group)).__name__}")  # fmt: skip
        check_options(self)
        _check_speed_options(self)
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
        if self.include_depth and self.depth_source == "raycast" and not self._obs_raycast:
            raise ConfigError(
                "include_depth needs the full frame: use depth_source 'render' or 'auto'"
            )
        if self.include_depth and self.perception_model == "surrogate":
            raise ConfigError(
                "perception_model 'surrogate' makes no depth image: use include_depth=False"
            )

    # The flat spellings, read through to the groups (FLAT_KEYS).
    servo_latency_s = property(lambda self: self.servo.latency_s)
    servo_gain = property(lambda self: self.servo.gain)
    servo_acceleration = property(lambda self: self.servo.acceleration)
    noise = property(lambda self: self.depth_noise.preset)
    randomise_noise = property(lambda self: self.depth_noise.randomise)
    noise_scale = property(lambda self: self.depth_noise.scale)
    include_depth = property(lambda self: self.observation.include_depth)
    depth_source = property(lambda self: self.observation.depth_source)
    perception_model = property(lambda self: self.sensing.model)
    estimator = property(lambda self: self.sensing.estimator)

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
    def _obs_raycast(self) -> bool:
        return self.include_depth and self.depth_obs_source == "raycast"

    @property
    def uses_raycast(self) -> bool:
        return self.depth_source == "raycast" or (
            self.depth_source == "auto" and (not self.include_depth or self._obs_raycast)
        )

    @property
    def depth_source_resolved(self) -> str:
        """The sensor's source: ``surrogate``, ``raycast`` (ROI only) or ``render``."""
        if self.perception_model == "surrogate":
            return "surrogate"
        return "raycast" if self.uses_raycast else "render"


def _check_part_options(cfg: EnvConfig) -> None:
    """Normalise ``part`` to a tuple of path strings (one file may be given bare); the other
    part options' ranges are declared (``check_options``); the files themselves are read by
    the env (``inspect_env.scene.part.load_part``)."""
    from pathlib import Path

    part = cfg.part
    if isinstance(part, str | Path):
        part = (part,)
    require(
        isinstance(part, tuple | list) and all(isinstance(p, str | Path) for p in part),
        f"part must be a mesh file or a list of them, got {cfg.part!r}",
    )
    object.__setattr__(cfg, "part", tuple(str(p) for p in part))


def _groups_built(kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """Constructor keywords with the flat keys moved into their groups and group mappings
    built into group configs (on the group's defaults)."""
    out = nest(kwargs)
    for group, cls in GROUPS.items():
        if isinstance(out.get(group), Mapping):
            out[group] = from_mapping(cls, out[group])
    return out


def _init_with_flat_keys(init: Any) -> Any:
    """``EnvConfig(...)`` takes the flat keys and group mappings too, as ``make_config`` does
    (``EnvConfig(include_depth=False)`` predates the groups)."""

    @functools.wraps(init)
    def __init__(self: EnvConfig, *args: Any, **kwargs: Any) -> None:
        init(self, *args, **_groups_built(kwargs))

    return __init__


EnvConfig.__init__ = _init_with_flat_keys(EnvConfig.__init__)  # type: ignore[method-assign]


def _check_calibration(path: Any) -> None:
    """``calibration`` must be None or a readable calibration file (``ConfigError`` says why)."""
    if path is None:
        return
    if not isinstance(path, str | os.PathLike):
        raise ConfigError(f"calibration must be a file path, got {path!r}")
    from inspect_env.envs.calibration_file import load_calibration

    load_calibration(path)


def _check_speed_options(cfg: EnvConfig) -> None:
    """The speed options' pairing (their choices are declared, ``check_options``)."""
    if cfg.depth_obs_source == "raycast" and cfg.depth_source == "render":
        raise ConfigError(
            "depth_obs_source 'raycast' renders nothing: use depth_source 'auto' or 'raycast'"
        )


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
    """An ``EnvConfig`` of ``preset`` with ``options`` on top: fields, groups (a config or a
    mapping of its fields, merged onto the preset's) and the flat keys of ``FLAT_KEYS``.
    Unknown keys are refused with the valid ones; so is a flat key that disagrees with its
    group given in the same call (``noise="ideal", depth_noise={"preset": "d405"}``)."""
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; valid: {', '.join(PRESETS)}")
    unknown = sorted(k for k in options if k not in FIELDS and k not in FLAT_KEYS)
    if unknown:
        raise ConfigError(
            f"unknown EnvConfig option(s) {unknown}; valid options: {', '.join(FIELDS)}; "
            f"flat keys: {', '.join(FLAT_KEYS)}"
        )
    base = nest(paper_overrides()) if preset == "paper" else {}
    merged: dict[str, Any] = {**base, "preset": preset}
    for key, value in nest(options).items():
        if key in GROUPS and isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = {**merged[key], **value}
        else:
            merged[key] = value
    for group, cls in GROUPS.items():
        if isinstance(merged.get(group), Mapping):
            merged[group] = from_mapping(cls, merged[group])
    return from_mapping(EnvConfig, merged)


def replace_config(cfg: EnvConfig, **changes: Any) -> EnvConfig:
    """``cfg`` with ``changes``: fields, groups (a config replaces one, a mapping changes some
    of its fields) and flat keys, checked as :func:`make_config` checks them
    (``dataclasses.replace`` knows the fields only, not the flat keys)."""
    unknown = sorted(k for k in changes if k not in FIELDS and k not in FLAT_KEYS)
    if unknown:
        raise ConfigError(f"unknown EnvConfig option(s) {unknown}; valid options: "
                          f"{', '.join(FIELDS)}; flat keys: {', '.join(FLAT_KEYS)}")  # fmt: skip
    nested = nest(changes)
    for group, cls in GROUPS.items():
        if isinstance(nested.get(group), Mapping):
            check_keys(cls, nested[group])
            nested[group] = dataclasses.replace(getattr(cfg, group), **nested[group])
    return dataclasses.replace(cfg, **nested)


def nest(options: Mapping[str, Any]) -> dict[str, Any]:
    """``options`` with each flat key moved into its group (as a mapping, or checked against
    a group config given too); ``ConfigError`` where a flat key and its group disagree."""
    out = {k: v for k, v in options.items() if k not in FLAT_KEYS}
    for key, value in options.items():
        if key not in FLAT_KEYS:
            continue
        group, sub = FLAT_KEYS[key]
        given = out.get(group)
        if given is None:
            out[group] = {sub: value}
            continue
        has = sub in given if isinstance(given, Mapping) else hasattr(given, sub)
        other = (given[sub] if isinstance(given, Mapping) else getattr(given, sub)) if has else None
        if has and other != value:
            raise ConfigError(
                f"{key}={value!r} disagrees with {group}.{sub}={other!r} given too: "
                "give one of them"
            )
        if isinstance(given, Mapping):
            out[group] = {**given, sub: value}
    return out


FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(EnvConfig))


def declared_field(name: str) -> dataclasses.Field:
    """The declared field of ``EnvConfig`` named ``name``: a field, a flat key
    (``noise_scale``) or a dotted group field (``operator.speed_mps``); ``ConfigError`` lists
    the declared ones."""
    group, sub = FLAT_KEYS.get(name, name.partition(".")[::2])  # type: ignore[misc]
    cls, key = (GROUPS[group], sub) if sub and group in GROUPS else (EnvConfig, name)
    found = {f.name: f for f in dataclasses.fields(cls) if "option" in f.metadata}
    if key not in found:
        valid = [*options_of(EnvConfig), *FLAT_KEYS]
        raise ConfigError(f"no declared EnvConfig option {name!r}; valid: {', '.join(valid)}")
    return found[key]


def declared_option(name: str) -> Option:
    """The :class:`~inspect_env.core.config.Option` of :func:`declared_field` ``name``."""
    return declared_field(name).metadata["option"]
