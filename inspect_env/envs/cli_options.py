"""The env's options on every command line, read from their declarations in ``EnvConfig``.

A field declared with :func:`~inspect_env.core.config.option` (``inspect_env.envs.config``)
carries its flag, help, units, choices and range; :func:`add_env_options` turns such fields
into argparse options, so ``inspect-env eval``, ``sweep``, ``train``, ``teleop`` and the bridge
spell ``--noise``, ``--estimator`` and ``--perception`` the same way, with the same choices and
defaults, and a new option needs one declaration and one name in each CLI's list::

    add_env_options(parser, "noise", "estimator", "perception_model")
    args = parser.parse_args(argv)
    overrides = env_overrides(args, "noise", "estimator", "perception_model")
    env = InspectSurfaceEnv(**overrides)  # {"noise": ..., "estimator": ..., ...}

The parsed value lands under the flag's name (``--perception`` -> ``args.perception``), as the
CLIs read it; :func:`env_overrides` maps it back to the field (``perception_model``). A number
out of its declared range is refused by argparse with the range (exit 2, before anything runs).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping
from typing import Any

from inspect_env.core.config import Option
from inspect_env.core.errors import ConfigError
from inspect_env.envs.config import declared_field, declared_option

_NO_DEFAULT = object()


def env_option(name: str) -> Option:
    """The declared option of ``EnvConfig`` option ``name`` (a field or a flat key)."""
    return declared_option(name)


def flag_of(name: str) -> str:
    """The command-line flag of ``EnvConfig`` field ``name`` (``--perception``)."""
    return env_option(name).flag or "--" + name.replace("_", "-")


def dest_of(name: str, flag: str | None = None) -> str:
    """The ``argparse`` attribute that holds field ``name`` (given as ``flag``)."""
    return (flag or flag_of(name)).lstrip("-").replace("-", "_")


def _default(name: str) -> Any:
    return declared_field(name).default


def _number(opt: Option, flag: str):
    """An argparse ``type`` that parses a number and checks it against ``opt``'s range."""

    def parse(text: str) -> float | int:
        try:
            value = int(text) if opt.integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} takes a number, got {text!r}") from None
        if not opt.within(value):
            raise argparse.ArgumentTypeError(f"{flag} must lie in {opt.range_text()}, got {text}")
        return value

    return parse


def add_env_option(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    name: str,
    *,
    flag: str | None = None,
    default: Any = _NO_DEFAULT,
    help: str | None = None,
) -> None:
    """Add ``EnvConfig`` field ``name`` to ``parser`` as its declared flag (or ``flag``), with
    its declared default (or ``default``) and help (``help`` replaces it: say what this
    command does with it, e.g. "of the training envs")."""
    opt = env_option(name)
    flag = flag or flag_of(name)
    value = _default(name) if default is _NO_DEFAULT else default
    text = help or opt.help
    kw: dict[str, Any] = {"default": value, "dest": dest_of(name, flag), "help": text}
    if opt.choices:
        kw["choices"] = opt.choices
    elif isinstance(value, bool):
        kw["action"] = argparse.BooleanOptionalAction
    elif opt.path:
        kw.update(metavar="FILE")
    elif opt.pair:
        kw.update(nargs=2, type=_number(opt, flag), metavar=("LO", "HI"))
        kw["help"] = f"{text}, a range drawn per episode, within {opt.range_text()}"
    else:
        kw.update(type=_number(opt, flag), metavar="X")
        kw["help"] = f"{text}, {opt.range_text()}" if opt.units or opt.integer else text
    parser.add_argument(flag, **kw)


def add_env_options(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    *names: str,
    help: Mapping[str, str] | None = None,
) -> None:
    """:func:`add_env_option` for each of ``names``; ``help`` replaces the help of some."""
    for name in names:
        add_env_option(parser, name, help=(help or {}).get(name))


def env_overrides(args: argparse.Namespace, *names: str) -> dict[str, Any]:
    """The ``EnvConfig`` overrides of the options ``names`` that ``args`` holds (a pair as a
    tuple), keyed by field name: ready for ``make_config`` / ``gym.make``."""
    out: dict[str, Any] = {}
    for name in names:
        value = getattr(args, dest_of(name))
        out[name] = tuple(value) if isinstance(value, list) else value
    return out


def check_duration(duration_s: float | None) -> None:
    """``--duration`` of the commands that run episodes: None (the scenario's own) or a finite
    number of seconds > 0, else ``ConfigError``."""
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
        raise ConfigError(f"--duration must be a number of seconds > 0, got {duration_s}")


def add_depth_obs_argument(p: argparse.ArgumentParser) -> None:
    """``--depth-obs {render,raycast}`` (env option ``depth_obs_source``, ``args.depth_obs``;
    None where not given): the depth observation of a policy on the image env, over the one a
    pixels policy's run config records (``ResolvedPolicy.episode_env``). The one declaration
    ``inspect-env eval`` (and ``eval --stress``), ``sweep`` and ``dataset`` share."""
    add_env_option(
        p, "depth_obs_source", flag="--depth-obs", default=None,
        help="the image env's depth observation: render or raycast (its pixels alone); "
        "default: as a pixels policy's run config records it, else render",
    )  # fmt: skip


def add_part_arguments(p: argparse.ArgumentParser) -> None:
    """The three part flags (env options ``part``, ``part_units``, ``part_scale``: their help,
    choices and ranges are ``EnvConfig``'s declarations, ``add_env_option``)."""
    p.add_argument(
        "--part",
        action="append",
        default=None,
        metavar="FILE",
        help="inspect your own part: a mesh file (STL binary or ASCII, OBJ, PLY); give it more "
        "than once to draw one per episode. The part and part-scan scenarios run on it (without "
        "it: on the shipped parts, models/parts/); it replaces the surface of any other "
        "scenario run",
    )
    add_env_option(p, "part_units")
    add_env_option(p, "part_scale")
