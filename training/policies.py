"""Saved stable-baselines3 models as :class:`inspect_env.controllers.policy.Policy` objects.

A trained policy is one file: ``<name>.zip`` (``model.save()``) with the run config
:mod:`inspect_env.training.train` writes (flags, versions, seed, and for a residual policy
``"residual": true``, ``"residual_scale"`` and the full ``"residual_config"``, so the residual
stack is rebuilt exactly) inside it as ``RUN_CONFIG_ENTRY``; the same config is also written
beside it as ``<name>.json`` for people to read. A ``<name>.json`` beside the zip takes
precedence (so a config can be edited without repacking); without either, a model is a plain
(non-residual) policy, and a model that observes ``base_action`` (a residual one) is refused
with a message naming the missing file. A model saved by ``python -m rl_zoo3.train`` with one
of our hyperparameter files has its run config built from the ``config.yml`` and ``args.yml``
rl-zoo3 leaves beside it (``ENV.zip`` and ``ENV/``). A run config with ``"policy_io"``
(``inspect-env train --config FILE.yml``) is a model behind
:class:`inspect_env.training.policy_io.PolicyIO`: its observation is that module's scaled
vector and its action the direct or residual map of the same config, rebuilt here from the JSON.

Loading refuses, with :class:`ModelError` saying what does not match: a missing file, a file that
is not a stable-baselines3 zip, an unreadable run config, and a model whose observation or action
space differs from the one the current env layout (:mod:`inspect_env.envs.observation`) and the run
config give (keys, shapes, bounds).

A stable-baselines3 zip holds pickled objects: loading one runs code from the file. So the
readable part of it (the JSON ``data`` entry: the policy class's module, the spaces' printed
forms) is checked against the run config and the env layout first
(:func:`check_record_before_unpickling`), and a file that disagrees is refused before anything
is unpickled. That catches a wrong or mixed-up file, not a malicious one: load only files you
trust.
"""

from __future__ import annotations

import importlib
import json
import re
import warnings
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from inspect_env.controllers.admittance import AdmittanceConfig
from inspect_env.controllers.named import NAMED_CONTROLLERS, controller_maker
from inspect_env.controllers.policy import Policy
from inspect_env.core.errors import ConfigError, EnvVersionWarning, InspectEnvError, ModelError
from inspect_env.core.extras import require
from inspect_env.envs.observation import ObservationConfig, observation_space
from inspect_env.envs.registration import env_id as registered_id
from inspect_env.envs.registration import version_mismatch
from inspect_env.training.policy_io import (
    DEPTH_KEY,
    PolicyIOConfig,
    direct_action,
    pixels_observation,
    policy_observation,
    residual_action,
)
from inspect_env.training.policy_io import (
    observation_space as io_observation_space,
)
from inspect_env.training.residual import (
    BASE_KEY,
    ResidualConfig,
    base_policy,
    compose_action,
    residual_gate,
    residual_observation,
    residual_observation_space,
)
from inspect_env.training.zoo import zoo_run_config

ALGORITHMS = ("SAC", "PPO")
_ALGO_HINTS = (("clip_range", "PPO"), ("target_entropy", "SAC"))


@dataclass(frozen=True)
class LoadedModel:
    """A checked model: the SB3 object, its algorithm name, file, run config, residual config
    (None for a plain policy), whether it needs the depth image, and its
    :mod:`training.policy_io` interface (None: it takes the env's Dict observation)."""

    model: Any
    algorithm: str
    path: Path
    run_config: dict[str, Any]
    residual: ResidualConfig | None
    needs_image: bool
    io: PolicyIOConfig | None = None

    @property
    def env_id(self) -> str | None:
        """The env id the model was trained on, from its run config (None: not recorded)."""
        recorded = self.run_config.get("env_id")
        return str(recorded) if recorded is not None else None

    def env_options(self) -> tuple[tuple[str, Any], ...]:
        """The env options a pixels policy observes through, as its run config records them
        (``env``: ``depth_obs_source``, ``raycast_method``), for the harness to build the same
        observation; () for every other policy."""
        if self.io is None or self.io.mode != "pixels":
            return ()
        env = self.run_config.get("env") or {}
        return tuple(sorted((k, env[k]) for k in PIXELS_ENV_KEYS if k in env))

    def describe(self) -> dict[str, Any]:
        r, env = self.residual, self.env_options()
        return {
            "path": str(self.path),
            "algorithm": self.algorithm,
            "residual": r is not None,
            "residual_scale": None if r is None else r.scale,
            "interface": None if self.io is None else self.io.mode,
            "trained_on": self.env_id,
            **({"env": dict(env)} if env else {}),
        }


