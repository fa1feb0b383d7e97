"""`inspect-env bench env` runs its anchor and its batched rows (figures are not checked)."""

from __future__ import annotations

import importlib.util

import pytest

from inspect_env.evaluation import bench_env


def test_batched_row_counts_stepped_envs_and_sim_time():
    r = bench_env.bench_batched(num_envs=2, steps=4, perception_model="surrogate")
    assert r["steps_per_s"] > 0 and r["steps_per_cpu_s"] > 0
    # 8 env steps of 1/30 s each: RTF / steps_per_s is the control period.
    assert r["real_time_factor"] / r["steps_per_s"] == pytest.approx(1 / 30)


@pytest.mark.skipif(importlib.util.find_spec("imageio") is None, reason="imageio not installed")
def test_anchor_renders_depth_each_step():
    r = bench_env.bench_anchor(steps=3)
    assert r["steps_per_s"] > 0
    assert r["real_time_factor"] / r["steps_per_s"] == pytest.approx(0.05)  # Pusher-v5 dt


def test_targets_name_issue_24_bars_per_row():
    assert bench_env._targets("Lite batched x16, surrogate") == [
        ("core", 5000.0, ">= 5,000 steps/s/core")
    ]
    assert bench_env._targets("Lite batched x16, pipeline, analytic rays")[0][1] == 1000.0
    assert bench_env._targets("InspectSurfaceLite-v0, analytic rays") == [
        ("rtf_core", 15.0, "RTF >= 15")
    ]
    image = bench_env._targets("InspectSurface-v0 (image)")
    assert [t[1] for t in image] == [5.0, 6.0]
    assert bench_env._targets("Lite batched x32 in 2 workers, surrogate")[0][:2] == (
        "x_single",
        1.8,
    )
    assert bench_env._targets("InspectSurface-v0, ray-cast depth obs, analytic") == [
        ("rtf_core", 15.0, "RTF >= 15")
    ]
    assert bench_env._targets("Lite, surrogate perception") == []
