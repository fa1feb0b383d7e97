"""The part flags' values (``--part FILE``, repeatable, ``--part-units``, ``--part-scale``:
``inspect_env.envs.cli_options.add_part_arguments``) into the env options of the commands that
run episodes, one way for all of them.

A part given replaces the surface of every scenario run; without one, the ``part`` scenarios
run on the parts shipped in ``models/parts/`` (``models/generate_parts.py``).
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any

from inspect_env.core.errors import ConfigError
from inspect_env.scene.part import load_part, shipped_parts
from inspect_env.scene.scenarios import Scenario


def part_overrides(
    args: argparse.Namespace, scenario: Scenario | None = None
) -> tuple[tuple[str, Any], ...]:
    """The env options the flags set, as ``(name, value)`` pairs (hashable: ``EpisodeJob.env``):
    ``--part`` for any scenario; without it, a part scenario runs on the shipped parts (in
    metres, times ``--part-scale``); otherwise none."""
    given = bool(getattr(args, "part", None))
    if given:
        files = tuple(str(Path(f).expanduser().resolve()) for f in dict.fromkeys(args.part))
    elif scenario is not None and scenario.needs_part:
        files = shipped_parts()
        if not files:
            raise ConfigError(
                f"scenario {scenario.name} needs a part: add --part FILE (an STL, OBJ or PLY)"
            )
    else:
        return ()
    units = args.part_units if given else "m"
    return (("part", files), ("part_scale", float(args.part_scale)), ("part_units", units))


def check_parts(args: argparse.Namespace, scenarios: Sequence[Scenario]) -> None:
    """Refuse, before anything runs, a part file that does not load (``PartError`` names the
    problem), or a part scenario with no part to run on."""
    checked: set[tuple[str, str, float]] = set()
    for sc in [*scenarios, None]:
        overrides = dict(part_overrides(args, sc))
        for path in overrides.get("part", ()):
            key = (path, overrides["part_units"], overrides["part_scale"])
            if key not in checked:
                load_part(*key)
                checked.add(key)


def with_parts(scenarios: Sequence[Scenario], args: argparse.Namespace) -> list[Scenario]:
    """``scenarios`` with the part flags (or the shipped parts) merged into their options."""
    out = []
    for sc in scenarios:
        extra = dict(part_overrides(args, sc))
        options = MappingProxyType({**sc.env_options, **extra})
        out.append(dataclasses.replace(sc, env_options=options) if extra else sc)
    return out
