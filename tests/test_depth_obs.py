"""The ray-cast depth observation of the image env (``depth_obs_source="raycast"``): the same
layout as the rendered one, the same image where the geometry is the same, no render."""

from __future__ import annotations

import numpy as np
import pytest

from inspect_env.core.errors import ConfigError
from inspect_env.envs.env import InspectSurfaceEnv
from inspect_env.envs.observation import encode_depth


@pytest.mark.parametrize(("kind", "min_equal"), [("plane", 1.0), ("wavy", 1.0), ("sphere", 0.99)])
def test_raycast_depth_obs_matches_the_decimated_render(kind, min_equal):
    """Noise off: the ray-cast observation equals the rendered frame's decimation to one
    uint8 level (2.4 mm); on the sphere the render's tessellated silhouette differs from the
    exact sphere on its outline pixels (measured 0.5 %)."""
    env = InspectSurfaceEnv(
        include_depth=True, depth_obs_source="raycast", noise="ideal", surface_kinds=(kind,)
    )
    obs, _ = env.reset(seed=3)
    assert env.observation_space["depth"].contains(obs["depth"])
    assert env.sensor._renderer is None  # nothing was rendered
    ref = encode_depth(env.sensor.render_depth(env.data), env.obs_cfg)
    diff = np.abs(obs["depth"].astype(int) - ref.astype(int))
    assert (diff <= 1).mean() >= min_equal
    assert (obs["depth"] > 0).mean() > 0.9
    env.close()


def test_raycast_depth_obs_steps_with_noise_and_estimates():
    env = InspectSurfaceEnv(include_depth=True, depth_obs_source="raycast")
    obs, _ = env.reset(seed=1)
    frames = []
    for _ in range(5):
        obs, *_ = env.step(np.zeros(6))
        frames.append(obs["depth"].copy())
    assert all(f.shape == (60, 106, 1) for f in frames)
    assert any(not np.array_equal(frames[0], f) for f in frames[1:])  # per-frame noise
    assert obs["perception_valid"][0] in (0.0, 1.0)
    env.close()


def test_bad_depth_obs_options_are_refused():
    with pytest.raises(ConfigError, match="depth_obs_source"):
        InspectSurfaceEnv(include_depth=True, depth_obs_source="pixels")
    with pytest.raises(ConfigError, match="renders nothing"):
        InspectSurfaceEnv(include_depth=True, depth_obs_source="raycast", depth_source="render")
