"""The OpenGL backend MuJoCo renders with, chosen before ``mujoco`` is first imported.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is imported, and picks its GL context class
then; unset, it takes GLFW, which needs a display, and the first render on a machine without
one dies in ``gladLoadGL``. So ``import inspect_env`` calls :func:`choose_backend` before
anything imports mujoco: on Linux with ``MUJOCO_GL`` unset and neither ``DISPLAY`` nor
``WAYLAND_DISPLAY`` set, it sets ``MUJOCO_GL=egl`` (or ``osmesa`` where ``PYOPENGL_PLATFORM``
already names it) and ``PYOPENGL_PLATFORM`` to match. A ``MUJOCO_GL`` the user set is never
changed, and neither is a ``PYOPENGL_PLATFORM`` that names another platform. Where mujoco was
imported before inspect_env with the display backend and there is no display,
:func:`rendering_problem` names that, so the renderers raise it in one line instead of
``gladLoadGL error``.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping, MutableMapping

HEADLESS_BACKENDS = ("egl", "osmesa")


def has_display(environ: Mapping[str, str]) -> bool:
    """Whether an X11 or Wayland display is named in ``environ``."""
    return bool(environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"))


def default_backend(environ: Mapping[str, str], platform: str) -> str | None:
    """The ``MUJOCO_GL`` to set for ``environ`` on ``platform`` (``sys.platform``), or None to
    leave MuJoCo's own choice: ``MUJOCO_GL`` already set, a display, not Linux, or a
    ``PYOPENGL_PLATFORM`` that names a platform other than the headless ones."""
    if "MUJOCO_GL" in environ or not platform.startswith("linux") or has_display(environ):
        return None
    pyopengl = environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    if not pyopengl:
        return "egl"
    return pyopengl if pyopengl in HEADLESS_BACKENDS else None


def choose_backend(environ: MutableMapping[str, str] | None = None) -> str | None:
    """Set ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``) in ``environ`` (default ``os.environ``)
    where :func:`default_backend` says so; returns what was set, or None.

    Nothing is set in ``os.environ`` once mujoco is imported: it has chosen already, and a
    variable naming another backend would only mislead (the provenance records it).
    """
    if environ is None and "mujoco" in sys.modules:
        return None
    env = os.environ if environ is None else environ
    backend = default_backend(env, sys.platform)
    if backend is not None:
        env["MUJOCO_GL"] = backend
        env.setdefault("PYOPENGL_PLATFORM", backend)
    return backend


def rendering_problem() -> str | None:
    """Why rendering in this process would fail before it starts, or None.

    Catches the one case :func:`choose_backend` cannot mend: mujoco imported (by the user,
    before ``import inspect_env``) with ``MUJOCO_GL`` unset on a machine without a display.
    """
    mujoco = sys.modules.get("mujoco")
    if mujoco is None or has_display(os.environ) or not sys.platform.startswith("linux"):
        return None
    context = getattr(mujoco, "GLContext", None)
    if context is not None and getattr(context, "__module__", "").startswith("mujoco.glfw"):
        return (
            "no display, and mujoco was imported before inspect_env with MUJOCO_GL unset, so it "
            "took the display backend (GLFW): set MUJOCO_GL=egl (or osmesa) in the environment, "
            "or import inspect_env before mujoco"
        )
    return None