def warn_on_version(loaded: LoadedModel, env_id: str | None = None) -> str | None:
    """Warn (``EnvVersionWarning``) where ``loaded`` was trained on another version of its id
    than ``env_id`` (default: the current version of the id with or without the image, as
    the model needs it: what the harness and the bridge build); returns the message or None."""
    target = env_id if env_id is not None else registered_id(loaded.needs_image)
    message = version_mismatch(loaded.env_id, target)
    if message is not None:
        warnings.warn(f"{loaded.path}: {message}", EnvVersionWarning, stacklevel=2)
    return message


PIXELS_ENV_KEYS = ("depth_obs_source", "raycast_method")  # how a pixels policy's image is made
RUN_CONFIG_ENTRY = "inspect_env_run_config.json"  # the run config inside the model's zip


def run_config_path(model_path: Path) -> Path:
    """The run config beside ``model_path`` (``x.zip`` -> ``x.json``)."""
    return Path(model_path).with_suffix(".json")


def _parse_run_config(text: str | bytes, where: str) -> dict[str, Any]:
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise ModelError(f"run config {where} is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ModelError(f"run config {where} must hold a JSON object, got {type(data).__name__}")
    return data


def read_run_config(model_path: Path) -> dict[str, Any]:
    """The run config of ``model_path``: the ``.json`` beside it, else the copy inside the
    zip, else the settings ``rl_zoo3.train`` left beside it
    (:func:`inspect_env.training.zoo.zoo_run_config`), else {}; ``ModelError`` if unreadable."""
    path = run_config_path(model_path)
    if path.is_file():
        try:
            return _parse_run_config(path.read_text(), str(path))
        except OSError as exc:
            raise ModelError(f"run config {path} is not readable: {exc}") from None
    try:
        with zipfile.ZipFile(model_path) as z:
            text = z.read(RUN_CONFIG_ENTRY) if RUN_CONFIG_ENTRY in z.namelist() else None
    except (zipfile.BadZipFile, OSError):
        return {}  # _zip_data has already said what is wrong with the file
    if text is not None:
        return _parse_run_config(text, f"{model_path}:{RUN_CONFIG_ENTRY}")
    try:
        return zoo_run_config(model_path) or {}
    except ConfigError as exc:
        raise ModelError(str(exc)) from None


def embed_run_config(model_path: Path, run_config: Mapping[str, Any]) -> None:
    """Put ``run_config`` into the model's zip as ``RUN_CONFIG_ENTRY`` (replacing an older
    copy), so the zip alone rebuilds the policy. Written to a temporary file, then renamed."""
    model_path = Path(model_path)
    tmp = model_path.with_name(model_path.name + ".tmp")
    text = json.dumps(run_config, indent=2, default=str) + "\n"
    with zipfile.ZipFile(model_path) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            if item.filename != RUN_CONFIG_ENTRY:
                dst.writestr(item, src.read(item.filename))
        dst.writestr(RUN_CONFIG_ENTRY, text)
    tmp.replace(model_path)


def _zip_data(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ModelError(
            f"policy file {path} not found (expected the .zip written by "
            "inspect-env train / model.save())"
        )
    try:
        with zipfile.ZipFile(path) as z:
            return json.loads(z.read("data"))
    except (zipfile.BadZipFile, KeyError, ValueError, OSError) as exc:
        raise ModelError(
            f"policy file {path} is corrupt or not a stable-baselines3 model "
            f"(a zip with a 'data' entry): {exc}"
        ) from None


def _residual_of(run_config: Mapping[str, Any], path: Path) -> ResidualConfig | None:
    if not run_config.get("residual", False):
        return None
    try:
        return ResidualConfig.from_dict(run_config.get("residual_config", {}))
    except (InspectEnvError, TypeError) as exc:
        raise ModelError(f"{run_config_path(path)}: bad residual_config: {exc}") from None


def expected_spaces(
    residual: ResidualConfig | None, model_keys: list[str]
) -> tuple[gym.spaces.Dict, gym.spaces.Box]:
    """The observation and action spaces the current env layout gives such a model."""
    env_space = observation_space(ObservationConfig(include_depth="depth" in model_keys))
    if residual is None:
        keys = [k for k in model_keys if k in env_space.spaces] or list(env_space.spaces)
        obs = gym.spaces.Dict({k: env_space.spaces[k] for k in keys})
        return obs, gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
    b = residual.bound
    return (
        residual_observation_space(env_space, residual),
        gym.spaces.Box(-b, b, (6,), np.float32),
    )


def _box_mismatch(name: str, got: Any, want: Any) -> str | None:
    if not isinstance(got, gym.spaces.Box):
        return f"{name}: model has {got}, env gives {want}"
    if got.shape != want.shape:
        return f"{name}: model shape {got.shape}, env shape {want.shape}"
    if not (np.allclose(got.low, want.low) and np.allclose(got.high, want.high)):
        return (
            f"{name}: model bounds [{got.low.min()}, {got.high.max()}], "
            f"env bounds [{want.low.min()}, {want.high.max()}]"
        )
    return None


def space_mismatches(model: Any, obs: gym.spaces.Dict, act: gym.spaces.Box) -> list[str]:
    """Human-readable differences between a model's spaces and the expected ones ([] if none)."""
    got = model.observation_space
    if not isinstance(got, gym.spaces.Dict):
        keys = list(obs.spaces)
        return [f"observation: model takes {got}, the env gives a Dict with keys {keys}"]
    problems = []
    if extra := sorted(set(got.spaces) - set(obs.spaces)):
        problems.append(f"observation keys {extra} are in the model but not in the env layout")
    if missing := sorted(set(obs.spaces) - set(got.spaces)):
        problems.append(f"observation keys {missing} are in the env layout but not in the model")
    for key in sorted(set(got.spaces) & set(obs.spaces)):
        if msg := _box_mismatch(f"observation[{key!r}]", got.spaces[key], obs.spaces[key]):
            problems.append(msg)
    if msg := _box_mismatch("action", model.action_space, act):
        problems.append(msg)
    return problems


_ALGO_MODULES = {  # where SB3 defines the policy classes of the supported algorithms
    "stable_baselines3.sac.policies": "SAC",
    "stable_baselines3.ppo.policies": "PPO",
    "stable_baselines3.common.policies": "PPO",  # ActorCriticPolicy and friends
}
_SPACE_KEY = re.compile(r"'(\w+)': Box\(")
_TYPE_NAME = re.compile(r"'(?:\w+\.)*(\w+)'")


def _recorded(entry: Any, key: str) -> str | None:
    """A printed attribute of a pickled object in SB3's ``data`` JSON (None if absent)."""
    return entry.get(key) if isinstance(entry, dict) and isinstance(entry.get(key), str) else None


def _record_problems(
    data: Mapping[str, Any], run_config: Mapping[str, Any], residual: Any
) -> list[str]:
    problems = []
    module = _recorded(data.get("policy_class"), "__module__")
    if module is not None and not module.startswith("stable_baselines3."):
        problems.append(f"its policy class comes from {module!r}, not from stable_baselines3")
    algorithm, wanted = _ALGO_MODULES.get(module or ""), run_config.get("algorithm")
    if algorithm and wanted and wanted != algorithm:
        problems.append(f"it holds a {algorithm} policy, its run config says {wanted}")
    obs_type = _TYPE_NAME.search(_recorded(data.get("observation_space"), ":type:") or "")
    spaces = _recorded(data.get("observation_space"), "spaces")
    if obs_type is not None and obs_type.group(1) != "Dict":
        problems.append(f"observation: model takes {obs_type.group(1)}, the env gives a Dict")
    elif spaces is not None:
        keys = _SPACE_KEY.findall(spaces)
        want = set(expected_spaces(residual, keys)[0].spaces)
        if extra := sorted(set(keys) - want):
            problems.append(f"observation keys {extra} are in the model but not in the env layout")
        if missing := sorted(want - set(keys)):
            problems.append(f"observation keys {missing} are in the env layout but not the model")
    shape = _recorded(data.get("action_space"), "_shape")
    if shape is not None and shape.replace(" ", "") not in ("[6]", "(6,)"):
        problems.append(f"action shape {shape}, the env's is [6]")
    return problems


def check_record_before_unpickling(
    path: Path, data: Mapping[str, Any], run_config: Mapping[str, Any], residual: Any
) -> None:
    """``ModelError`` if the zip's readable record (``data``, JSON, no pickle) disagrees with its
    run config or the current env layout: where the policy class comes from and its algorithm,
    the observation type and keys, the action shape. A fact the record does not carry is not
    checked here (the full check after loading still is)."""
    if problems := _record_problems(data, run_config, residual):
        raise ModelError(
            f"policy file {path} does not match its run config or the env layout; refused "
            "before unpickling it: " + "; ".join(problems)
        )


def _sb3_load(path: Path, algorithm: str | None, data: dict[str, Any]) -> tuple[Any, str]:
    require("rl", f"policy {path} (a stable-baselines3 model)")
    import stable_baselines3 as sb3

    if algorithm is not None and algorithm not in ALGORITHMS:
        raise ModelError(f"{path}: algorithm {algorithm!r} unsupported; valid: {ALGORITHMS}")
    hints = [algo for key, algo in _ALGO_HINTS if key in data]
    errors = []
    for name in dict.fromkeys([algorithm] if algorithm else hints + list(ALGORITHMS)):
        try:
            return getattr(sb3, name).load(str(path), device="cpu"), name
        except Exception as exc:  # noqa: BLE001 - any failure means "not loadable as this"
            errors.append(f"{name}: {type(exc).__name__}: {exc}"[:200])
    raise ModelError(f"policy file {path} could not be loaded: {'; '.join(errors)}")


def _no_run_config(path: Path) -> ModelError:
    return ModelError(
        f"policy file {path} is a residual policy (it observes {BASE_KEY!r}) but carries "
        f"no run config: {run_config_path(path)} is missing. Put the .json that "
        "inspect-env train wrote beside it, or re-save the model with a current "
        "inspect-env train, which keeps the config inside the zip"
    )


def _io_of(run_config: Mapping[str, Any], path: Path) -> PolicyIOConfig | None:
    if "policy_io" not in run_config:
        return None
    try:
        return PolicyIOConfig.from_dict(run_config["policy_io"])
    except (InspectEnvError, TypeError) as exc:
        raise ModelError(f"{run_config_path(path)}: bad policy_io: {exc}") from None


def _load_io_model(path: Path, run_config: dict[str, Any], io: PolicyIOConfig) -> LoadedModel:
    """A model behind :class:`inspect_env.training.policy_io.PolicyIO`, checked against its
    vector layout."""
    data = _zip_data(path)
    obs_type = _TYPE_NAME.search(_recorded(data.get("observation_space"), ":type:") or "")
    want_type = "Dict" if io.mode == "pixels" else "Box"
    if obs_type is not None and obs_type.group(1) != want_type:
        raise ModelError(
            f"policy file {path} does not match its run config's interface ({io.mode}, "
            f"inspect_env.training.policy_io): it observes a {obs_type.group(1)}, the interface "
            f"gives a {want_type}; refused before unpickling it"
        )
    model, algorithm = _sb3_load(path, run_config.get("algorithm"), data)
    res = io.residual_config()
    want_obs = io_observation_space(io)
    want_act = gym.spaces.Box(-1.0, 1.0, (io.action_size,), np.float32)
    problems = [
        msg
        for msg in (
            *_io_obs_mismatches(model.observation_space, want_obs),
            _box_mismatch("action", model.action_space, want_act),
        )
        if msg
    ]
    if problems:
        raise ModelError(
            f"policy file {path} does not match its run config's interface ({io.mode}, "
            f"inspect_env.training.policy_io): " + "; ".join(problems)
        )
    return LoadedModel(model, algorithm, path, run_config, res, io.mode == "pixels", io)


def _io_obs_mismatches(got: Any, want: gym.spaces.Box | gym.spaces.Dict) -> list[str | None]:
    """The differences of a model's observation space from a ``policy_io`` one: a Box, or mode
    pixels' Dict (whose image SB3 keeps channel-first, (1, h, w), for its CNN)."""
    if isinstance(want, gym.spaces.Box):
        return [_box_mismatch("observation", got, want)]
    if not isinstance(got, gym.spaces.Dict) or set(got.spaces) != set(want.spaces):
        keys = list(getattr(got, "spaces", {})) or got
        return [f"observation: model takes {keys}, the interface gives keys {list(want.spaces)}"]
    problems = []
    for key, space in want.spaces.items():
        model_space = got.spaces[key]
        if key == DEPTH_KEY and isinstance(model_space, gym.spaces.Box):
            if model_space.shape == (space.shape[2], *space.shape[:2]):  # (c, h, w)
                space = gym.spaces.Box(0, 255, model_space.shape, np.uint8)
        problems.append(_box_mismatch(f"observation[{key!r}]", model_space, space))
    return problems


def load_model(path: str | Path) -> LoadedModel:
    """Load and check a saved model (module docstring); ``ModelError`` on any mismatch."""
    path = Path(path)
    data = _zip_data(path)
    run_config = read_run_config(path)
    io = _io_of(run_config, path)
    if io is not None:
        return _load_io_model(path, run_config, io)
    residual = _residual_of(run_config, path)
    spaces = _recorded(data.get("observation_space"), "spaces")
    if residual is None and not run_config and BASE_KEY in _SPACE_KEY.findall(spaces or ""):
        raise _no_run_config(path)
    check_record_before_unpickling(path, data, run_config, residual)
    model, algorithm = _sb3_load(path, run_config.get("algorithm"), data)
    keys = list(getattr(model.observation_space, "spaces", {}))
    if residual is None and BASE_KEY in keys and not run_config:
        raise _no_run_config(path)
    obs, act = expected_spaces(residual, keys)
    if problems := space_mismatches(model, obs, act):
        kind = "residual" if residual else "plain"
        raise ModelError(
            f"policy file {path} does not match the current env layout "
            f"({kind} policy): " + "; ".join(problems)
        )
    return LoadedModel(model, algorithm, path, run_config, residual, "depth" in keys)


class ModelPolicy:
    """A :class:`LoadedModel` as a ``Policy`` on the env's observation (deterministic).

    Residual: ``compose_action(a_base, model(obs, a_base), residual, gate(obs))`` with
    ``a_base`` from an :class:`AdmittancePolicy` of ``controller`` at ``ctrl_dt_s``; plain: the
    model's action.
    """

    def __init__(
        self,
        loaded: LoadedModel,
        controller: AdmittanceConfig | None = None,
        ctrl_dt_s: float = 1.0 / 30.0,
    ) -> None:
        self.loaded = loaded
        res = loaded.residual
        self.base = None if res is None else base_policy(res, controller, ctrl_dt_s)
        self._keys = tuple(getattr(loaded.model.observation_space, "spaces", ()))

    @property
    def last_output(self) -> Any:
        """The base controller's last output (torque for the harness), None for a plain model."""
        return None if self.base is None else self.base.last_output

    def reset(self) -> None:
        if self.base is not None:
            self.base.reset()

    def act(self, observation: Mapping[str, NDArray]) -> NDArray[np.float32]:
        residual, io = self.loaded.residual, self.loaded.io
        if io is not None:
            return self._act_io(observation, io, residual)
        if self.base is None or residual is None:
            obs = {k: observation[k] for k in self._keys}
            a = self.loaded.model.predict(obs, deterministic=True)[0]
            return np.clip(np.asarray(a, np.float64).reshape(6), -1, 1).astype(np.float32)
        base = self.base.act(observation)
        obs = residual_observation(observation, base, residual)
        r = self.loaded.model.predict(obs, deterministic=True)[0]
        return compose_action(base, r, residual, residual_gate(observation, residual))

    def _act_io(
        self, observation: Mapping[str, NDArray], io: PolicyIOConfig, res: ResidualConfig | None
    ) -> NDArray[np.float32]:
        """The :mod:`training.policy_io` path: the same vector and action maps as training."""
        if io.mode == "pixels":
            obs = pixels_observation(observation, io)
            return direct_action(self.loaded.model.predict(obs, deterministic=True)[0], io)
        if self.base is None or res is None:
            a = self.loaded.model.predict(policy_observation(observation, io), deterministic=True)
            return direct_action(a[0], io)
        base = self.base.act(observation)
        vec = policy_observation(observation, io, base)
        r = residual_action(self.loaded.model.predict(vec, deterministic=True)[0], io)
        return compose_action(base, r, res, residual_gate(observation, res))


NAMED_POLICIES = NAMED_CONTROLLERS


@dataclass(frozen=True)
class ResolvedPolicy:
    """A policy spec made ready: ``make(controller, ctrl_dt_s)`` builds a fresh ``Policy`` on
    an admittance ``controller`` config (the scenario's in the harness, the default on the arm;
    None: the default) at the control period ``ctrl_dt_s`` [s]. ``description`` is a readable
    name, ``details`` JSON-friendly facts for reports, ``needs_image`` whether it reads the
    depth image."""

    spec: str
    make: Callable[[AdmittanceConfig | None, float], Policy]
    description: str
    details: Any
    needs_image: bool = False
    env: tuple[tuple[str, Any], ...] = ()  # env options it needs (LoadedModel.env_options)

    def episode_env(
        self, image: bool = False, depth_obs: str | None = None, perception: str = "pipeline"
    ) -> tuple[bool, tuple[tuple[str, Any], ...]]:
        """Whether an episode of this policy runs on the image env, and the env options it
        runs with (sorted pairs): the image env where ``image`` (``--image``) asks for it or the
        policy reads the depth image; the options the policy records (a pixels policy's
        ``depth_obs_source`` and ``raycast_method``), with ``depth_obs`` (``--depth-obs``) over
        its ``depth_obs_source`` on the image env. The one place ``inspect-env eval``, ``eval
        --stress``, ``sweep`` and ``dataset`` take a policy's env from. ``InspectEnvError``
        where ``perception`` is ``"surrogate"`` (no depth image) and the run needs the image."""
        run_image = bool(image or self.needs_image)
        if perception == "surrogate" and run_image:
            why = "drop --image" if image else f"policy {self.spec} needs the depth image"
            raise InspectEnvError(f"--perception surrogate makes no depth image: {why}")
        own = dict(self.env)
        if run_image and depth_obs is not None:
            own["depth_obs_source"] = depth_obs
        return run_image, tuple(sorted(own.items()))

    def camera_problem(self) -> str | None:
        """Why this policy cannot run on a camera's depth frames (``inspect-env bridge``,
        ``replay``), or None: a policy that observes the ray-cast depth image
        (``depth_obs_source`` raycast) would see a measured frame, which is like the render,
        not like the ray cast it learnt on."""
        if not self.needs_image or dict(self.env).get("depth_obs_source") != "raycast":
            return None
        return (
            f"policy {self.spec} observes the ray-cast depth image (its run config: "
            "depth_obs_source raycast), and a camera gives a measured one, like the render: "
            "train it with depth_obs_source render (inspect-env eval --policy ... --depth-obs "
            "render shows how it does on the rendered image)"
        )


def _named(spec: str) -> ResolvedPolicy:
    make: Callable[[AdmittanceConfig | None, float], Policy] = controller_maker(spec)
    return ResolvedPolicy(spec, make, spec, spec)


def _importable(spec: str) -> ResolvedPolicy:
    module, _, attr = spec.partition(":")
    try:
        obj = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError, ValueError) as exc:
        raise InspectEnvError(
            f"policy {spec!r}: not one of {', '.join(NAMED_POLICIES)}, a .zip model or "
            f"'module:attr' ({exc})"
        ) from exc

    def make(controller: AdmittanceConfig | None, ctrl_dt_s: float) -> Policy:
        policy = obj() if isinstance(obj, type) else obj
        if not isinstance(policy, Policy):
            raise InspectEnvError(
                f"policy {spec!r} has no act(obs) / reset() (the Policy protocol)"
            )
        return policy

    make(None, 1.0 / 30.0)  # refuse a non-policy now, before anything runs
    return ResolvedPolicy(spec, make, spec, spec)


def resolve_policy(spec: str | Path, env_id: str | None = None) -> ResolvedPolicy:
    """The one way a policy is named, in ``inspect-env eval`` and ``inspect-env bridge`` alike:
    one of ``NAMED_POLICIES``, a saved stable-baselines3 model (``.zip``; checked against the
    env's spaces now, see :func:`load_model`, and warned about where it was trained on another
    version of the env id than ``env_id``, see :func:`warn_on_version`) or ``module:attr`` (a
    ``Policy`` object, or a class built without arguments). ``InspectEnvError`` names what is
    wrong."""
    spec = str(spec)
    if spec in NAMED_POLICIES:
        return _named(spec)
    if spec.endswith(".zip"):
        loaded = load_model(spec)
        warn_on_version(loaded, env_id)

        def make(controller: AdmittanceConfig | None, ctrl_dt_s: float) -> Policy:
            return ModelPolicy(loaded, controller, ctrl_dt_s)

        details = loaded.describe()
        return ResolvedPolicy(spec, make, spec, details, loaded.needs_image, loaded.env_options())
    if ":" in spec:
        return _importable(spec)
    raise InspectEnvError(
        f"policy {spec!r}: not one of {', '.join(NAMED_POLICIES)}, a .zip model or 'module:attr'"
    )
