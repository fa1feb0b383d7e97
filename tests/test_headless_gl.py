"""Rendering on a machine without a display and without MUJOCO_GL (issue 28 item 1).

``import inspect_env`` picks EGL before mujoco is imported (:mod:`inspect_env.core.gl`); the
subprocess tests run with ``MUJOCO_GL``, ``PYOPENGL_PLATFORM``, ``DISPLAY`` and
``WAYLAND_DISPLAY`` removed from the environment, as on a fresh headless server.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from inspect_env.core.gl import choose_backend, default_backend

GL_VARS = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY", "WAYLAND_DISPLAY")
CLI = Path(sys.executable).with_name("inspect-env")


def _bare_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in GL_VARS}


def _run(code: str, timeout_s: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        env=_bare_env(),
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )


@pytest.mark.parametrize(
    ("environ", "platform", "expected"),
    [
        ({}, "linux", "egl"),
        ({"PYOPENGL_PLATFORM": "osmesa"}, "linux", "osmesa"),
        ({"PYOPENGL_PLATFORM": "EGL"}, "linux", "egl"),
        ({"PYOPENGL_PLATFORM": "glx"}, "linux", None),  # the user's platform: left alone
        ({"MUJOCO_GL": "glfw"}, "linux", None),  # the user's choice, even without a display
        ({"MUJOCO_GL": ""}, "linux", None),
        ({"DISPLAY": ":0"}, "linux", None),
        ({"WAYLAND_DISPLAY": "wayland-0"}, "linux", None),
        ({}, "darwin", None),
        ({}, "win32", None),
    ],
)
def test_default_backend(environ, platform, expected):
    assert default_backend(environ, platform) == expected


def test_choose_backend_sets_pyopengl_to_match_and_keeps_a_set_one():
    env: dict[str, str] = {}
    choose_backend(env)
    if sys.platform.startswith("linux"):
        assert env == {"MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl"}
    env = {"MUJOCO_GL": "osmesa"}
    assert choose_backend(env) is None and env == {"MUJOCO_GL": "osmesa"}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="EGL fallback is Linux-only")
def test_env_renders_depth_and_rgb_without_display_or_mujoco_gl():
    done = _run(
        """
        import os
        import gymnasium as gym
        import numpy as np
        import inspect_env

        env = gym.make("InspectSurface-v1", render_mode="depth_array")
        obs, _ = env.reset(seed=0)
        depth = env.render()
        assert depth.shape == (240, 424) and np.isfinite(depth).all(), depth.shape
        seen = depth[depth > 0]
        assert seen.size > 0.5 * depth.size and 0.07 < np.median(seen) < 0.6, np.median(seen)
        env.close()
        env = gym.make("InspectSurfaceLite-v1", render_mode="rgb_array")
        env.reset(seed=0)
        env.step(np.zeros(6, np.float32))
        rgb = env.render()
        assert rgb.shape == (480, 640, 3) and rgb.dtype == np.uint8
        assert rgb.std() > 5, "a blank frame"
        env.close()
        print(os.environ["MUJOCO_GL"], os.environ["PYOPENGL_PLATFORM"])
        """
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == ["egl", "egl"]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="EGL fallback is Linux-only")
def test_mujoco_imported_first_is_named_not_a_glad_error():
    done = _run(
        """
        import mujoco
        import gymnasium as gym
        import inspect_env

        gym.make("InspectSurface-v1").reset(seed=0)
        """
    )
    assert done.returncode != 0
    last = done.stderr.strip().splitlines()[-1]
    assert "PerceptionError" in last and "MUJOCO_GL=egl" in last, last
    assert "gladLoadGL" not in done.stderr


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="EGL fallback is Linux-only")
@pytest.mark.skipif(not CLI.exists(), reason="inspect-env entry point not installed")
def test_eval_image_runs_without_display_or_mujoco_gl(tmp_path):
    argv = [str(CLI), "eval", "--image", "--scenario", "paper-40", "--episodes", "1"]
    argv += ["--duration", "1", "--workers", "1", "--no-plots", "--out", str(tmp_path / "r")]
    done = subprocess.run(
        argv, env=_bare_env(), capture_output=True, text=True, timeout=240, check=False
    )
    assert done.returncode == 0, (done.stdout + done.stderr)[-2000:]
    assert (tmp_path / "r" / "paper-40" / "results.json").is_file()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="EGL fallback is Linux-only")
@pytest.mark.skipif(
    importlib.util.find_spec("moviepy") is None, reason="RecordVideo needs the [video] extra"
)
def test_record_video_without_display_or_mujoco_gl(tmp_path):
    done = _run(
        f"""
        import gymnasium as gym
        import numpy as np
        import inspect_env
        from gymnasium.wrappers import RecordVideo

        env = RecordVideo(gym.make("InspectSurfaceLite-v1", render_mode="rgb_array"),
                          {str(tmp_path)!r}, disable_logger=True)
        env.reset(seed=0)
        for _ in range(5):
            env.step(np.zeros(6, np.float32))
        env.close()
        """
    )
    assert done.returncode == 0, done.stderr[-2000:]
    videos = list(tmp_path.glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="EGL fallback is Linux-only")
@pytest.mark.skipif(not CLI.exists(), reason="inspect-env entry point not installed")
@pytest.mark.skipif(importlib.util.find_spec("imageio") is None, reason="the anchor needs imageio")
def test_bench_env_anchor_renders_without_display_or_mujoco_gl():
    argv = [str(CLI), "bench", "env", "--only", "anchor", "--anchor-steps", "2"]
    done = subprocess.run(
        argv, env=_bare_env(), capture_output=True, text=True, timeout=240, check=False
    )
    assert done.returncode == 0, (done.stdout + done.stderr)[-2000:]
    assert "Pusher-v5" in done.stdout and "GL egl" in done.stdout
