"""Optional extras of the package: what each one brings, and the one-line refusal without it.

``pip install inspect-env`` is the env, the controllers, the harness (eval, compare, sweep),
teleop and the twin, without torch. The rest is in extras (``pyproject.toml``):

======== =========================================== ==========================================
extra    what needs it                               brings (import names checked here)
======== =========================================== ==========================================
rl       ``inspect-env train``, ``eval --policy       stable-baselines3, torch, tensorboard,
         FILE.zip``, ``python -m rl_zoo3.train``      rl-zoo3, Optuna (``train --optimize``)
bench    ``inspect-env bench env`` (Pusher anchor)   imageio
ray      ``--ray`` of eval and sweep                 ray
video    ``gymnasium.wrappers.RecordVideo``          moviepy
real     ``inspect-env bridge`` on a real arm         ur_rtde, pyrealsense2
data     ``inspect-env dataset`` / ``train-bc``       minari, h5py (``evaluation/dataset.py``
                                                     says so itself)
======== =========================================== ==========================================

:func:`require` is called where a feature starts, so the refusal comes before any work and
names the extra, never a bare ``No module named 'torch'``.
"""

from __future__ import annotations

import importlib

from inspect_env.core.errors import MissingExtraError

EXTRAS: dict[str, tuple[str, ...]] = {
    "rl": ("stable_baselines3", "torch", "tensorboard"),  # rl_zoo3 only for python -m rl_zoo3
    "bench": ("imageio",),
    "ray": ("ray",),
    "video": ("moviepy",),
    "real": ("rtde_control", "rtde_receive", "pyrealsense2"),
    "data": ("minari", "h5py"),
}


def install_command(extra: str) -> str:
    return f"pip install 'inspect-env[{extra}]'"


def missing_modules(extra: str) -> list[str]:
    """The modules of ``extra`` that cannot be imported (imported to tell: a module that is
    there but broken counts as missing too, with the same fix)."""
    if extra not in EXTRAS:
        raise KeyError(f"unknown extra {extra!r}; valid: {', '.join(EXTRAS)}")
    gone = []
    for name in EXTRAS[extra]:
        try:
            importlib.import_module(name)
        except ImportError:
            gone.append(name)
    return gone


def require(extra: str, what: str) -> None:
    """``MissingExtraError`` ("WHAT needs the [EXTRA] extra: pip install ...") unless every
    module of ``extra`` imports."""
    if gone := missing_modules(extra):
        raise MissingExtraError(
            f"{what} needs the [{extra}] extra: {install_command(extra)} "
            f"(not importable: {', '.join(gone)})"
        )
