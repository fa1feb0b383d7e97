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


def _named_rows():
    args = bench_env.argparse.Namespace(
        num_envs=2, steps=1, procs=1, batched_calls=1, anchor_steps=1, workers=1
    )
    return bench_env._rows(args)


def test_only_lite_leaves_the_anchor_out():
    names = [name for name, _ in bench_env.select_rows(_named_rows(), ["Lite"])]
    assert names and all("Lite" in name for name in names)
    assert bench_env.ANCHOR_ROW not in names


def test_only_anchor_keeps_it_first_and_no_only_keeps_every_row():
    rows = _named_rows()
    names = [name for name, _ in bench_env.select_rows(rows, ["surrogate", "anchor"])]
    assert names[0] == bench_env.ANCHOR_ROW and len(names) == 3
    assert bench_env.select_rows(rows, None) == rows


def test_main_only_lite_runs_no_pusher(monkeypatch, capsys):
    def no_anchor(*_a, **_k):
        raise AssertionError("the anchor ran under --only Lite")

    fake = {
        "steps_per_s": 10.0,
        "steps_per_cpu_s": 5.0,
        "real_time_factor": 0.3,
        "median_ms": 1.0,
        "p90_ms": 2.0,
    }
    monkeypatch.setattr(bench_env, "bench_anchor", no_anchor)
    monkeypatch.setattr(bench_env, "bench_variant", lambda *a, **k: dict(fake))
    assert bench_env.main(["--only", "InspectSurfaceLite", "--steps", "1"]) == 0
    out = capsys.readouterr().out
    assert "Pusher" not in out and "InspectSurfaceLite" in out


def test_targets_name_issue_24_bars_per_row():
    assert bench_env._targets("Lite batched x16, surrogate") == [
        ("core", 5000.0, ">= 5,000 steps/s/core")
    ]
    assert bench_env._targets("Lite batched x16, pipeline, analytic rays")[0][1] == 1000.0
    assert bench_env._targets("InspectSurfaceLite-v1, analytic rays") == [
        ("rtf_core", 15.0, "RTF >= 15")
    ]
    image = bench_env._targets("InspectSurface-v1 (image)")
    assert [t[1] for t in image] == [5.0, 6.0]
    assert bench_env._targets("Lite batched x32 in 2 workers, surrogate")[0][:2] == (
        "x_single",
        1.8,
    )
    assert bench_env._targets("InspectSurface-v1, ray-cast depth obs, analytic") == [
        ("rtf_core", 15.0, "RTF >= 15")
    ]
    assert bench_env._targets("Lite, surrogate perception") == []


def test_part_rows_are_judged_against_the_plane_row_of_the_same_id():
    """Issue 23's rows: each id's 35k-triangle part row beside its plane row, the part within
    1.5x of the plane's steps/s."""
    names = [name for name, _ in bench_env.select_rows(_named_rows(), ["plane", "part 35k"])]
    assert names == [f"{i}, {s}" for i, _ in bench_env.PART_ROW_IDS
                     for s in ("plane", "part 35k tri")]  # fmt: skip
    plane, part = "InspectSurfaceLite-v1, plane", "InspectSurfaceLite-v1, part 35k tri"
    medians = {plane: {"steps_per_s": 30.0}, part: {"steps_per_s": 20.0}}
    assert bench_env.part_verdict(part, medians) == "plane / part 1.50x: within 1.5x met"
    medians[part]["steps_per_s"] = 19.0
    assert bench_env.part_verdict(part, medians).endswith("NOT met")
    assert bench_env.part_verdict(plane, medians) == ""
    assert bench_env.part_verdict(part, {part: medians[part]}) == ""  # no plane row ran
    assert bench_env._targets(part) == []  # issue 24's targets are not this row's
