"""The files of a sweep that make it resumable: ``sweep.json`` and ``episodes.jsonl``.

``sweep.json`` holds the sweep as asked, its settings and the calibration file it plays
(``calibration``: path, SHA-256, servo, depth terms; null for none); a folder is resumed only by
the same sweep (a field added to the sweep since the folder was written, at its default, leaves
it the same sweep). ``episodes.jsonl`` gets one line per finished episode (setting index, seed,
results.json record), written, flushed and ``fsync``-ed before the parent counts the episode
done, so a kill at any moment loses at most the line being written: a last line without its
newline is cut off on reopening and its episode runs again. Episodes that failed for good are
not written, so a resume tries them again.
"""

from __future__ import annotations

import json
import os
from dataclasses import MISSING, asdict, fields
from pathlib import Path
from typing import Any

from inspect_env.core.errors import ConfigError


def open_store(out: Path, spec: Any, settings: list[dict]) -> dict[tuple[int, int], dict]:
    """Create ``out`` for ``spec`` (a ``sweep.SweepSpec``), or reopen it to resume: the
    finished episodes by ``(setting index, seed)``. ``ConfigError`` if ``out`` holds another
    sweep."""
    from inspect_env.envs.calibration_file import calibration_record

    meta = out / "sweep.json"
    # the calibration the sweep plays (path, SHA-256, servo, depth terms), or None
    calibration = calibration_record(getattr(spec, "calibration", None))
    want = {"spec": asdict(spec), "settings": settings, "calibration": calibration}
    if meta.is_file():
        have, want_json = json.loads(meta.read_text()), json.loads(json.dumps(want))
        if isinstance(have.get("spec"), dict):
            have["spec"] = {**_added_at_default(spec, have["spec"]), **have["spec"]}
        if have != want_json:  # compared as stored (tuples are JSON lists)
            spec = want_json["spec"]
            diff = [k for k in spec if have.get("spec", {}).get(k) != spec[k]]
            raise ConfigError(
                f"{out} holds a different sweep (differs in: {', '.join(diff) or 'settings'}); "
                "give another --out, or the same arguments to resume it"
            )
    else:
        from inspect_env.evaluation.report import prepare_out_dir

        prepare_out_dir(out)
        meta.write_text(json.dumps(want, indent=2) + "\n")
    return _read_episodes(out / "episodes.jsonl")


def _added_at_default(spec: Any, stored: dict[str, Any]) -> dict[str, Any]:
    """The fields of ``spec`` that a sweep.json written before they existed lacks, where
    ``spec`` has them at their defaults (what the older code ran), so such a sweep resumes."""
    return {
        f.name: json.loads(json.dumps(f.default))
        for f in fields(spec)
        if f.name not in stored and f.default is not MISSING and getattr(spec, f.name) == f.default
    }


def _read_episodes(path: Path) -> dict[tuple[int, int], dict]:
    """The finished episodes; a last line cut short by a kill is cut off the file."""
    done: dict[tuple[int, int], dict] = {}
    if not path.is_file():
        return done
    raw = path.read_bytes()
    keep = raw[: raw.rfind(b"\n") + 1]
    if len(keep) != len(raw):
        with path.open("r+b") as f:
            f.truncate(len(keep))
    for line in keep.decode().splitlines():
        row = json.loads(line)
        done.setdefault((row["setting"], row["seed"]), row["record"])
    return done


class Appender:
    """Appends one line per finished episode, flushed and synced before the next."""

    def __init__(self, path: Path) -> None:
        self.f = path.open("a")

    def add(self, setting: int, seed: int, record: dict) -> None:
        from inspect_env.evaluation.report import jsonable

        row = {"setting": setting, "seed": seed, "record": jsonable(record)}
        self.f.write(json.dumps(row, allow_nan=False) + "\n")
        self.f.flush()
        os.fsync(self.f.fileno())

    def close(self) -> None:
        self.f.close()
