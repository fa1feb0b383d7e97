"""D405 camera model: intrinsics, the MuJoCo depth render (planar z, metres, precision), the
lazy renderer across pickle/fork, and every term of the depth error model."""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import pickle
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import synthetic_depth as sd  # noqa: E402

from inspect_env.core.config import from_mapping  # noqa: E402
from inspect_env.core.constants import D405_MIN_Z_M  # noqa: E402
from inspect_env.core.errors import ConfigError, PerceptionError  # noqa: E402
from inspect_env.core.intrinsics import (  # noqa: E402
    D405_SUPPORTED_RESOLUTIONS,
    Intrinsics,
    d405_min_z_m,
)
from inspect_env.evaluation.bench_perception import build_scene, true_normal_cam  # noqa: E402
from inspect_env.sensing.camera import (  # noqa: E402
    DEPTH_UNUSED_RENDER_FLAGS,
    DEPTH_ZFAR_M,
    DEPTH_ZNEAR_M,
    DepthRenderer,
    fovy_deg,
    set_depth_clip,
)
from inspect_env.sensing.depth_noise import (  # noqa: E402
    NOISE_PRESETS,
    DepthEpisodeError,
    DepthNoiseConfig,
    apply_depth_noise,
    sample_episode_error,
)

IDEAL, D405 = NOISE_PRESETS["ideal"], NOISE_PRESETS["d405"]
INTR = Intrinsics.d405()


def only(**on: bool) -> DepthNoiseConfig:
    return replace(IDEAL, **{f"{k}_on": v for k, v in on.items()})


def frontal(z_m: float, intr: Intrinsics = INTR) -> np.ndarray:
    return np.full(intr.shape, z_m, dtype=np.float32)


# --- intrinsics ---------------------------------------------------------------------------


@pytest.mark.parametrize("w,h", D405_SUPPORTED_RESOLUTIONS)
def test_d405_intrinsics_scale_the_848_calibration(w, h):
    intr = Intrinsics.d405(w, h)
    assert intr.fx == intr.fy == pytest.approx(426.6 * w / 848)
    assert (intr.cx, intr.cy) == ((w - 1) / 2, (h - 1) / 2)
    assert intr.shape == (h, w)


def test_default_is_424x240_the_848_calibration_decimated_by_two():
    assert INTR == Intrinsics.d405(424, 240)
    assert INTR.fx == pytest.approx(213.3)


def test_bad_intrinsics_raise_config_errors():
    for w, h in ((0, 240), (424, 100), (True, 240)):
        with pytest.raises(ConfigError):
            Intrinsics.d405(w, h)
    with pytest.raises(ConfigError):
        Intrinsics(-1.0, 1.0, 0.0, 0.0, 10, 10)
    with pytest.raises(ConfigError):
        Intrinsics(1.0, 1.0, math.nan, 0.0, 10, 10)


def test_from_realsense_reads_the_rs2_fields():
    rs = SimpleNamespace(width=848, height=480, fx=426.6, fy=426.1, ppx=423.2, ppy=239.7)
    intr = Intrinsics.from_realsense(rs)
    assert (intr.fx, intr.fy, intr.cx, intr.cy, intr.width) == (426.6, 426.1, 423.2, 239.7, 848)


def test_fovy_matches_fy_and_the_datasheet_fov():
    for w, h in D405_SUPPORTED_RESOLUTIONS:
        intr = Intrinsics.d405(w, h)
        fy = 0.5 * h / math.tan(math.radians(fovy_deg(intr)) / 2)
        assert fy == pytest.approx(intr.fy, rel=1e-12)
    assert 57.0 < fovy_deg(INTR) < 60.0  # datasheet: about 58 deg vertical


def test_min_z_follows_the_datasheet_table():
    for (w, _), z in D405_MIN_Z_M.items():
        assert d405_min_z_m(w) == pytest.approx(z)
    assert 0.040 < d405_min_z_m(500) < 0.055


# --- MuJoCo render ------------------------------------------------------------------------


def _render(tilt_deg: float, height_m: float, intr: Intrinsics = INTR):
    model = build_scene(intr, tilt_deg, height_m)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    r = DepthRenderer(model, intr)
    try:
        depth = r.render(data)
    finally:
        r.close()
    truth = sd.plane(intr, height_m, true_normal_cam(model, data)).depth_m
    return depth, truth


