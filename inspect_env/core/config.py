"""Frozen, typed configs: build from mappings with unknown keys rejected.

Every component has one ``@dataclass(frozen=True)`` config with its defaults in one place.
``from_mapping`` turns a dict (a CLI, a YAML/JSON file, a test) into such a config and refuses
any key it does not know, listing the valid ones, so a misspelt option can never be ignored.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping
from typing import Any, TypeVar

from inspect_env.core.errors import ConfigError

C = TypeVar("C")


def field_names(cls: type) -> list[str]:
    """Names of the fields of dataclass ``cls``, in declaration order."""
    return [f.name for f in dataclasses.fields(cls)]


def check_keys(cls: type, keys: Mapping[str, Any] | list[str]) -> None:
    """Raise ``ConfigError`` if any key is not a field of ``cls``; the message lists valid ones."""
    valid = field_names(cls)
    unknown = sorted(k for k in keys if k not in valid)
    if unknown:
        raise ConfigError(
            f"unknown {cls.__name__} option(s) {unknown}; valid options: {', '.join(valid)}"
        )


def from_mapping(cls: type[C], data: Mapping[str, Any] | None = None, **overrides: Any) -> C:
    """Build config ``cls`` from ``data`` and ``overrides`` (overrides win); unknown keys raise."""
    merged: dict[str, Any] = dict(data or {})
    merged.update(overrides)
    check_keys(cls, merged)
    return cls(**merged)


def replace(cfg: C, **changes: Any) -> C:
    """``dataclasses.replace`` that rejects unknown keys with the list of valid ones."""
    check_keys(type(cfg), changes)
    return dataclasses.replace(cfg, **changes)  # type: ignore[type-var]


def require(condition: bool, message: str) -> None:
    """Raise ``ConfigError(message)`` unless ``condition``; used in ``__post_init__`` checks."""
    if not condition:
        raise ConfigError(message)


def as_dict(cfg: Any) -> dict[str, Any]:
    """A plain, JSON-friendly dict of a (possibly nested) config dataclass."""
    return dataclasses.asdict(cfg)


# --- declared options: a field's range, units and help, where the field is ---------------------
@dataclasses.dataclass(frozen=True)
class Option:
    """What a config field declares about itself, read by its ``__post_init__`` check
    (:func:`check_options`), by every CLI that offers it
    (:mod:`inspect_env.envs.cli_options`) and by ``inspect-env sweep``
    (:mod:`inspect_env.evaluation.sweep_params`), so its range is written once.

    Attributes:
        help: one line: what it is (the units go in ``units``).
        units: ``"m"``, ``"deg"``, ``"s"``, ... ("" for none).
        low, high: the valid range, both included (``low_open``: ``low`` excluded); for a
            ``pair`` field, the bounds of both ends.
        integer: a whole number.
        choices: the valid values of a categorical field (then low, high are unused).
        pair: the value is a ``(lo, hi)`` range drawn per episode, ``low <= lo <= hi <= high``.
        optional: ``None`` is valid too (the component's own default).
        flag: the command-line flag of the field where a CLI offers it (``--perception``);
            ``None``: ``--`` + the field name with ``-`` for ``_``.
        path: the value is a file's path (a CLI takes it as ``FILE``; the field's own check
            reads the file).
    """

    help: str
    units: str = ""
    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    integer: bool = False
    choices: tuple[str, ...] = ()
    pair: bool = False
    optional: bool = False
    flag: str | None = None
    path: bool = False

    def range_text(self) -> str:
        """``{a, b}``, ``[lo, hi] units`` or ``(lo, hi] integer`` as messages print it."""
        if self.choices:
            return "{" + ", ".join(self.choices) + "}"
        opening = "(" if self.low_open or math.isinf(self.low) else "["
        closing = ")" if math.isinf(self.high) else "]"
        text = f"{opening}{self.low:g}, {self.high:g}{closing}"
        text += " integer" if self.integer else ""
        return f"{text} {self.units}" if self.units else text

    def check(self, name: str, value: Any) -> None:
        """``ConfigError`` naming ``name``, the valid range and ``value`` unless it is valid
        (an option without choices or bounds, a flag say, is documentation only)."""
        if value is None and self.optional:
            return
        if self.choices:
            require(value in self.choices, f"{name} must be one of {self.range_text()}, "
                                           f"got {value!r}")  # fmt: skip
            return
        if self.pair:
            ok = isinstance(value, tuple | list) and len(value) == 2
            require(ok and all(map(_is_number, value)),
                    f"{name} must be a (low, high) pair of numbers, got {value!r}")  # fmt: skip
            require(self.within(value[0]) and self.within(value[1]) and value[0] <= value[1],
                    f"{name} must satisfy {self.low} <= low <= high <= {self.high}"
                    f"{' ' + self.units if self.units else ''}, got {tuple(value)}")  # fmt: skip
            return
        if self.integer or math.isfinite(self.low) or math.isfinite(self.high):
            require(_is_number(value) and self.within(value),
                    f"{name} must {self._bound_text()}, got {value!r}")  # fmt: skip

    def _bound_text(self) -> str:
        if math.isinf(self.high) and not self.integer:
            units = f" {self.units}" if self.units else ""
            return f"be {'>' if self.low_open else '>='} {self.low:g}{units}"
        return f"lie in {self.range_text()}"

    def within(self, x: float) -> bool:
        """Whether number ``x`` lies in the range (a whole number if ``integer``)."""
        above = x > self.low if self.low_open else x >= self.low
        return above and x <= self.high and (not self.integer or float(x).is_integer())


def _is_number(x: Any) -> bool:
    """A finite real number (numpy's too), not a bool."""
    return isinstance(x, numbers.Real) and not isinstance(x, bool) and math.isfinite(x)


def option(default: Any = dataclasses.MISSING, *, default_factory: Any = dataclasses.MISSING,
           **declared: Any) -> Any:  # fmt: skip
    """A dataclass field with its :class:`Option` in ``metadata["option"]``:
    ``noise_scale: float = option(1.0, help="...", low=0, high=10)``."""
    meta = {"option": Option(**declared)}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def options_of(cls: type) -> dict[str, Option]:
    """The declared options of config class ``cls`` by field name, in declaration order."""
    return {f.name: f.metadata["option"] for f in dataclasses.fields(cls) if "option" in f.metadata}


def check_options(cfg: Any, names: Mapping[str, str] | None = None) -> None:
    """Check every declared option of ``cfg`` against its :class:`Option` (``ConfigError``);
    ``names``: a field's name in the messages where it is not the field's own."""
    for name, opt in options_of(type(cfg)).items():
        opt.check((names or {}).get(name, name), getattr(cfg, name))
