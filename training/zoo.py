"""Hyperparameter files in rl-zoo3's YAML format: reading, checking, and building from them.

A file (``training/hyperparams/*.yml``) maps an env id to one algorithm's hyperparameters, as
``python -m rl_zoo3.train --algo ALGO --env ENV --gym-packages inspect_env --conf-file FILE``
reads it: the algorithm's constructor arguments plus rl-zoo3's own keys (:data:`ZOO_KEYS`):
``n_timesteps``, ``n_envs``, ``policy``, ``normalize`` (bool or a dict as a string),
``env_kwargs`` (to ``gymnasium.make``), ``env_wrapper`` (``module.Class`` or
``{module.Class: {kwargs}}``, or a list of them), ``policy_kwargs`` (a Python expression as a
string, e.g. ``"dict(net_arch=[64, 64], log_std_init=-1.0)"``); schedules as ``lin_<value>``.

Checked before anything runs (``ConfigError`` with the valid choices): the env id is in the
file, the algorithm is one of :data:`ALGOS`, every key is an rl-zoo3 key or an argument of
that algorithm (a PPO file read as SAC is refused, naming the keys that SAC does not take),
and the ``policy_kwargs`` / ``normalize`` strings are plain literals, ``dict(...)`` and
``nn.<Activation>`` (parsed, never ``eval``-ed).
"""

from __future__ import annotations

import ast
import importlib
import inspect
from pathlib import Path
from typing import Any

from inspect_env.core.errors import ConfigError

ALGOS = ("ppo", "sac")
ZOO_KEYS = (
    "n_timesteps", "n_envs", "policy", "normalize", "env_kwargs", "env_wrapper",
    "vec_env_wrapper", "frame_stack", "callback", "monitor_kwargs", "policy_kwargs",
    "noise_type", "noise_std",
)  # fmt: skip
# What we support of them (the others are valid rl-zoo3 keys, but not used by our files).
SUPPORTED_ZOO_KEYS = (
    "n_timesteps", "n_envs", "policy", "normalize", "env_kwargs", "env_wrapper", "policy_kwargs",
    "callback",
)  # fmt: skip
SCHEDULED = ("learning_rate", "clip_range")


def algo_class(algo: str) -> Any:
    if algo not in ALGOS:
        raise ConfigError(f"unknown algorithm {algo!r}; valid: {', '.join(ALGOS)}")
    import stable_baselines3 as sb3

    return getattr(sb3, algo.upper())


def algo_arguments(algo: str) -> set[str]:
    """Constructor arguments of the SB3 class of ``algo`` (less ``self``, ``policy``, ``env``)."""
    params = inspect.signature(algo_class(algo).__init__).parameters
    return set(params) - {"self", "policy", "env", "kwargs"}


def read_yaml(path: Path) -> dict[str, Any]:
    import yaml

    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"--config {path}: {exc}") from None
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise ConfigError(f"--config {path}: expected a mapping of env id -> hyperparameters")
    return data


def overrides(items: list[str]) -> dict[str, Any]:
    """``["key:value", ...]`` (rl-zoo3's ``--hyperparams``) as a dict, values parsed as
    :func:`parse_expression` does."""
    out = {}
    for item in items:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ConfigError(f"--hyperparams takes KEY:VALUE, got {item!r}")
        try:
            out[key] = parse_expression(value, key)
        except ConfigError:  # a bare word, e.g. lin_3e-4 or MlpPolicy: a string (as rl-zoo3)
            out[key] = value
    return out