def test_set_depth_clip_is_relative_to_extent():
    model = build_scene(INTR)
    model.stat.extent = 2.5
    set_depth_clip(model, 0.01, 3.0)
    assert model.vis.map.znear * model.stat.extent == pytest.approx(0.01)
    assert model.vis.map.zfar * model.stat.extent == pytest.approx(3.0)
    with pytest.raises(ConfigError):
        set_depth_clip(model, 0.5, 0.1)
    assert DEPTH_ZNEAR_M < min(D405_MIN_Z_M.values()) and DEPTH_ZFAR_M > D405.far_z_m


@pytest.mark.parametrize("tilt_deg", [0.0, 40.0])
def test_render_is_planar_z_in_metres_and_precise_over_the_d405_range(tilt_deg):
    """Render error << sensor noise over 0.07-0.5 m (measured max ~4e-7 m on Mesa llvmpipe)."""
    for height_m in (0.07, 0.1, 0.2, 0.3, 0.5):
        depth, truth = _render(tilt_deg, height_m)
        assert depth.dtype == np.float32 and depth.shape == INTR.shape
        seen = (truth > 0.065) & (truth < 0.55) & (depth > 0)
        assert seen.mean() > 0.5
        err = np.abs(depth[seen] - truth[seen]).max()
        sigma_min = 0.07**2 * 0.08 / (426.6 * 0.018)  # axial noise at 0.07 m: 5.1e-5 m
        assert err < 2e-6, err  # < 1/25 sigma at the nearest depth, < 1/50 depth unit
        assert err < sigma_min / 25


def test_background_reads_zero():
    depth, truth = _render(40.0, 0.1)  # the tilted box ends inside the view
    assert np.all(depth[truth == 0] == 0)
    assert np.any(depth == 0)


def test_renderer_is_lazy_picklable_and_checks_the_camera():
    model = build_scene(INTR)
    r = DepthRenderer(model, INTR)
    assert r._renderer is None  # no GL context before the first render
    r2 = pickle.loads(pickle.dumps(r))
    assert r2._renderer is None
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with pytest.raises(PerceptionError, match="fovy"):
        DepthRenderer(model, Intrinsics(300.0, 300.0, 211.5, 119.5, 424, 240)).render(data)
    with pytest.raises(PerceptionError, match="centre"):
        DepthRenderer(model, replace(INTR, cx=200.0)).render(data)
    with pytest.raises(PerceptionError, match="no camera"):
        DepthRenderer(model, INTR, camera="nope").render(data)


def _child_render(queue, renderer, data):
    try:
        queue.put(float(renderer.render(data)[120, 212]))
    except PerceptionError as e:
        queue.put(str(e))


def _fork_render(renderer, data):
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_child_render, args=(q, renderer, data))
    p.start()
    out = q.get(timeout=60)
    p.join(timeout=60)
    assert p.exitcode == 0
    return out


def test_a_process_that_rendered_cannot_fork_renderers_and_says_so():
    model = build_scene(INTR, 0.0, 0.25)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    r = DepthRenderer(model, INTR)
    parent = float(r.render(data)[120, 212])  # the parent now holds a GL context
    assert "fork" in _fork_render(r, data)  # a clear error, not a hang in the driver
    assert float(r.render(data)[120, 212]) == pytest.approx(parent)  # parent unaffected
    r.close()


_FRESH_PROCESS = """
import multiprocessing as mp, os, sys
os.environ.setdefault("MUJOCO_GL", "egl")
import mujoco
sys.path.insert(0, {tests!r})
import test_camera as t
model = t.build_scene(t.INTR, 0.0, 0.25)
data = mujoco.MjData(model)
mujoco.mj_forward(model, data)
r = t.DepthRenderer(model, t.INTR)  # no GL context yet
forked = t._fork_render(r, data)
ctx = mp.get_context("spawn")
q = ctx.Queue()
p = ctx.Process(target=t._child_render, args=(q, r, data))  # r and data are pickled
p.start()
spawned = q.get(timeout=120)
p.join(timeout=60)
print(forked, spawned, float(r.render(data)[120, 212]), p.exitcode)
"""


def test_lazy_renderer_renders_in_forked_and_spawned_workers():
    import subprocess
    import sys

    script = _FRESH_PROCESS.format(tests=os.path.dirname(__file__))
    out = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "MUJOCO_GL": os.environ["MUJOCO_GL"]},
    )
    assert out.returncode == 0, out.stderr
    forked, spawned, parent, exitcode = out.stdout.split()
    for value in (forked, spawned, parent):
        assert float(value) == pytest.approx(0.25, abs=1e-6)
    assert exitcode == "0"


# --- error model --------------------------------------------------------------------------


