"""What ``inspect-env sweep`` can vary: controller parameters and env options, with their ranges.

Each :class:`SweepParam` names where a value goes (an ``AdmittanceConfig`` field, an
``EnvConfig`` field, or the depth error preset) and the values it accepts; the ranges are the
configs' own checks, narrowed where the wider range is meaningless for this task (stated per
parameter). ``parse_values`` turns a ``--param NAME=SPEC`` into the values a grid or a random
search takes, refusing an unknown name or an out-of-range value with the valid names and ranges.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from inspect_env.controllers.admittance import AdmittanceConfig
from inspect_env.core.config import Option, options_of
from inspect_env.core.errors import ConfigError
from inspect_env.core.task import TASK
from inspect_env.envs.config import EnvConfig, declared_option


@dataclass(frozen=True)
class SweepParam:
    """One sweepable quantity.

    Attributes:
        name: the ``--param`` name.
        target: ``"controller"`` (an ``AdmittanceConfig`` field), ``"env"`` (an ``EnvConfig``
            field, dotted into a nested option) or ``"noise"`` (the depth error preset).
        key: the field it sets.
        doc: one line for ``--list``.
        option: the field's declared :class:`~inspect_env.core.config.Option`, its range
            narrowed where the sweep says so; a ``pair`` field is a (lo, hi) range drawn per
            episode, and a swept value v sets (v, v).
    """

    name: str
    target: str
    key: str
    doc: str
    option: Option

    def range_text(self) -> str:
        return self.option.range_text()

    @property
    def integer(self) -> bool:
        return self.option.integer

    @property
    def choices(self) -> tuple[str, ...]:
        return self.option.choices

    def check(self, value: Any) -> Any:
        """``value`` as this parameter's type, or ``ConfigError`` naming the valid range."""
        if self.choices:
            if value not in self.choices:
                raise ConfigError(f"{self.name}={value!r}: valid: {self.range_text()}")
            return value
        try:
            x = float(value)
        except (TypeError, ValueError):
            msg = f"{self.name}={value!r}: not a number; valid: {self.range_text()}"
            raise ConfigError(msg) from None
        if not (math.isfinite(x) and self.option.within(x)):
            raise ConfigError(f"{self.name}={value!r} is out of range; valid: {self.range_text()}")
        return int(round(x)) if self.integer else x

    def override(self, value: Any) -> Any:
        """The config value that ``value`` stands for."""
        return (value, value) if self.option.pair else value


def declared(target: str, key: str, narrower_high: float | None = None, why: str = "",
             name: str | None = None) -> SweepParam:  # fmt: skip
    """The :class:`SweepParam` of a config field, from the field's own declaration
    (:class:`~inspect_env.core.config.Option`): ``target`` ``"controller"`` (an
    ``AdmittanceConfig`` field) or ``"env"`` (an ``EnvConfig`` field, dotted into a nested
    config); ``narrower_high``: a sweep's upper end below the valid one, for the reason ``why``
    (the valid range is wider than is meaningful for this task); ``name``: the ``--param``
    name (default ``key``). Target ``"noise"`` is ``EnvConfig.noise``, set as the run's preset."""
    opt = _option(AdmittanceConfig if target == "controller" else EnvConfig, key)
    hi = opt.high if narrower_high is None else narrower_high
    if hi > opt.high:
        raise ConfigError(f"sweep range of {key} above its valid {opt.range_text()}")
    doc = opt.help
    doc += ", fixed per setting" if opt.pair else ""
    doc += f" (here <= {hi:g}{': ' + why if why else ''})" if hi < opt.high else ""
    return SweepParam(name or key, target, key, doc, dataclasses.replace(opt, high=hi))


def _option(cls: type, key: str) -> Option:
    """The declared option of field ``key`` of ``AdmittanceConfig`` or of ``EnvConfig`` (a
    flat key or a dotted group field there)."""
    return declared_option(key) if cls is EnvConfig else options_of(cls)[key]


PARAMS: Mapping[str, SweepParam] = MappingProxyType({p.name: p for p in (
    declared("controller", "theta_max_deg"),
    declared("controller", "s"),
    declared("controller", "zeta", 3.0),
    declared("controller", "negative_k2"),
    declared("controller", "v_max_mps", float(TASK.action_scale[0]), "the action scale"),
    declared("controller", "m_kg", 50.0),
    declared("controller", "mu", 10.0),
    declared("noise", "noise"),
    declared("env", "noise_scale"),
    declared("env", "servo_latency_s", 0.1),
    declared("env", "servo_gain"),
    declared("env", "mount_error_deg", 5.0),
    declared("env", "perception_latency_frames", 5),
    declared("env", "operator.speed_mps", 0.1, "scenarios with an operator",
             name="operator_speed_mps"),
)})  # fmt: skip


def param_table() -> str:
    """Every parameter, its range and meaning (``inspect-env sweep --list``, and errors)."""
    w = max(len(n) for n in PARAMS)
    return "\n".join(f"  {p.name:<{w}}  {p.range_text():<24} {p.doc}" for p in PARAMS.values())


def get_param(name: str) -> SweepParam:
    if name not in PARAMS:
        raise ConfigError(f"unknown sweep parameter {name!r}; valid:\n{param_table()}")
    return PARAMS[name]


def parse_values(text: str, mode: str) -> tuple[str, str, tuple[Any, ...]]:
    """``NAME=SPEC`` -> ``(name, form, values)``. Grid: ``a,b,c`` or ``LO:HI:N`` (N values from
    LO to HI, both included), form ``"list"``. Random: ``LO:HI`` (uniform; form ``"range"``,
    values ``(LO, HI)``) or ``a,b,c`` (a choice, form ``"list"``). ``ConfigError`` on a bad
    name, form or value."""
    name, sep, spec = text.partition("=")
    param = get_param(name.strip())
    if not sep or not spec.strip():
        raise ConfigError(f"--param {text!r}: expected NAME=SPEC (a,b,c or LO:HI:N)")
    parts = [p.strip() for p in spec.split(":")]
    if len(parts) == 1:
        return param.name, "list", tuple(param.check(v.strip()) for v in spec.split(","))
    if param.choices:
        raise ConfigError(f"--param {text!r}: {param.name} takes a list: {param.range_text()}")
    if mode == "random" and len(parts) == 2:
        lo, hi = (param.check(p) for p in parts)
        return param.name, "range", (min(lo, hi), max(lo, hi))
    if mode == "grid" and len(parts) == 3 and parts[2].isdigit() and int(parts[2]) >= 1:
        lo, hi = (param.check(p) for p in parts[:2])
        n = int(parts[2])
        values = np.linspace(lo, hi, n) if n > 1 else np.array([lo])
        grid = dict.fromkeys(param.check(round(float(v), 10)) for v in values)
        return param.name, "list", tuple(grid)
    form = "LO:HI" if mode == "random" else "LO:HI:N (N >= 1)"
    raise ConfigError(f"--param {text!r}: a range takes the form {form} in a {mode} sweep")


def draw(param: SweepParam, form: str, values: tuple[Any, ...], rng: np.random.Generator) -> Any:
    """One random-search value: a choice from a list, uniform over a range ``(LO, HI)``."""
    if form == "list":
        return values[int(rng.integers(len(values)))]
    if param.integer:
        return int(rng.integers(values[0], values[1] + 1))
    return round(float(rng.uniform(*values)), 6)
