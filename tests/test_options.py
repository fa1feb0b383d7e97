"""Options declared once (issue 27 item 3): the config field's declaration is what validation,
every CLI and the sweep read."""

from __future__ import annotations

import argparse
import math

import pytest

from inspect_env.controllers.admittance import AdmittanceConfig
from inspect_env.core.config import Option, option, options_of
from inspect_env.core.errors import ConfigError
from inspect_env.envs import cli_options as CO
from inspect_env.envs.config import (
    DEPTH_SOURCES,
    ESTIMATORS,
    FLAT_KEYS,
    PERCEPTION_MODELS,
    EnvConfig,
    NoiseOptions,
    ServoOptions,
    declared_option,
    make_config,
)
from inspect_env.evaluation import sweep_params as SP
from inspect_env.sensing.depth_noise import NOISE_PRESETS


def _outside(opt: Option) -> float:
    """A number just outside ``opt``'s range."""
    if math.isfinite(opt.high):
        return opt.high + 1.0
    return opt.low if opt.low_open else opt.low - 1.0


ENV_NAMES = [*options_of(EnvConfig), *FLAT_KEYS, "operator.speed_mps"]
RANGED = [
    (name, opt)
    for name, opt in [(n, declared_option(n)) for n in ENV_NAMES]
    + list(options_of(AdmittanceConfig).items())
    if not opt.choices and (math.isfinite(opt.low) or math.isfinite(opt.high))
]


@pytest.mark.parametrize(("name", "opt"), RANGED, ids=[n for n, _ in RANGED])
def test_a_value_outside_a_declared_range_is_refused_naming_the_field(name, opt):
    bad = _outside(opt)
    value = (bad, bad) if opt.pair else bad
    with pytest.raises(ConfigError, match=name.rpartition(".")[2]):
        if name in options_of(AdmittanceConfig):
            AdmittanceConfig(**{name: value})
        elif name == "operator.speed_mps":
            make_config("randomised", operator={"speed_mps": value})
        else:
            make_config("randomised", **{name: value})


def test_declared_choices_are_the_typed_tuples_and_the_registry():
    declared = {n: declared_option(n) for n in ENV_NAMES}
    assert declared["estimator"].choices == ESTIMATORS == ("raw", "fused")
    assert declared["perception_model"].choices == PERCEPTION_MODELS == ("pipeline", "surrogate")
    assert declared["depth_source"].choices == DEPTH_SOURCES
    assert declared["noise"].choices == tuple(NOISE_PRESETS)
    for name in ("estimator", "perception_model", "depth_source", "noise"):
        with pytest.raises(ConfigError, match=rf"{name} must be one of \{{"):
            make_config("randomised", include_depth=False, **{name: "nonsense"})


def test_option_checks_pairs_integers_and_open_ends():
    pair = Option("a range", units="m", low=0.0, high=1.0, pair=True)
    pair.check("r", (0.2, 0.2))
    for bad in ((0.5, 0.2), (0.2, 1.5), (0.2,), "ab", (0.1, math.nan)):
        with pytest.raises(ConfigError, match="r must"):
            pair.check("r", bad)
    whole = Option("frames", low=0, integer=True)
    whole.check("k", 3)
    with pytest.raises(ConfigError, match=r"k must lie in \[0, inf\) integer, got 1.5"):
        whole.check("k", 1.5)
    positive = Option("rate", units="1/s", low=0.0, low_open=True)
    with pytest.raises(ConfigError, match="g must be > 0 1/s, got 0"):
        positive.check("g", 0.0)
    with pytest.raises(ConfigError, match="g must be > 0"):
        positive.check("g", True)  # a bool is not a number here
    Option("documentation only").check("flag", "anything")  # no bounds: nothing to check


def test_a_field_declared_with_option_keeps_its_default_and_metadata():
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class Toy:
        gain: float = option(2.0, help="a gain", low=0.0, high=5.0)
        sizes: tuple = option(default_factory=lambda: (1, 2), help="sizes")

    assert Toy().gain == 2.0 and Toy().sizes == (1, 2)
    assert options_of(Toy)["gain"].high == 5.0 and list(options_of(Toy)) == ["gain", "sizes"]


