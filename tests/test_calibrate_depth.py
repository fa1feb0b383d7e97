"""``inspect-env calibrate depth``: the D405 error model's terms recovered from synthetic flat-
target frames made by the model itself with known terms, and bad input refused in one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from inspect_env.calibration.depth import DepthCalibrationError, fit_depth, load_frames
from inspect_env.cli.calibrate import main as calibrate_main
from inspect_env.core.intrinsics import Intrinsics
from inspect_env.real.recording import depth_to_raw
from inspect_env.sensing.depth_noise import NOISE_PRESETS, DepthEpisodeError, apply_depth_noise

INTR = Intrinsics.d405(424, 240)
DISTANCES = (0.15, 0.25, 0.4)
BIAS_PX = 0.05


def _frames(z_m: float, n: int, rng: np.random.Generator, edge: bool = True) -> np.ndarray:
    """A flat plate at ``z_m`` (fronto-parallel), a wall 0.2 m behind it at the right."""
    truth = np.full((INTR.height, INTR.width), z_m, np.float32)
    if edge:
        truth[:, 300:] = z_m + 0.2
    episode = DepthEpisodeError(bias_px=BIAS_PX)
    cfg = NOISE_PRESETS["d405"]
    return np.stack(
        [depth_to_raw(apply_depth_noise(truth, INTR, cfg, rng, episode), 1e-4) for _ in range(n)]
    )


def _npz(path: Path, depth: np.ndarray, **extra) -> Path:
    intr = {"fx": INTR.fx, "fy": INTR.fy, "cx": INTR.cx, "cy": INTR.cy}
    np.savez_compressed(path, depth=depth, depth_scale=1e-4, **{**intr, **extra})
    return path


@pytest.fixture(scope="module")
def flat_target(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rng = np.random.default_rng(0)
    depth = np.concatenate([_frames(z, 40, rng) for z in DISTANCES])
    return _npz(tmp_path_factory.mktemp("depth") / "flat.npz", depth)


def test_every_term_is_recovered_within_10_percent(flat_target: Path, tmp_path: Path) -> None:
    out = tmp_path / "calib.yml"
    args = ["depth", str(flat_target), "--distances", ",".join(map(str, DISTANCES))]
    assert calibrate_main([*args, "--out", str(out)]) == 0
    depth = yaml.safe_load(out.read_text())["depth"]
    truth = NOISE_PRESETS["d405"]
    expected = {
        "subpixel_px": truth.subpixel_px,
        "correlated_sigma_px": truth.correlated_sigma_px,
        "random_hole_fraction": truth.random_hole_fraction,
        "low_texture_fraction": truth.low_texture_fraction,
        "flying_probability": truth.flying_probability,
        "bias_sigma_px": BIAS_PX,
    }
    for name, value in expected.items():
        assert depth["terms"][name] == pytest.approx(value, rel=0.10), name
    assert depth["measured"]["bias_px"] == pytest.approx(BIAS_PX, rel=0.10)
    assert [r["distance_m"] for r in depth["report"]] == pytest.approx(DISTANCES, abs=1e-3)
    for r in depth["report"]:  # the fitted model predicts what was measured
        assert r["axial_std_m_model"] == pytest.approx(r["axial_std_m_measured"], rel=0.10)
        assert r["hole_fraction_model"] == pytest.approx(r["hole_fraction_measured"], rel=0.15)
    stds = [r["axial_std_m_measured"] for r in depth["report"]]
    assert stds[2] / stds[0] == pytest.approx((0.4 / 0.15) ** 2, rel=0.1)  # sigma ~ Z^2


def test_without_distances_or_edges_those_terms_are_named_not_guessed(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    depth = np.concatenate([_frames(z, 12, rng, edge=False) for z in (0.2, 0.3)])
    result = fit_depth(load_frames(_npz(tmp_path / "plain.npz", depth)))
    assert "bias_sigma_px" not in result["terms"] and "flying_probability" not in result["terms"]
    assert any("flying" in n for n in result["not_fitted"])
    assert any("--distances" in n for n in result["not_fitted"])


def _refused(capsys, tmp_path: Path, source: Path, words: str, *extra: str) -> None:
    out = tmp_path / "calib.yml"
    assert calibrate_main(["depth", str(source), "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and len(err.splitlines()) == 1 and "nothing written" in err, err
    assert not out.exists()


def test_bad_input_is_refused_in_one_line_and_nothing_is_written(tmp_path: Path, capsys) -> None:
    rng = np.random.default_rng(2)
    good = np.concatenate([_frames(z, 12, rng, edge=False) for z in (0.2, 0.3)])
    bumpy = good.copy()  # a scene, not a flat target: a bump of +-15 mm across the view
    u = np.arange(INTR.width)
    bumpy = (bumpy + (150 * np.sin(u / 20.0)).astype(np.int32)).clip(1, None).astype(np.uint16)
    _refused(capsys, tmp_path, _npz(tmp_path / "b.npz", bumpy), "no flat target in view")
    wrong = tmp_path / "w.npz"
    np.savez(wrong, depth=good, depth_scale=1e-4, fx=INTR.fx, fy=INTR.fy, cx=848.0, cy=INTR.cy)
    _refused(capsys, tmp_path, wrong, "intrinsics do not fit the 424x240 frames")
    empty = _npz(tmp_path / "e.npz", np.zeros((0, 240, 424), np.uint16))
    _refused(capsys, tmp_path, empty, "N >= 1")
    full = _npz(tmp_path / "t.npz", good)
    cut = tmp_path / "cut.npz"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    _refused(capsys, tmp_path, cut, "not a readable .npz")
    one = _npz(tmp_path / "one.npz", good[:12])
    _refused(capsys, tmp_path, one, "need a flat target at >= 2 distances")
    _refused(capsys, tmp_path, full, "1 --distances for 2 distances", "--distances", "0.2")
    with pytest.raises(DepthCalibrationError, match="need >= 10"):
        fit_depth(load_frames(_npz(tmp_path / "few.npz", np.concatenate([good[:5], good[12:17]]))))


# --- RealSense recordings (pyrealsense2 playback) ------------------------------------------------
ROS1_BAG = Path(__file__).parent / "data" / "flat_target_ros1.bag"
ROS1_BAG_FRAMES_SHA256 = "8ee55dd067e6a12b770242098be44f710cd77ab9bc208af2f3cf04ca09c77c89"


def test_a_realsense_recording_fits_as_the_npz_of_the_same_frames(tmp_path: Path) -> None:
    """Frames recorded through pyrealsense2 (a software depth sensor and ``rs.recorder``: the
    .db3 that librealsense >= 2.56 writes, or a .bag before it) load back bit for bit, with
    the recorded depth unit and intrinsics, and give the fit of the same frames in a .npz."""
    pytest.importorskip("pyrealsense2")
    from realsense_recording import recorder_suffix, write_realsense_recording

    rng = np.random.default_rng(3)
    depth = np.concatenate([_frames(z, 10, rng) for z in (0.2, 0.3)])
    rec = tmp_path / f"flat{recorder_suffix()}"
    write_realsense_recording(rec, depth, 1e-4, INTR.fx, INTR.fy, INTR.cx, INTR.cy)
    from_rs, from_npz = load_frames(rec), load_frames(_npz(tmp_path / "same.npz", depth))
    assert len(from_rs) == len(from_npz) == 2
    for a, b in zip(from_rs, from_npz, strict=True):
        assert np.array_equal(a.depth, b.depth)
        assert a.depth_scale == pytest.approx(1e-4, rel=1e-6)  # stored as float32
        assert (a.intrinsics.width, a.intrinsics.height) == (INTR.width, INTR.height)
        assert a.intrinsics.fx == pytest.approx(INTR.fx, rel=1e-6)
        assert a.intrinsics.cx == pytest.approx(INTR.cx, rel=1e-6)
    out = tmp_path / "calib.yml"
    assert calibrate_main(["depth", str(rec), "--out", str(out)]) == 0
    fit_rs, fit_npz = yaml.safe_load(out.read_text())["depth"], fit_depth(from_npz)
    assert fit_rs["source"] == str(rec) and fit_rs["terms"].keys() == fit_npz["terms"].keys()
    for name, value in fit_npz["terms"].items():
        assert fit_rs["terms"][name] == pytest.approx(value, rel=1e-5), name
    for r, n in zip(fit_rs["report"], fit_npz["report"], strict=True):
        assert r["axial_std_m_measured"] == pytest.approx(n["axial_std_m_measured"], rel=1e-5)
        assert r["hole_fraction_measured"] == pytest.approx(n["hole_fraction_measured"])


def test_a_ros1_bag_of_an_older_librealsense_loads_bit_for_bit() -> None:
    """tests/data/flat_target_ros1.bag, recorded by pyrealsense2 2.55 (ROS1 .bag;
    scripts/dev/make_bag_fixture.py): the frames, depth unit and intrinsics it was made with."""
    pytest.importorskip("pyrealsense2")
    import hashlib

    stages = load_frames(ROS1_BAG)
    depth = np.concatenate([s.depth for s in stages])
    assert depth.shape == (20, 36, 64) and [len(s.depth) for s in stages] == [10, 10]
    assert hashlib.sha256(np.ascontiguousarray(depth).tobytes()).hexdigest() == (
        ROS1_BAG_FRAMES_SHA256
    )
    intr = stages[0].intrinsics
    assert intr.fx == pytest.approx(426.6 * 64 / 848, rel=1e-6) and (intr.cx, intr.cy) == (32, 18)
    assert stages[0].depth_scale == pytest.approx(1e-4, rel=1e-6)
    medians = [float(np.median(s.depth[s.depth > 0])) * 1e-4 for s in stages]
    assert medians == pytest.approx([0.20, 0.30], abs=1e-4)


@pytest.mark.parametrize("content", [b"", b"#ROSBAG V2.0\n" + bytes(200), bytes(range(256)) * 8])
@pytest.mark.parametrize("suffix", [".bag", ".db3"])
def test_an_empty_or_corrupt_realsense_file_is_refused_in_one_line(
    tmp_path: Path, capsys, content: bytes, suffix: str
) -> None:
    pytest.importorskip("pyrealsense2")
    f = tmp_path / f"bad{suffix}"
    f.write_bytes(content)
    _refused(capsys, tmp_path, f, f"{f}: not a readable RealSense {suffix} recording (")


@pytest.mark.parametrize("keep", [0.5, 0.95])
def test_a_cut_realsense_recording_is_refused_in_one_line(tmp_path: Path, capsys, keep) -> None:
    """A .bag cut short (a copy stopped part way; its index is at the end): librealsense
    cannot open it, and the refusal says so in one line."""
    pytest.importorskip("pyrealsense2")
    cut = tmp_path / "cut.bag"
    cut.write_bytes(ROS1_BAG.read_bytes()[: int(ROS1_BAG.stat().st_size * keep)])
    _refused(capsys, tmp_path, cut, f"{cut}: not a readable RealSense .bag recording (")


def test_a_realsense_recording_of_another_camera_is_refused(tmp_path: Path, capsys) -> None:
    pytest.importorskip("pyrealsense2")
    from realsense_recording import recorder_suffix, write_realsense_recording

    depth = _frames(0.2, 10, np.random.default_rng(4), edge=False)
    rec = tmp_path / f"d435{recorder_suffix()}"
    write_realsense_recording(rec, depth, 1e-4, INTR.fx, INTR.fy, INTR.cx, INTR.cy,
                              camera="Intel RealSense D435")  # fmt: skip
    _refused(capsys, tmp_path, rec, "recorded with camera 'Intel RealSense D435', not a D405")
