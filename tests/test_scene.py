"""Scene editing: every surface kind is where the episode put it, for rays and rendering."""

import mujoco
import numpy as np
import pytest

from inspect_env.camera import DepthRenderer, Intrinsics
from inspect_env.env import InspectSurfaceEnv
from inspect_env.surfaces import SURFACE_KINDS


@pytest.mark.parametrize("kind", SURFACE_KINDS)
def test_optical_axis_hits_the_drawn_surface_at_the_standoff(kind):
    env = InspectSurfaceEnv(preset="randomised", include_depth=False, surface_kinds=(kind,))
    for seed in range(4):
        _, info = env.reset(seed=seed)
        assert info["surface_kind"] == kind
        assert info["in_view"], (kind, seed)
        np.testing.assert_allclose(info["standoff_m"], env.cfg.standoff_m, atol=2e-3)
        np.testing.assert_allclose(info["error_deg"], info["initial_error_deg"], atol=0.3)


@pytest.mark.parametrize("kind", ["sphere", "wavy", "cyl_convex"])
def test_render_sees_the_surface_at_the_standoff(kind):
    env = InspectSurfaceEnv(preset="paper", include_depth=False, surface_kinds=(kind,),
                            initial_error_deg=(0.0, 0.0), mount_error_deg=0.0)
    env.reset(seed=1)
    renderer = DepthRenderer(env.model, Intrinsics.d405())
    depth = renderer.render(env.data)
    renderer.close()
    assert abs(float(depth[120, 212]) - env.cfg.standoff_m) < 3e-3


def test_env_renderer_follows_height_field_changes():
    env = InspectSurfaceEnv(preset="paper", include_depth=True, surface_kinds=("wavy", "cyl_concave"),
                            noise="ideal", render_mode="depth_array")
    for seed in range(4):
        env.reset(seed=seed)
        depth = env.render()
        assert abs(float(depth[120, 212]) - env.cfg.standoff_m) < 3e-3, seed
    env.close()
