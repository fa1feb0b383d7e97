"""What made a result: code, command, packages, machine, time, and whether the run finished.

Every output that holds numbers (``inspect-env eval``'s ``results.json`` and ``report.md``, a
training run config, the bench output) carries the dict of :meth:`Provenance.as_dict`:

- ``code``: the git commit of the checkout the package runs from and whether its tree had
  uncommitted changes (``dirty``: modified tracked files or untracked files git does not
  ignore); ``None`` for both outside a git checkout (an installed wheel);
- ``command``: the command line exactly as typed (``sys.argv`` by default, shell-quoted);
- ``versions``: python, inspect-env and the packages that decide the numbers (``PACKAGES``);
- ``machine``: CPU model, usable and total cores, OS, and the OpenGL back end and renderer
  MuJoCo renders with (asked in a child process, so this process never holds a GL context
  that a later fork would inherit, see ``inspect_env.sensing.camera.DepthRenderer``);
- ``started_utc``, ``wall_s`` (since the start, at the time of the call) and ``complete``.

Nothing here raises: a fact that cannot be found is recorded as ``None`` or as the reason.
"""

from __future__ import annotations

import os
import platform
import shlex
import subprocess
import sys
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

# distribution names whose versions change results (the import name can differ)
PACKAGES = ("mujoco", "gymnasium", "stable-baselines3", "torch", "open3d", "numpy")
_SOURCE_DIR = Path(__file__).resolve().parent
_GL_PROBE = """
import os
from inspect_env.core.gl import choose_backend
choose_backend()  # as ``import inspect_env`` does
import mujoco
ctx = mujoco.GLContext(16, 16)
ctx.make_current()
from OpenGL import GL
print(os.environ.get("MUJOCO_GL", "default"))
print(GL.glGetString(GL.GL_RENDERER).decode())
ctx.free()
"""


def _git(args: Sequence[str], cwd: Path) -> str | None:
    try:
        done = subprocess.run(
            ["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout if done.returncode == 0 else None


def git_state(path: Path = _SOURCE_DIR) -> dict[str, Any]:
    """``{"commit": sha or None, "dirty": bool or None}`` of the git checkout holding ``path``."""
    commit = _git(["rev-parse", "HEAD"], path)
    if commit is None:
        return {"commit": None, "dirty": None}
    status = _git(["status", "--porcelain", "--untracked-files=normal"], path)
    return {"commit": commit.strip(), "dirty": None if status is None else bool(status.strip())}


def package_versions() -> dict[str, str | None]:
    """Versions of python, inspect-env and ``PACKAGES`` (``None``: not installed)."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in ("inspect-env", *PACKAGES):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else ``platform.processor()``)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def gl_renderer(timeout_s: float = 30.0) -> dict[str, str]:
    """``{"backend": MUJOCO_GL, "renderer": GL_RENDERER}`` from a child process, or the reason
    it could not be found in ``renderer``."""
    backend = os.environ.get("MUJOCO_GL", "default")
    try:
        done = subprocess.run(
            [sys.executable, "-c", _GL_PROBE],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
        )
    except (OSError, subprocess.SubprocessError) as exc:
        return {"backend": backend, "renderer": f"unknown ({type(exc).__name__})"}
    lines = done.stdout.strip().splitlines()
    if done.returncode != 0 or len(lines) < 2:
        last = (done.stderr.strip().splitlines() or ["no output"])[-1]
        return {"backend": backend, "renderer": f"unavailable ({last[:160]})"}
    return {"backend": lines[-2], "renderer": lines[-1]}


def machine(gl: bool = True) -> dict[str, Any]:
    """CPU, cores (usable by this process / in the machine), OS and, if ``gl``, the renderer."""
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    info: dict[str, Any] = {
        "cpu": cpu_model(),
        "cores_usable": usable,
        "cores_total": os.cpu_count(),
        "platform": platform.platform(),
        "hostname": platform.node(),
    }
    if gl:
        info["gl"] = gl_renderer()
    return info


class Provenance:
    """The provenance of one run, taken at its start; :meth:`as_dict` adds the time so far.

    ``argv``: the command line (default ``sys.argv``); ``gl``: whether to ask for the GL
    renderer (a child process, about a second)."""

    def __init__(self, argv: Sequence[str] | None = None, gl: bool = True) -> None:
        argv = list(sys.argv if argv is None else argv)
        if argv:
            argv[0] = Path(argv[0]).name
        self.command = shlex.join(argv)
        self.started = datetime.now(UTC)
        self._t0 = time.monotonic()
        self.static: dict[str, Any] = {
            "code": git_state(),
            "command": self.command,
            "cwd": os.getcwd(),
            "versions": package_versions(),
            "machine": machine(gl),
        }

    def as_dict(self, complete: bool, gl: dict[str, str] | None = None) -> dict[str, Any]:
        """JSON-friendly provenance: the facts above, start time, wall time so far, complete.
        ``gl``: the GL the run's rendering processes used, for ``machine.gl`` (a run whose
        workers render knows it only from them; the probe here would name this process's)."""
        static: dict[str, Any] = dict(self.static)
        if gl is not None:
            static["machine"] = {**self.static["machine"], "gl": dict(gl)}
        return {
            **static,
            "started_utc": self.started.isoformat(timespec="seconds"),
            "wall_s": round(time.monotonic() - self._t0, 3),
            "complete": bool(complete),
        }


def summary_lines(prov: dict[str, Any]) -> list[str]:
    """A few human lines of a provenance dict (for report.md and the bench output)."""
    code = prov.get("code", {})
    commit = code.get("commit") or "not a git checkout"
    dirty = " (uncommitted changes)" if code.get("dirty") else ""
    v = prov.get("versions", {})
    pkgs = ", ".join(f"{k} {v.get(k) or '-'}" for k in ("python", "inspect-env", *PACKAGES))
    m = prov.get("machine", {})
    gl = m.get("gl")
    gl_text = f"; GL {gl['backend']}: {gl['renderer']}" if gl else ""
    state = "complete" if prov.get("complete") else "PARTIAL (interrupted or failed)"
    return [
        f"- command: `{prov.get('command', '')}`",
        f"- code: {commit}{dirty}",
        f"- packages: {pkgs}",
        f"- machine: {m.get('cpu')}, {m.get('cores_usable')} of {m.get('cores_total')} cores, "
        f"{m.get('platform')}{gl_text}",
        f"- started {prov.get('started_utc')}, wall time {prov.get('wall_s', 0):.1f} s, {state}",
    ]
