"""``--part FILE`` (repeatable), ``--part-units``, ``--part-scale``: the commands that run
episodes put the user's part into their env options here, one way for all of them.

A part given replaces the surface of every scenario run (the ``part`` scenarios need one).
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any

from inspect_env.core.errors import ConfigError
from inspect_env.scene.part import PART_UNITS, load_part
from inspect_env.scene.scenarios import Scenario


def add_part_arguments(p: argparse.ArgumentParser) -> None:
    """The three part flags (env options ``part``, ``part_units``, ``part_scale``)."""
    p.add_argument(
        "--part",
        action="append",
        default=None,
        metavar="FILE",
        help="inspect your own part: a mesh file (STL binary or ASCII, OBJ, PLY); give it more "
        "than once to draw one per episode. Needed by the part and part-scan scenarios; it "
        "replaces the surface of any other scenario run",
    )
    p.add_argument(
        "--part-units",
        choices=tuple(PART_UNITS),
        default="m",
        help="units of the part files' coordinates (default m; CAD exports are often mm)",
    )
    p.add_argument(
        "--part-scale",
        type=float,
        default=1.0,
        metavar="S",
        help="scale the part by S on top of its units (default 1)",
    )


def part_overrides(args: argparse.Namespace) -> tuple[tuple[str, Any], ...]:
    """The env options the flags set, as ``(name, value)`` pairs (hashable: ``EpisodeJob.env``);
    empty without ``--part``."""
    if not getattr(args, "part", None):
        return ()
    files = tuple(str(Path(f).expanduser().resolve()) for f in dict.fromkeys(args.part))
    return (
        ("part", files),
        ("part_scale", float(args.part_scale)),
        ("part_units", args.part_units),
    )


def check_parts(args: argparse.Namespace, scenarios: Sequence[Scenario]) -> None:
    """Refuse, before anything runs: a part scenario without ``--part``; a part file that does
    not load (``PartError`` names the problem)."""
    overrides = dict(part_overrides(args))
    needing = [sc.name for sc in scenarios if sc.needs_part]
    if needing and not overrides:
        raise ConfigError(
            f"scenario {', '.join(needing)} needs your part: add --part FILE (an STL, OBJ or PLY)"
        )
    for path in overrides.get("part", ()):
        load_part(path, overrides["part_units"], overrides["part_scale"])


def with_parts(scenarios: Sequence[Scenario], args: argparse.Namespace) -> list[Scenario]:
    """``scenarios`` with the part flags merged into their env options."""
    extra = dict(part_overrides(args))
    if not extra:
        return list(scenarios)
    return [
        dataclasses.replace(sc, env_options=MappingProxyType({**sc.env_options, **extra}))
        for sc in scenarios
    ]