# --- the CLI adder -----------------------------------------------------------------------------
def _parser(*names: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(exit_on_error=False)
    CO.add_env_options(p, *names)
    return p


def test_parsed_options_turn_back_into_a_config():
    names = ("noise", "estimator", "perception_model", "noise_scale", "servo_gain",
             "randomise_noise", "perception_latency_frames")  # fmt: skip
    p = _parser(*names)
    argv = ["--noise", "ideal", "--estimator", "fused", "--perception", "surrogate",
            "--noise-scale", "2.5", "--servo-gain", "0.9", "1.1", "--no-randomise-noise",
            "--perception-latency-frames", "2"]  # fmt: skip
    overrides = CO.env_overrides(p.parse_args(argv), *names)
    assert overrides == {
        "noise": "ideal",
        "estimator": "fused",
        "perception_model": "surrogate",
        "noise_scale": 2.5,
        "servo_gain": (0.9, 1.1),
        "randomise_noise": False,
        "perception_latency_frames": 2,
    }
    cfg = make_config("randomised", include_depth=False, **overrides)
    assert cfg.servo_gain == (0.9, 1.1) and cfg.perception_latency_frames == 2
    defaults = CO.env_overrides(p.parse_args([]), *names)
    assert make_config("randomised", include_depth=True, **{
        k: v for k, v in defaults.items() if k != "perception_model"
    }) == EnvConfig()  # fmt: skip


def test_the_adder_refuses_out_of_range_numbers_and_unknown_names(capsys):
    p = argparse.ArgumentParser(prog="x")
    CO.add_env_options(p, "noise_scale", "noise")
    with pytest.raises(SystemExit):
        p.parse_args(["--noise-scale", "11"])
    assert r"--noise-scale must lie in [0, 10], got 11" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        p.parse_args(["--noise", "loud"])
    assert "invalid choice" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="valid: preset"):
        CO.add_env_options(p, "noise_scal")


def test_a_flag_of_its_own_keeps_the_field_and_its_choices():
    p = argparse.ArgumentParser()
    CO.add_env_option(p, "perception_model", flag="--eval-perception", default="surrogate")
    assert p.parse_args([]).eval_perception == "surrogate"
    action = next(a for a in p._actions if a.dest == "eval_perception")
    assert tuple(action.choices) == PERCEPTION_MODELS


def _choices(parser: argparse.ArgumentParser, flag: str) -> tuple | None:
    for action in parser._actions:
        if flag in action.option_strings:
            return tuple(action.choices or ())
    return None


def test_every_cli_offers_the_env_options_with_the_configs_choices():
    from inspect_env.cli.real import _bridge_parser
    from inspect_env.evaluation import dataset, harness, sweep, teleop
    from inspect_env.training import train, train_zoo

    parsers = {
        "eval": harness.build_parser(),
        "sweep": sweep.build_parser(),
        "train": train.build_parser(),
        "train --config": train_zoo.build_parser(),
        "teleop": teleop.build_parser(),
        "bridge": _bridge_parser(),
        "dataset": dataset.build_parser(),
    }
    want = {
        "--noise": tuple(NOISE_PRESETS),
        "--estimator": ESTIMATORS,
        "--perception": PERCEPTION_MODELS,
        "--eval-perception": PERCEPTION_MODELS,
    }
    offered = {(cli, flag): _choices(p, flag) for cli, p in parsers.items() for flag in want}
    for (cli, flag), choices in offered.items():
        assert choices in (None, want[flag]), (cli, flag)
    assert all(offered[(cli, "--noise")] for cli in ("eval", "sweep", "train", "teleop", "dataset"))
    assert offered[("bridge", "--estimator")] and offered[("eval", "--estimator")]


# --- the sweep reads the declarations -----------------------------------------------------------
def test_sweep_ranges_are_the_declared_ones_or_narrower():
    for p in SP.PARAMS.values():
        cls = AdmittanceConfig if p.target == "controller" else EnvConfig
        opt = SP._option(cls, p.key)
        assert (p.option.low, p.option.low_open, p.option.choices) == (
            opt.low, opt.low_open, opt.choices
        )  # fmt: skip
        assert p.option.high <= opt.high
        assert p.option.pair == opt.pair and p.option.integer == opt.integer
    assert SP.PARAMS["mount_error_deg"].option.high == 5.0  # narrowed, and says so
    assert "(here <= 5)" in SP.PARAMS["mount_error_deg"].doc
    assert SP.PARAMS["noise_scale"].option.high == declared_option("noise_scale").high
    with pytest.raises(ConfigError, match="above its valid"):
        SP.declared("env", "noise_scale", 20.0)


