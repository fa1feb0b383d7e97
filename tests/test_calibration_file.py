"""The calibration file: written block by block, checked on load, played by the env and the
twin (``gym.make(..., calibration=FILE)``)."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

import inspect_env  # noqa: F401  (registers the ids)
from inspect_env.envs.calibration_file import load_calibration, write_block
from inspect_env.core.errors import ConfigError

SERVO = {"latency_s": 0.035, "gain": 0.93, "time_constant_s": 0.025, "latency_std_s": 0.001}
DEPTH = {"terms": {"subpixel_px": 0.1, "random_hole_fraction": 0.01}, "report": []}


def test_blocks_are_written_one_by_one_and_kept(tmp_path: Path) -> None:
    f = tmp_path / "calib.yml"
    write_block(f, "servo", SERVO)
    write_block(f, "depth", DEPTH)
    data = yaml.safe_load(f.read_text())
    assert data["format"] == "inspect-env-calibration" and data["servo"] == SERVO
    assert data["depth"] == DEPTH
    cal = load_calibration(f)
    assert cal.servo_overrides == {
        "latency_s": 0.035,
        "velocity_gain": 0.93,
        "time_constant_s": 0.025,
    }
    assert dict(cal.depth_terms) == DEPTH["terms"] and len(cal.sha256) == 64


@pytest.mark.parametrize(
    "text, words",
    [
        ("servo: {gain: 0.9}", "not an inspect-env-calibration file"),
        ("format: inspect-env-calibration\nversion: 7", "version 7"),
        ("format: inspect-env-calibration\nversion: 1\nservo: {gain: fast}", "servo.gain must be"),
        ("format: inspect-env-calibration\nversion: 1\nservo: {gain: 9}", "velocity_gain"),
        (
            "format: inspect-env-calibration\nversion: 1\ndepth: {terms: {subpixle_px: 1}}",
            "unknown depth terms ['subpixle_px']",
        ),
        ("format: [", "not valid YAML"),
    ],
)
def test_a_bad_file_is_refused_with_what_is_wrong(tmp_path: Path, text: str, words: str) -> None:
    f = tmp_path / "bad.yml"
    f.write_text(text)
    with pytest.raises(ConfigError) as info:
        gym.make("InspectSurfaceLite-v1", calibration=str(f))
    assert words in str(info.value)


def test_the_env_plays_the_calibrated_servo_and_depth_terms(tmp_path: Path) -> None:
    f = tmp_path / "calib.yml"
    write_block(f, "servo", SERVO)
    write_block(f, "depth", DEPTH)
    env = gym.make("InspectSurfaceLite-v1", calibration=str(f)).unwrapped
    plain = gym.make("InspectSurfaceLite-v1").unwrapped
    _, info = env.reset(seed=5)
    _, plain_info = plain.reset(seed=5)
    servo = env.sim.servo.config
    assert (servo.latency_s, servo.velocity_gain, servo.time_constant_s) == (0.035, 0.93, 0.025)
    assert env.episode.noise.subpixel_px == 0.1 and env.episode.noise.random_hole_fraction == 0.01
    assert info["calibration"]["path"] == str(f) and "calibration" not in plain_info
    # the rest of the episode is the one its seed gives
    assert np.allclose(env.episode.p_world_cam, plain.episode.p_world_cam)
    assert env.episode.noise.correlated_sigma_px == plain.episode.noise.correlated_sigma_px
    env.close()
    plain.close()


def test_the_twin_plays_the_calibration_and_its_flags_override_it(tmp_path: Path) -> None:
    from inspect_env.twin.mujoco_backend import MujocoTwinBackend, TwinSceneConfig

    f = tmp_path / "calib.yml"
    write_block(f, "servo", SERVO)
    arm = MujocoTwinBackend(TwinSceneConfig(calibration=str(f), servo_gain=0.97))
    c = arm.sim.servo.config
    assert (c.latency_s, c.velocity_gain, c.time_constant_s) == (0.035, 0.97, 0.025)
