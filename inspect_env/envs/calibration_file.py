"""The calibration file (``inspect-env calibrate ... --out calib.yml``) and what the sim takes
from it.

One YAML document::

    format: inspect-env-calibration
    version: 1
    servo:            # inspect-env calibrate servo (calibration/servo.py)
      latency_s: ..., latency_std_s: ..., gain: ..., gain_std: ...,
      time_constant_s: ..., time_constant_std_s: ..., residual_ratio: ...,
      per_axis: {vx: {...}, ..., wz: {...}}, source: ...
    depth:            # inspect-env calibrate depth (calibration/depth.py)
      terms: {subpixel_px: ..., bias_px: ..., random_hole_fraction: ..., ...}
      report: [{distance_m, axial_std_m_measured, axial_std_m_model,
                hole_fraction_measured, hole_fraction_model}, ...]
      source: ...

Either block may be absent; writing one block keeps the other (``write_block``), so the
servo and the depth fits go into the same file. ``gym.make(..., calibration=FILE)`` (and the
twin's ``--calibration FILE``) play the servo block's ``latency_s``, ``gain`` and
``time_constant_s`` instead of the scenario's ranges, and the depth block's terms on top of
the noise preset (``Calibration.noise``); runs record the file's path and SHA-256.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from inspect_env.core.errors import ConfigError

FORMAT, VERSION = "inspect-env-calibration", 1
SERVO_KEYS = ("latency_s", "gain", "time_constant_s")


def _yaml() -> Any:
    import yaml

    return yaml


def read_calibration_file(path: str | Path) -> dict[str, Any]:
    """The file's mapping; ``ConfigError`` for a missing, unreadable or foreign file."""
    p = Path(path)
    try:
        data = _yaml().safe_load(p.read_text())
    except OSError as exc:
        raise ConfigError(f"calibration {p}: cannot read it ({exc})") from exc
    except Exception as exc:  # yaml.YAMLError
        raise ConfigError(f"calibration {p}: not valid YAML ({_one_line(exc)})") from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ConfigError(f"calibration {p}: not an {FORMAT} file (no 'format: {FORMAT}')")
    if data.get("version") != VERSION:
        raise ConfigError(f"calibration {p}: version {data.get('version')!r}, expected {VERSION}")
    return data


def _one_line(exc: Exception) -> str:
    """A YAML error in one line: its problem and where (PyYAML's own text spans several)."""
    mark, problem = getattr(exc, "problem_mark", None), getattr(exc, "problem", None)
    if problem and mark is not None:
        return f"{problem} at line {mark.line + 1}, column {mark.column + 1}"
    return " ".join(str(exc).split())


def write_block(path: str | Path, name: str, block: dict[str, Any]) -> None:
    """Put ``block`` under ``name`` (``servo`` or ``depth``) in the file, keeping the other
    block of an existing calibration file; written atomically (temporary file + rename)."""
    p = Path(path)
    data: dict[str, Any] = {"format": FORMAT, "version": VERSION}
    if p.exists():
        data = read_calibration_file(p)
    data[name] = block
    tmp = p.with_name(f".{p.name}.tmp")
    tmp.write_text(_yaml().safe_dump(data, sort_keys=False))
    os.replace(tmp, p)


@dataclass(frozen=True)
class Calibration:
    """A calibration file as the sim uses it (module docstring)."""

    path: str
    sha256: str
    latency_s: float | None = None
    gain: float | None = None
    time_constant_s: float | None = None
    depth_terms: tuple[tuple[str, float], ...] = ()

    @property
    def servo_overrides(self) -> dict[str, float]:
        """``ServoConfig`` fields the servo block sets."""
        values = {
            "latency_s": self.latency_s,
            "velocity_gain": self.gain,
            "time_constant_s": self.time_constant_s,
        }
        return {k: v for k, v in values.items() if v is not None}

    def noise(self, base: Any) -> Any:
        """``base`` (a ``DepthNoiseConfig``) with the depth block's terms."""
        return replace(base, **dict(self.depth_terms)) if self.depth_terms else base

    def record(self) -> dict[str, Any]:
        """What results record about the calibration a run used: the file (path, SHA-256) and
        what the sim took from it (``servo``: the file's latency, gain and time constant it
        plays; ``depth``: the error model's terms it sets; each None where the file has no such
        block)."""
        values = (self.latency_s, self.gain, self.time_constant_s)
        servo = {k: v for k, v in zip(SERVO_KEYS, values, strict=True) if v is not None}
        return {
            "path": self.path,
            "sha256": self.sha256,
            "servo": servo or None,
            "depth": dict(self.depth_terms) or None,
        }


def load_calibration(path: str | Path) -> Calibration:
    """Read and check a calibration file (``ConfigError`` names what is wrong)."""
    from inspect_env.sensing.depth_noise import DepthNoiseConfig

    p = Path(path)
    data = read_calibration_file(p)
    servo = data.get("servo") or {}
    values: dict[str, float] = {}
    for key in SERVO_KEYS:
        if key in servo:
            v = servo[key]
            if not isinstance(v, int | float) or isinstance(v, bool):
                raise ConfigError(f"calibration {p}: servo.{key} must be a number, got {v!r}")
            values[key] = float(v)
    terms = (data.get("depth") or {}).get("terms") or {}
    valid = {f.name for f in fields(DepthNoiseConfig) if not f.name.endswith("_on")}
    unknown = sorted(set(terms) - valid)
    if unknown:
        raise ConfigError(
            f"calibration {p}: unknown depth terms {unknown}; valid: {', '.join(sorted(valid))}"
        )
    from inspect_env.robot.servo import ServoConfig

    try:
        depth = tuple(sorted((k, float(v)) for k, v in terms.items()))
        DepthNoiseConfig(**dict(depth))  # range checks
        cal = Calibration(str(p), hashlib.sha256(p.read_bytes()).hexdigest(), depth_terms=depth,
                          **values)  # fmt: skip
        replace(ServoConfig(), **cal.servo_overrides)  # range checks
    except (ConfigError, TypeError, ValueError) as exc:
        raise ConfigError(f"calibration {p}: {exc}") from exc
    return cal


def resolve_calibration(path: str | os.PathLike | None) -> str | None:
    """A command line's ``--calibration FILE`` (or a config file's ``calibration:``) checked
    now, before any work starts (``ConfigError`` naming the file and what is wrong with it),
    and made absolute, so worker processes elsewhere read the same file; None stays None."""
    if path is None:
        return None
    p = Path(path).expanduser().resolve()
    load_calibration(p)
    return str(p)


def calibration_record(path: str | os.PathLike | None) -> dict[str, Any] | None:
    """:meth:`Calibration.record` of the file at ``path``, None for none."""
    return None if path is None else load_calibration(path).record()