def test_ideal_preset_is_the_identity_except_no_data_to_zero():
    f = sd.sphere(INTR, 0.3, sd.normal_from_tilt(0.4), 0.1)
    d = f.depth_m.astype(np.float32)
    d[0, :5] = np.nan
    d[1, :5] = np.inf
    out = apply_depth_noise(d, INTR, IDEAL, np.random.default_rng(0))
    assert out.dtype == np.float32
    assert np.all(out[:2, :5] == 0)
    ok = np.isfinite(d)
    assert np.array_equal(out[ok], d[ok])
    assert apply_depth_noise(f.depth_m, INTR, IDEAL, np.random.default_rng(0)).dtype == np.float64


@pytest.mark.parametrize("w,h", [(424, 240), (848, 480)])
@pytest.mark.parametrize("z", [0.2, 0.5])
def test_axial_sigma_is_z2_dd_over_fb_at_any_resolution(z, w, h):
    intr = Intrinsics.d405(w, h)
    out = apply_depth_noise(frontal(z, intr), intr, only(axial=True), np.random.default_rng(1))
    expected = z**2 * 0.08 / (426.6 * 0.018)  # 0.42 mm at 0.2 m, 2.6 mm at 0.5 m
    assert np.std(out) == pytest.approx(expected, rel=0.03)
    assert abs(np.mean(out) - z) < 0.05 * expected


def test_quantisation_to_depth_units_of_0p1_mm():
    f = sd.plane(INTR, 0.3, sd.normal_from_tilt(0.5))
    out = apply_depth_noise(f.depth_m, INTR, only(quantise=True), np.random.default_rng(0))
    units = out / 1e-4
    assert np.allclose(units, np.rint(units), atol=1e-6)
    assert np.abs(out - f.depth_m).max() <= 0.5e-4 + 1e-9


def test_range_limits_by_resolution():
    cfg = only(range=True)
    for (w, h), z_min in D405_MIN_Z_M.items():
        intr = Intrinsics.d405(w, h)
        near = apply_depth_noise(frontal(z_min * 0.95, intr), intr, cfg, np.random.default_rng(0))
        ok = apply_depth_noise(frontal(z_min * 1.05, intr), intr, cfg, np.random.default_rng(0))
        assert np.all(near == 0) and np.all(ok > 0)
    far = apply_depth_noise(frontal(1.05), INTR, cfg, np.random.default_rng(0))
    assert np.all(far == 0)


def test_hole_fractions_random_and_low_texture():
    rng = np.random.default_rng(2)

    def hole_fraction(n_frames: int, **off: float) -> float:
        cfg = replace(only(holes=True), **off)
        return float(
            np.mean(
                [
                    (apply_depth_noise(frontal(0.3), INTR, cfg, rng) == 0).mean()
                    for _ in range(n_frames)
                ]
            )
        )

    frac_r = hole_fraction(20, low_texture_fraction=0.0)
    frac_t = hole_fraction(200, random_hole_fraction=0.0)
    assert frac_r == pytest.approx(0.005 * (1 - 0.005 / 2), rel=0.1)  # draws with replacement
    assert frac_t == pytest.approx(0.02, rel=0.3)


def test_low_texture_holes_are_blobs_not_salt():
    cfg = replace(only(holes=True), random_hole_fraction=0.0, low_texture_fraction=0.1)
    hole = apply_depth_noise(frontal(0.3), INTR, cfg, np.random.default_rng(3)) == 0
    # In a blob most neighbours of a hole are holes; for i.i.d. holes only 10 % would be.
    assert (hole[:, 1:] & hole[:, :-1]).sum() / max(hole.sum(), 1) > 0.8