def load_hyperparams(
    path: Path, env_id: str, algo: str, override: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The checked hyperparameters of ``env_id`` for ``algo`` in the rl-zoo3 file ``path``,
    with ``override`` on top."""
    data = read_yaml(path)
    if env_id not in data:
        raise ConfigError(
            f"--config {path} has no entry for env {env_id!r}; valid: {', '.join(data)}"
        )
    hp = {**data[env_id], **(override or {})}
    valid = algo_arguments(algo)
    bad = sorted(set(hp) - valid - set(ZOO_KEYS))
    if bad:
        others = [a for a in ALGOS if a != algo and not set(bad) - algo_arguments(a)]
        hint = f"; the file looks written for {', '.join(others)}" if others else ""
        raise ConfigError(
            f"--config {path}: keys {bad} are neither {algo.upper()} arguments nor rl-zoo3 keys"
            f"{hint}; valid algorithms: {', '.join(ALGOS)}; valid keys: "
            f"{', '.join(sorted(valid | set(ZOO_KEYS)))}"
        )
    if unsupported := sorted(set(hp) & set(ZOO_KEYS) - set(SUPPORTED_ZOO_KEYS)):
        raise ConfigError(
            f"--config {path}: rl-zoo3 keys {unsupported} are not supported by inspect-env "
            f"train; supported: {', '.join(SUPPORTED_ZOO_KEYS)}"
        )
    if "n_timesteps" not in hp:
        raise ConfigError(f"--config {path}: {env_id} needs n_timesteps (as rl-zoo3 does)")
    for key in ("policy_kwargs", "normalize"):
        if isinstance(hp.get(key), str):
            hp[key] = parse_expression(hp[key], key)
    wrappers(hp)  # check the wrapper spec now
    callbacks(hp)  # and the callbacks
    return hp


def parse_expression(text: str, what: str) -> Any:
    """A Python literal, ``dict(k=v, ...)`` or ``nn.<Name>`` (torch.nn) from ``text``."""
    try:
        node = ast.parse(text, mode="eval").body
    except SyntaxError as exc:
        raise ConfigError(f"{what}: not a Python expression: {text!r} ({exc.msg})") from None
    return _value(node, what, text)


def _value(node: ast.AST, what: str, text: str) -> Any:
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        return -_value(node.operand, what, text)
    if isinstance(node, ast.List | ast.Tuple):
        items = [_value(e, what, text) for e in node.elts]
        return items if isinstance(node, ast.List) else tuple(items)
    if isinstance(node, ast.Dict):
        return {
            _value(k, what, text): _value(v, what, text)
            for k, v in zip(node.keys, node.values, strict=True)
            if k is not None
        }
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict":
        if not node.args:
            return {kw.arg: _value(kw.value, what, text) for kw in node.keywords}
    if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
        if node.value.id == "nn":
            import torch.nn as nn

            if hasattr(nn, node.attr):
                return getattr(nn, node.attr)
    raise ConfigError(
        f"{what}: only literals, dict(...) and nn.<Name> are allowed, got {ast.unparse(node)!r} "
        f"in {text!r}"
    )


def _import(name: str, key: str = "env_wrapper") -> Any:
    module, _, attr = name.rpartition(".")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError, ValueError) as exc:
        raise ConfigError(f"{key} {name!r} cannot be imported: {exc}") from None


def wrappers(hp: dict[str, Any], key: str = "env_wrapper") -> list[tuple[Any, dict[str, Any]]]:
    """``[(class, kwargs), ...]`` of the ``env_wrapper`` entry (or ``key``), in rl-zoo3's
    forms."""
    spec = hp.get(key)
    if spec is None:
        return []
    out: list[tuple[Any, dict[str, Any]]] = []
    for item in spec if isinstance(spec, list) else [spec]:
        if isinstance(item, str):
            out.append((_import(item, key), {}))
        elif isinstance(item, dict) and len(item) == 1:
            name, kwargs = next(iter(item.items()))
            out.append((_import(name, key), dict(kwargs or {})))
        else:
            raise ConfigError(f"{key}: expected 'module.Class' or {{name: kwargs}}, got {item}")
    return out


def callbacks(hp: dict[str, Any]) -> list[tuple[Any, dict[str, Any]]]:
    """``[(class, kwargs), ...]`` of the ``callback`` entry (rl-zoo3's forms, as
    ``env_wrapper``): SB3 callbacks given to ``learn``, e.g.
    ``inspect_env.training.callbacks.CriticBurnIn: {burn_in: 10000}``."""
    return wrappers(hp, "callback")


def wrapper_options(hp: dict[str, Any], cls: Any) -> dict[str, Any] | None:
    """The kwargs given to wrapper ``cls`` in ``hp`` (None if it is not used)."""
    for found, kwargs in wrappers(hp):
        if found is cls:
            return kwargs
    return None


def model_kwargs(hp: dict[str, Any]) -> dict[str, Any]:
    """The algorithm's constructor arguments of ``hp`` (schedules built as rl-zoo3 does)."""
    from stable_baselines3.common.utils import LinearSchedule

    kw = {k: v for k, v in hp.items() if k not in ZOO_KEYS}
    if "policy_kwargs" in hp:
        kw["policy_kwargs"] = dict(hp["policy_kwargs"])
    for key in SCHEDULED:
        value = kw.get(key)
        if isinstance(value, str):
            kind, _, initial = value.partition("_")
            if kind != "lin":
                raise ConfigError(f"{key}: schedules are 'lin_<value>', got {value!r}")
            kw[key] = LinearSchedule(float(initial), 0.0, 1.0)
    return kw


def normalize_kwargs(hp: dict[str, Any]) -> dict[str, Any] | None:
    """``VecNormalize`` options (None: no normalisation), with the algorithm's gamma."""
    norm = hp.get("normalize", False)
    if norm is False:
        return None
    kw = dict(norm) if isinstance(norm, dict) else {}
    if "gamma" in hp:
        kw["gamma"] = hp["gamma"]
    return kw


# --- models saved by rl-zoo3 -------------------------------------------------------------------
# python -m rl_zoo3.train leaves LOG/ALGO/ENV_N/ENV.zip (and best_model.zip) with the run's
# settings beside it in LOG/ALGO/ENV_N/ENV/: config.yml (the hyperparameters as run) and args.yml
# (its command-line arguments: algo, env, env_kwargs, seed, ...), written by yaml.dump of an
# OrderedDict (a python/object tag, read here as a plain mapping, never constructed).
ZOO_SETTINGS = ("config.yml", "args.yml")
POLICY_IO_WRAPPER = "inspect_env.training.policy_io.PolicyIO"


def _safe_loader() -> Any:
    import yaml

    class Loader(yaml.SafeLoader):
        """SafeLoader that reads rl-zoo3's ``!!python/object/apply:collections.OrderedDict``
        (a list of [key, value] pairs) as a dict; any other Python tag stays refused."""

    def ordered(loader: Any, node: Any) -> dict[str, Any]:
        (pairs,) = loader.construct_sequence(node, deep=True)
        return {k: v for k, v in pairs}

    Loader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", ordered)
    return Loader


def zoo_settings_folder(model_path: Path) -> Path | None:
    """The folder of rl-zoo3's ``config.yml`` and ``args.yml`` for ``model_path``: ``ENV/``
    beside ``ENV.zip``, or for another zip of the run (``best_model.zip``) the one such folder
    beside it; None if there is none."""
    model_path = Path(model_path)
    own = model_path.with_suffix("")
    if all((own / name).is_file() for name in ZOO_SETTINGS):
        return own
    try:
        found = [
            d
            for d in model_path.parent.iterdir()
            if d.is_dir() and all((d / name).is_file() for name in ZOO_SETTINGS)
        ]
    except OSError:
        return None
    return found[0] if len(found) == 1 else None


def _wrapper_kwargs(spec: Any, name: str) -> dict[str, Any] | None:
    """The kwargs of wrapper ``name`` in an ``env_wrapper`` entry (by name: nothing imported)."""
    for item in spec if isinstance(spec, list) else [spec]:
        if item == name:
            return {}
        if isinstance(item, dict) and name in item:
            return dict(item[name] or {})
    return None


def zoo_run_config(model_path: Path) -> dict[str, Any] | None:
    """The run config (``inspect_env.training.policies``' form) of a model that
    ``rl_zoo3.train`` saved with one of our hyperparameter files, from the settings it left
    beside the model (:func:`zoo_settings_folder`); None if there are none. ``ConfigError``
    when they cannot be read or describe a model inspect-env cannot run as trained: no
    ``PolicyIO`` wrapper, or observations normalised by ``VecNormalize`` (statistics that a
    saved policy does not carry)."""
    import yaml

    folder = zoo_settings_folder(model_path)
    if folder is None:
        return None
    try:
        hp, args = (
            yaml.load((folder / name).read_text(), Loader=_safe_loader()) for name in ZOO_SETTINGS
        )
    except (OSError, yaml.YAMLError, ValueError, TypeError) as exc:
        raise ConfigError(f"rl-zoo3 settings in {folder} are not readable: {exc}") from None
    if not isinstance(hp, dict) or not isinstance(args, dict):
        raise ConfigError(f"rl-zoo3 settings in {folder}: expected mappings in {ZOO_SETTINGS}")
    io = _wrapper_kwargs(hp.get("env_wrapper"), POLICY_IO_WRAPPER)
    if io is None:
        raise ConfigError(
            f"{model_path} was trained by rl-zoo3 without the {POLICY_IO_WRAPPER} env_wrapper "
            f"({folder / 'config.yml'}): train it with one of inspect-env's hyperparameter files"
        )
    norm = hp.get("normalize", False)
    if isinstance(norm, str):
        norm = parse_expression(norm, "normalize")
    if norm is True or (isinstance(norm, dict) and norm.get("norm_obs", True)):
        raise ConfigError(
            f"{model_path} was trained with normalised observations (VecNormalize, "
            f"{folder / 'config.yml'}), whose running statistics a saved policy does not carry; "
            'train with normalize: "dict(norm_obs=False, norm_reward=True)" as the shipped files'
        )
    return {
        "format": "rl-zoo3",
        "algorithm": str(args.get("algo", "")).upper() or None,
        "policy_io": io,
        "env_id": args.get("env"),
        "env": {**(hp.get("env_kwargs") or {}), **(args.get("env_kwargs") or {})},
        "hyperparams": hp,
        "seed": args.get("seed"),
        "config_file": args.get("conf_file"),
        "zoo_settings": str(folder),
    }