# --- nested groups and the flat keys -------------------------------------------------------------
def test_flat_keys_and_their_groups_give_the_same_config():
    flat = make_config("paper", servo_gain=(0.9, 1.1), noise="ideal", noise_scale=2.0,
                       estimator="fused", include_depth=False, depth_source="raycast")  # fmt: skip
    nested = make_config(
        "paper",
        servo={"gain": (0.9, 1.1)},  # merged onto the paper preset's servo (no latency)
        depth_noise={"preset": "ideal", "scale": 2.0},
        sensing={"estimator": "fused"},
        observation={"include_depth": False, "depth_source": "raycast"},
    )
    assert flat == nested
    assert flat.servo == ServoOptions(latency_s=(0.0, 0.0), gain=(0.9, 1.1))
    assert flat.depth_noise == NoiseOptions("ideal", randomise=False, scale=2.0)
    for key, (group, sub) in FLAT_KEYS.items():  # the flat spellings read through
        assert getattr(flat, key) == getattr(getattr(flat, group), sub)
    assert make_config("randomised", servo=ServoOptions()).servo_gain == (0.95, 1.05)


def test_a_flat_key_that_disagrees_with_its_group_is_refused():
    with pytest.raises(ConfigError, match=r"noise='ideal' disagrees with depth_noise.preset"):
        make_config("randomised", noise="ideal", depth_noise={"preset": "d405"})
    with pytest.raises(ConfigError, match="servo_gain=.* disagrees with servo.gain"):
        make_config("randomised", servo_gain=(0.9, 1.0), servo=ServoOptions())
    agreed = make_config("randomised", noise="d405", depth_noise=NoiseOptions(scale=3.0))
    assert agreed.depth_noise.scale == 3.0


def test_unknown_keys_list_the_fields_and_the_flat_keys():
    with pytest.raises(ConfigError, match="valid options: preset.*flat keys: servo_latency_s"):
        make_config("randomised", servo_gian=(1, 1))
    with pytest.raises(ConfigError, match="unknown ServoOptions option.*valid options: latency_s"):
        make_config("randomised", servo={"latency": (0, 0)})
    with pytest.raises(ConfigError, match="servo must be a ServoOptions"):
        make_config("randomised", servo=(0.0, 0.0))


def test_the_selection_evaluation_is_a_config_not_a_namespace():
    pytest.importorskip("stable_baselines3")
    from inspect_env.controllers.policy import AdmittancePolicy
    from inspect_env.training import train

    args = train.build_parser().parse_args(["--eval-seed", "7", "--eval-episodes", "2",
                                            "--eval-s", "6", "--preset", "paper"])  # fmt: skip
    spec = train.selection_eval(args)
    assert (spec.seed, spec.episodes, spec.duration_s) == (7, 2, 6.0)
    assert spec.env == {"include_depth": False, "preset": "paper", "noise": "d405"}
    metrics = train.evaluate_policy(AdmittancePolicy(), spec)
    assert metrics["success_rate"] in (0.0, 0.5, 1.0)  # two episodes, each judged
    assert 0.0 < metrics["max_speed_mps"] <= 0.1 + 1e-6  # the law's speed limit
    again = train.evaluate_policy(AdmittancePolicy(), spec)
    assert again == metrics  # the same seeds: the same numbers


def test_replace_config_takes_fields_groups_and_flat_keys():
    from inspect_env.envs.config import replace_config

    cfg = make_config("paper", include_depth=False)
    changed = replace_config(cfg, noise_scale=2.0, servo={"gain": (0.9, 1.1)}, anchor_jitter_m=0.01)
    assert changed == make_config("paper", include_depth=False, noise_scale=2.0,
                                  servo_gain=(0.9, 1.1), anchor_jitter_m=0.01)  # fmt: skip
    assert changed.servo.latency_s == (0.0, 0.0)  # the rest of the group kept
    with pytest.raises(ConfigError, match="noise_scale must lie in"):
        replace_config(cfg, noise_scale=-1.0)
    with pytest.raises(ConfigError, match="unknown EnvConfig option"):
        replace_config(cfg, noise_scal=1.0)
    with pytest.raises(ConfigError, match="unknown ServoOptions option"):
        replace_config(cfg, servo={"gian": (1.0, 1.0)})


def test_envconfig_itself_takes_the_flat_keys_and_group_mappings():
    assert EnvConfig(include_depth=False) == make_config("randomised", include_depth=False)
    assert EnvConfig(servo={"gain": (0.9, 1.0)}).servo == ServoOptions(gain=(0.9, 1.0))
    with pytest.raises(ConfigError, match="disagrees with depth_noise.preset"):
        EnvConfig(noise="ideal", depth_noise=NoiseOptions())