def test_flying_pixels_mix_the_two_sides_of_a_depth_edge_only():
    d = frontal(0.4)
    d[:, : INTR.width // 2] = 0.2
    out = apply_depth_noise(d, INTR, only(flying=True), np.random.default_rng(4))
    mixed = (out > 0.2) & (out < 0.4)
    cols = np.nonzero(mixed)[1]
    assert set(cols) <= {INTR.width // 2 - 1, INTR.width // 2}
    assert 0.3 < mixed.sum() / INTR.height < 0.7  # one pixel per edge pair, probability 0.5
    assert np.array_equal(out[~mixed], d[~mixed])


def _error_autocorr(cfg, lag_px: int) -> float:
    out = apply_depth_noise(frontal(0.3), INTR, cfg, np.random.default_rng(5))
    e = 1.0 / out - 1.0 / 0.3
    e -= e.mean()
    return float((e[:, lag_px:] * e[:, :-lag_px]).mean() / (e * e).mean())


def test_correlated_error_is_spatially_correlated_and_axial_is_not():
    assert _error_autocorr(only(correlated=True), 10) > 0.8
    assert abs(_error_autocorr(only(axial=True), 10)) < 0.05


def test_systematic_error_is_fixed_per_episode_and_drawn_from_the_given_rng():
    ep1 = sample_episode_error(D405, np.random.default_rng(7))
    assert ep1 == sample_episode_error(D405, np.random.default_rng(7))
    assert (
        sample_episode_error(replace(D405, systematic_on=False), np.random.default_rng(7))
        == DepthEpisodeError()
    )
    cfg = only(systematic=True)
    a = apply_depth_noise(frontal(0.3), INTR, cfg, np.random.default_rng(0), ep1)
    b = apply_depth_noise(frontal(0.3), INTR, cfg, np.random.default_rng(1), ep1)
    assert np.array_equal(a, b) and not np.allclose(a, 0.3)
    # A disparity tilt tilts a frontal plane: the depth varies linearly across the image.
    slope_x = np.polyfit(np.arange(INTR.width), a[INTR.height // 2], 1)[0]
    assert slope_x != 0.0


def test_noise_is_reproducible_and_ignores_the_global_rng():
    f = sd.plane(INTR, 0.3, sd.normal_from_tilt(0.3)).depth_m.astype(np.float32)
    ep = sample_episode_error(D405, np.random.default_rng(0))
    np.random.seed(1)  # noqa: NPY002 (the global RNG must not matter)
    a = apply_depth_noise(f, INTR, D405, np.random.default_rng(9), ep)
    np.random.seed(2)  # noqa: NPY002
    b = apply_depth_noise(f, INTR, D405, np.random.default_rng(9), ep)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, apply_depth_noise(f, INTR, D405, np.random.default_rng(10), ep))


def test_noise_config_rejects_unknown_and_bad_values():
    with pytest.raises(ConfigError, match="valid options"):
        from_mapping(DepthNoiseConfig, {"axial_sigma": 1.0})
    for bad in (
        {"axial_scale": -1.0},
        {"axial_on": 1},
        {"far_z_m": 0.0},
        {"flying_probability": 2.0},
    ):
        with pytest.raises(ConfigError):
            from_mapping(DepthNoiseConfig, bad)
    assert set(NOISE_PRESETS) == {"ideal", "d405", "d405-no-systematic"}
    assert not NOISE_PRESETS["d405-no-systematic"].systematic_on
    with pytest.raises(TypeError):
        NOISE_PRESETS["x"] = IDEAL  # type: ignore[index]


def test_noise_rejects_malformed_frames():
    rng = np.random.default_rng(0)
    for bad in (np.zeros((240, 424), np.uint16), np.zeros((240, 423)), np.zeros(10), [[0.3]]):
        with pytest.raises(PerceptionError):
            apply_depth_noise(bad, INTR, D405, rng)


def test_a_crop_gets_the_noise_of_its_full_frame():
    """Scale comes from fx, not the width: the env's ROI crop (shifted principal point)."""
    crop = Intrinsics(INTR.fx, INTR.fy, INTR.cx - 176, INTR.cy - 84, 72, 72)
    out = apply_depth_noise(frontal(0.5, crop), crop, only(axial=True), np.random.default_rng(1))
    assert np.std(out) == pytest.approx(0.5**2 * 0.08 / (426.6 * 0.018), rel=0.1)
    near = apply_depth_noise(frontal(0.045, crop), crop, only(range=True), np.random.default_rng(1))
    assert np.all(near > 0)  # 424x240 min-Z is 40 mm


def test_depth_renderer_skips_the_passes_depth_does_not_need_and_reads_the_same_depth():
    """Shadows, reflections, the skybox, fog and haze are off in the depth render; turned back
    on, the depth of the env's scenes (the randomised surfaces, their table) is the same to the
    bit: they colour pixels and never write the depth that is read."""
    import gymnasium as gym

    import inspect_env  # noqa: F401  (registers the ids)

    env = gym.make("InspectSurface-v1").unwrapped
    for seed in (0, 1, 2):
        env.reset(seed=seed)
        fast = env.sensor.render_depth(env.data)
        scene = env.sensor._renderer._renderer.scene
        flags = [int(getattr(mujoco.mjtRndFlag, f)) for f in DEPTH_UNUSED_RENDER_FLAGS]
        assert not scene.flags[flags].any()
        scene.flags[flags] = 1
        full = env.sensor.render_depth(env.data)
        scene.flags[flags] = 0
        assert (fast > 0).mean() > 0.5 and np.array_equal(fast, full)
    env.close()
