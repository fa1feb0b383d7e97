"""``inspect-env train --first-round``: the first-round residual on top of the admittance law.

Usage::

    inspect-env train --first-round [--algo sac|ppo] [--timesteps N] [--n-envs K] [--seed S]
                      [--out DIR] [--reward KEY=W ...] [--bc-* ...] [...]  (``--help`` lists all)
    inspect-env train --config FILE.json [...]                 (the same options as JSON)

``inspect-env train`` without these trains from an rl-zoo3 hyperparameter file, by default the
recommended PPO residual (:mod:`inspect_env.training.train_zoo`); :func:`main` chooses the path.
This one is the earlier set-up, kept as a labelled option (``models/policies/residual_sac_bc.zip``
was trained so): the env's Dict observation, SAC or PPO with flags, the behaviour-cloning warm
start (``--bc-*``).

Env: ``InspectSurfaceEnv(preset, include_depth=False)`` (image-free, ray-cast ROI) under
:class:`inspect_env.training.residual.ResidualWrapper`, truncated by ``TimeLimit`` at
``--episode-s``.
Seeds: env ``i`` of ``K`` resets episode ``j`` with ``seed + i + j K`` (training seeds from
``--seed``); training refuses to reach ``--eval-seed``, so evaluation scenes (seeds from
``--eval-seed``, 10 000 by default) are never trained on. Every ``--eval-every`` steps the
deterministic policy runs ``--eval-episodes`` episodes through the harness
(``inspect_env.evaluation.harness``
rollouts, ``inspect_env.envs.metrics`` definitions, the unmodified scene, pipeline perception)
and the metrics go to TensorBoard and ``eval.csv``; the best of these is kept as ``best.zip``.

Output in ``--out``: ``<name>.zip`` (final model) and ``<name>.json`` (run config: every flag,
versions, seeds, wall time, the residual config; :mod:`inspect_env.training.policies` rebuilds the
policy
from it), ``best.zip``/``best.json``, ``checkpoints/``, ``tb/`` (TensorBoard), ``eval.csv`` and
``<name>_curve.png``. A ``--config FILE.json`` holds the same options as JSON (flags override
it).

This module is the CLI and the wiring: the SB3 callbacks (burn-in, harness evaluation,
checkpoints) are in :mod:`inspect_env.training.callbacks`, the actor's zero-residual start and the
behaviour-cloning warm start (``--bc-*``) in :mod:`inspect_env.training.warmstart`.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import subprocess
import sys
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from inspect_env.controllers.admittance import AdmittanceConfig
from inspect_env.controllers.policy import AdmittancePolicy
from inspect_env.core.cli_help import HelpFormatter
from inspect_env.core.config import from_mapping
from inspect_env.core.errors import ConfigError, InspectEnvError
from inspect_env.core.extras import require
from inspect_env.core.provenance import Provenance
from inspect_env.core.task import TASK
from inspect_env.envs import metrics as M
from inspect_env.envs.calibration_file import calibration_record, resolve_calibration
from inspect_env.envs.cli_options import (
    add_env_option,
    add_env_options,
    add_part_arguments,
    env_overrides,
)
from inspect_env.envs.config import RewardWeights
from inspect_env.envs.env import InspectSurfaceEnv
from inspect_env.envs.registration import LITE_ENV_ID
from inspect_env.scene.part_cli import part_overrides
from inspect_env.training.policies import (
    LoadedModel,
    ModelPolicy,
    embed_run_config,
    run_config_path,
)
from inspect_env.training.residual import ResidualConfig, ResidualWrapper
from inspect_env.training.warmstart import behaviour_clone, start_at_zero_residual, teacher_config

EXIT_BAD_INPUT = 2


# --- envs --------------------------------------------------------------------------------------
class SeededResets(gym.Wrapper):
    """Reset episode ``j`` of env ``rank`` of ``n_envs`` with seed ``base + rank + j n_envs``
    (any seed passed in is ignored); ``ConfigError`` once a seed would reach ``limit``."""

    def __init__(self, env: gym.Env, base: int, rank: int, n_envs: int, limit: int) -> None:
        super().__init__(env)
        self._next, self._stride, self._limit = base + rank, n_envs, limit

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        seed = self._next
        if seed >= self._limit:
            raise ConfigError(
                f"training seed {seed} would reach the evaluation seeds "
                f"(>= {self._limit}); raise --eval-seed or train less"
            )
        self._next += self._stride
        return self.env.reset(seed=seed, options=options)


def env_kwargs(args: argparse.Namespace, training: bool) -> dict[str, Any]:
    """``InspectSurfaceEnv`` options; training uses ``--reward`` weights, evaluation never."""
    kw: dict[str, Any] = {"include_depth": False, **env_overrides(args, "preset", "noise")}
    if training and args.reward:
        kw["reward"] = from_mapping(RewardWeights, args.reward)
    if training:
        kw.update(env_overrides(args, "perception_model"))
    kw.update(part_overrides(args))  # --part FILE: train on the user's part
    if args.calibration is not None:  # --calibration FILE: train and select in the fitted sim
        kw["calibration"] = args.calibration
    return kw


def residual_config(args: argparse.Namespace) -> ResidualConfig:
    return ResidualConfig(
        scale=args.scale,
        bound=args.bound,
        v_max_mps=args.v_max,
        w_max_radps=args.w_max,
        fade_deg=args.fade_deg,
    )


def make_env_fn(args: argparse.Namespace, rank: int):
    def make() -> gym.Env:
        from stable_baselines3.common.monitor import Monitor

        base = InspectSurfaceEnv(**env_kwargs(args, training=True))
        steps = int(round(args.episode_s / base.cfg.ctrl_dt_s))
        env = ResidualWrapper(base, residual_config(args), AdmittanceConfig())
        limited = gym.wrappers.TimeLimit(env, max_episode_steps=steps)
        return Monitor(SeededResets(limited, args.seed, rank, args.n_envs, args.eval_seed))

    return make


def make_vec_env(args: argparse.Namespace):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    fns = [make_env_fn(args, i) for i in range(args.n_envs)]
    if args.vec == "subproc" and args.n_envs > 1:
        return SubprocVecEnv(fns, start_method="spawn")
    return DummyVecEnv(fns)


# --- evaluation --------------------------------------------------------------------------------
@dataclass(frozen=True)
class SelectionEval:
    """The evaluation that selects the best model while training (and the baseline's): the
    ``env`` (``InspectSurfaceEnv`` options), ``episodes`` seeds from ``seed``, each episode
    ``duration_s`` [s] long."""

    env: Mapping[str, Any]
    seed: int
    episodes: int
    duration_s: float

    @classmethod
    def of(cls, args: argparse.Namespace, env: Mapping[str, Any]) -> SelectionEval:
        """From the ``--eval-seed``, ``--eval-episodes`` and ``--eval-s`` flags."""
        return cls(dict(env), args.eval_seed, args.eval_episodes, args.eval_s)


def evaluate_policy(policy: Any, spec: SelectionEval) -> dict[str, float]:
    """Harness metrics of ``policy`` over the episodes of ``spec``."""
    from inspect_env.envs.rollout import rollout

    env = InspectSurfaceEnv(**spec.env)
    try:
        dt, n = env.cfg.ctrl_dt_s, int(round(spec.duration_s / env.cfg.ctrl_dt_s))
        recs = []
        for i in range(spec.episodes):
            trace, _ = rollout(env, policy, spec.seed + i, n)
            recs.append(M.episode_metrics(trace, dt, env.cfg.v_max_mps))
    finally:
        env.close()
    tc = M.summarise([r["convergence_time_s"] for r in recs])
    return {
        "median_convergence_s": tc.median if tc.n_missing == 0 else math.inf,
        "p90_convergence_s": tc.p90 if tc.n_missing == 0 else math.inf,
        "mean_final_error_deg": float(np.mean([r["final_error_deg"] for r in recs])),
        "success_rate": float(np.mean([r["success"] for r in recs])),
        "max_speed_mps": float(max(r["peak_linear_speed_mps"] for r in recs)),
    }


def evaluate_model(model: Any, args: argparse.Namespace, out: Path) -> dict[str, float]:
    """:func:`evaluate_policy` of an SB3 ``model`` in training, as the residual policy that
    :mod:`inspect_env.training.policies` will load it as (the harness callback's evaluation)."""
    loaded = LoadedModel(model, args.algo.upper(), out, {}, residual_config(args), False)
    return evaluate_policy(ModelPolicy(loaded, AdmittanceConfig()), selection_eval(args))


def selection_eval(args: argparse.Namespace) -> SelectionEval:
    """The evaluation of ``args``: its eval flags in the evaluation env (no reward weights)."""
    return SelectionEval.of(args, env_kwargs(args, training=False))


# --- model and run config ----------------------------------------------------------------------
def build_model(args: argparse.Namespace, venv: Any, out: Path):
    import stable_baselines3 as sb3

    net = [int(x) for x in args.net_arch.split(",") if x]
    common = {
        "learning_rate": args.learning_rate,
        "gamma": args.gamma,
        "seed": args.seed,
        "device": args.device,
        "verbose": 0,
        "tensorboard_log": str(out / "tb"),
    }
    if args.algo == "sac":
        model = sb3.SAC(
            "MultiInputPolicy",
            venv,
            buffer_size=args.buffer_size,
            batch_size=args.batch_size,
            learning_starts=args.learning_starts,
            train_freq=1,
            gradient_steps=args.gradient_steps,
            ent_coef=args.ent_coef,
            policy_kwargs={"net_arch": net},
            **common,
        )
        start_at_zero_residual(model.actor, args.init_log_std)
        return model
    # a budget under one rollout shortens the rollout (PPO trains whole ones)
    n_steps = min(max(8, args.ppo_steps // args.n_envs), math.ceil(args.timesteps / args.n_envs))
    return sb3.PPO(
        "MultiInputPolicy",
        venv,
        n_steps=n_steps,
        batch_size=min(args.batch_size, n_steps * args.n_envs),
        policy_kwargs={"net_arch": net},
        **common,
    )


def _versions() -> dict[str, str]:
    import gymnasium
    import mujoco
    import stable_baselines3
    import torch

    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            cwd=Path(__file__).parent,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "torch": torch.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "gymnasium": gymnasium.__version__,
        "mujoco": mujoco.__version__,
        "git_commit": commit or "unknown",
    }


def make_run_config(args: argparse.Namespace, argv: list[str]) -> dict[str, Any]:
    """Everything needed to reproduce the run and rebuild its policy
    (``inspect_env.training.policies``)."""
    res = residual_config(args)
    flags = {k: v for k, v in vars(args).items() if k not in ("config", "first_round")}
    return {
        "format": "inspect-env-run/1",
        "algorithm": args.algo.upper(),
        "residual": True,
        "residual_scale": res.scale,
        "residual_config": res.as_dict(),
        "controller": asdict(AdmittanceConfig()),
        "env_id": LITE_ENV_ID,  # the reward version trained on (its weights + train_reward)
        "env": env_kwargs(args, training=False),
        "calibration": calibration_record(args.calibration),
        "train_reward": flags["reward"] or {},
        "seed": args.seed,
        "train_seeds": f"from {args.seed}, env i episode j: seed + i + j * n_envs",
        "eval_seeds": f"{args.eval_seed} .. {args.eval_seed + args.eval_episodes - 1}",
        "command": "inspect-env train " + " ".join(argv),
        "flags": flags,
        "versions": _versions(),
        "machine": {"cpus": _cpus(), "platform": platform.platform()},
    }


def _cpus() -> int:
    import os

    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def plot_curve(out: Path, name: str, baseline: dict[str, float] | None, eval_s: float) -> Path:
    """``<name>_curve.png`` from ``eval.csv``: median convergence time [s] (an eval in which
    some episode never converged is drawn at ``eval_s``, the episode length), success rate and
    mean training return against env steps; the admittance baseline dashed (it is also the
    policy at step 0 without a warm start: the actor starts at a zero residual); the
    behaviour-cloning loss when there was a warm start."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = np.atleast_1d(np.genfromtxt(out / "eval.csv", delimiter=",", names=True))
    steps = r["timesteps"]
    tc = np.where(np.isfinite(r["median_convergence_s"]), r["median_convergence_s"], eval_s)
    bc = out / "bc_loss.csv"
    fig, ax = plt.subplots(1, 4 if bc.is_file() else 3, figsize=(15, 3.2), layout="constrained")
    if bc.is_file():
        b = np.atleast_1d(np.genfromtxt(bc, delimiter=",", names=True))
        ax[3].semilogy(b["iteration"], b["loss"])
        ax[3].set(xlabel="behaviour-cloning iteration", ylabel="BC loss (MSE)")
    ax[0].plot(steps, tc, "o-", label="residual")
    ax[0].axhline(eval_s, ls=":", c="r", label="not converged")
    ax[1].plot(steps, r["success_rate"], "o-")
    ax[2].plot(steps, r["mean_return"], "o-")
    if baseline:
        ax[0].axhline(baseline["median_convergence_s"], ls="--", c="k", label="admittance")
        ax[1].axhline(baseline["success_rate"], ls="--", c="k")
    ax[0].set(xlabel="env steps", ylabel="eval median convergence time [s]")
    ax[1].set(xlabel="env steps", ylabel="eval success rate", ylim=(-0.05, 1.05))
    ax[2].set(xlabel="env steps", ylabel="mean training episode return")
    ax[0].legend(fontsize=8)
    path = out / f"{name}_curve.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


# --- CLI ---------------------------------------------------------------------------------------
def _reward_item(text: str) -> tuple[str, float]:
    key, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"--reward takes KEY=WEIGHT, got {text!r}")
    return key, float(value)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="inspect-env train --first-round",
        description="The first-round residual (kept as a labelled option; the recommended "
        "training is inspect-env train, from a hyperparameter file): a residual policy on top "
        "of the admittance law with stable-baselines3 (CPU) on the image-free env's Dict "
        "observation; writes <out>/<name>.zip (the run config inside it and beside it as "
        "<name>.json), best.zip, eval.csv, TensorBoard logs and a training curve.",
        formatter_class=HelpFormatter,
    )
    add = p.add_argument
    add("--first-round", action="store_true", help="this path (implied by a JSON --config)")
    add("--config", type=Path, help="JSON file of these options (flags override it)")
    add_part_arguments(p)
    add("--algo", choices=("sac", "ppo"), default="sac", help="RL algorithm")
    add("--timesteps", type=int, default=45_000, help="env steps in all (default 45000)")
    add("--n-envs", type=int, default=2, help="parallel training envs")
    add(
        "--vec",
        choices=("dummy", "subproc"),
        default="subproc",
        help="envs in this process (dummy) or one process each (subproc)",
    )
    add("--seed", type=int, default=0, help="RNG seed and first training scene seed")
    add("--eval-seed", type=int, default=10_000, help="first evaluation seed")
    add("--eval-episodes", type=int, default=8, help="episodes per evaluation")
    add("--eval-every", type=int, default=10_000, help="env steps between evaluations")
    add("--eval-s", type=float, default=8.0, help="evaluation episode length [s]")
    add("--checkpoint-every", type=int, default=20_000, help="env steps between checkpoints")
    add("--episode-s", type=float, default=8.0, help="training episode length [s]")
    add_env_options(p, "preset", "noise", "calibration")
    add_env_option(
        p,
        "perception_model",
        help="perception of the TRAINING envs: depth + estimator (pipeline) or the fast "
        "stand-in (surrogate: inspect_env.sensing.surrogate, about 6x the env steps/s, see "
        "`inspect-env bench env`); evaluation always uses the pipeline",
    )
    add(
        "--reward",
        type=_reward_item,
        nargs="*",
        default=[],
        metavar="KEY=W",
        help="training reward weights (RewardWeights fields); metrics never use them",
    )
    add("--scale", type=float, default=0.2, help="residual scale: residual action x scale")
    add("--bound", type=float, default=1.0, help="bound of the raw residual action")
    add("--v-max", type=float, default=0.1, help="camera speed limit [m/s]")
    add("--w-max", type=float, default=TASK.w_tilt_max_radps, help="tilt-rate limit [rad/s]")
    add("--fade-deg", type=float, default=0.0, help="residual fades out below this error [deg]")
    add("--net-arch", default="64,64", help="hidden layer sizes, comma-separated")
    add("--learning-rate", type=float, default=3e-4, help="Adam learning rate")
    add("--gamma", type=float, default=0.98, help="discount factor")
    add("--batch-size", type=int, default=256, help="minibatch size")
    add("--buffer-size", type=int, default=200_000, help="SAC replay buffer size [transitions]")
    add(
        "--learning-starts",
        type=int,
        default=500,
        help="SAC: env steps before the first gradient step",
    )
    add("--ent-coef", default="auto_0.02", help="SAC entropy coefficient ('auto_<init>' tunes)")
    add("--burn-in", type=int, default=6_000, help="SAC: env steps with the actor held fixed")
    add(
        "--bc-teacher",
        type=_reward_item,
        nargs="*",
        default=[],
        metavar="KEY=V",
        help="behaviour-cloning teacher: AdmittanceConfig fields, e.g. theta_max_deg=6 s=0.95",
    )
    add("--bc-episodes", type=int, default=0, help="teacher episodes (0: no warm start)")
    add("--bc-noise", type=float, default=0.05, help="residual noise while collecting [-]")
    add("--bc-iterations", type=int, default=3000, help="Adam steps of 256 samples")
    add("--init-log-std", type=float, default=-2.0, help="SAC initial log std (pre-tanh)")
    add("--gradient-steps", type=int, default=1, help="SAC updates per vector step")
    add("--ppo-steps", type=int, default=2048, help="PPO rollout length (all envs)")
    add("--device", default="cpu", help="torch device")
    add("--torch-threads", type=int, default=1, help="torch CPU threads")
    add("--out", type=Path, default=Path("runs/residual"), help="output folder")
    add("--name", default="residual_sac", help="file name of the saved model, without .zip")
    return p


_FINITE = math.isfinite
# flag -> (valid?, the valid range as the message says it); checked before anything runs
RANGES: dict[str, tuple[Any, str]] = {
    "timesteps": (lambda v: v >= 1, ">= 1"),
    "n_envs": (lambda v: v >= 1, ">= 1"),
    "seed": (lambda v: v >= 0, ">= 0"),
    "eval_episodes": (lambda v: v >= 1, ">= 1"),
    "eval_every": (lambda v: v >= 1, ">= 1 env steps"),
    "checkpoint_every": (lambda v: v >= 1, ">= 1 env steps"),
    "eval_s": (lambda v: _FINITE(v) and v > 0, "> 0 s"),
    "episode_s": (lambda v: _FINITE(v) and v > 0, "> 0 s"),
    "fade_deg": (lambda v: _FINITE(v) and v >= 0, ">= 0 deg"),
    "learning_rate": (lambda v: _FINITE(v) and v > 0, "> 0"),
    "gamma": (lambda v: 0 < v <= 1, "in (0, 1]"),
    "batch_size": (lambda v: v >= 1, ">= 1"),
    "buffer_size": (lambda v: v >= 1, ">= 1"),
    "learning_starts": (lambda v: v >= 0, ">= 0"),
    "burn_in": (lambda v: v >= 0, ">= 0"),
    "bc_episodes": (lambda v: v >= 0, ">= 0"),
    "bc_noise": (lambda v: _FINITE(v) and v >= 0, ">= 0"),
    "bc_iterations": (lambda v: v >= 1, ">= 1"),
    "gradient_steps": (lambda v: v >= 1, ">= 1"),
    "ppo_steps": (lambda v: v >= 1, ">= 1"),
    "torch_threads": (lambda v: v >= 1, ">= 1"),
}


def check_ranges(args: argparse.Namespace) -> None:
    """``ConfigError`` naming the first flag outside its range (``RANGES``), the net layout
    and the seed split."""
    for dest, (ok, valid) in RANGES.items():
        value = getattr(args, dest)
        if not ok(value):
            flag = "--" + dest.replace("_", "-")
            raise ConfigError(f"{flag} must be {valid}, got {value}")
    sizes = [x for x in args.net_arch.split(",") if x]  # as build_model reads it
    if not all(x.strip().isdigit() and int(x) >= 1 for x in sizes):
        raise ConfigError(
            f"--net-arch must be layer sizes >= 1, comma-separated, got {args.net_arch!r}"
        )
    if args.eval_seed <= args.seed:
        raise ConfigError(f"--eval-seed must be > --seed ({args.seed}), got {args.eval_seed}")


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = build_parser()
    first, _ = parser.parse_known_args(argv)
    if first.config is not None:
        try:
            data = json.loads(Path(first.config).read_text())
        except (OSError, ValueError) as exc:
            raise ConfigError(f"--config {first.config}: {exc}") from None
        valid = {a.dest for a in parser._actions} - {"help", "config"}
        if bad := sorted(set(data) - valid):
            raise ConfigError(f"--config: unknown options {bad}; valid: {', '.join(sorted(valid))}")
        parser.set_defaults(**data)
    args = parser.parse_args(argv)
    args.reward = dict(args.reward)
    args.bc_teacher = dict(args.bc_teacher)
    check_ranges(args)
    args.calibration = resolve_calibration(args.calibration)  # checked now, made absolute
    residual_config(args)  # validate early
    from_mapping(RewardWeights, args.reward)
    teacher_config(args)
    if args.bc_episodes > 0 and args.algo != "sac":
        raise ConfigError("--bc-episodes (behaviour-cloning warm start) needs --algo sac")
    if args.algo == "sac" and args.timesteps <= args.learning_starts:
        print(
            f"inspect-env train: warning: --timesteps {args.timesteps} <= --learning-starts "
            f"{args.learning_starts}: SAC will take no gradient step (the saved actor is the "
            "initial one, or the behaviour-cloned one with --bc-episodes)",
            file=sys.stderr,
        )
    return args


def train(args: argparse.Namespace, argv: list[str]) -> Path:
    """Run one training; returns the saved model's path."""
    import torch

    from inspect_env.training.callbacks import (  # imports stable-baselines3
        make_callbacks,
        write_json,
    )

    torch.set_num_threads(args.torch_threads)
    provenance = Provenance(["inspect-env", "train", *argv])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    run_config = make_run_config(args, argv)
    run_config["provenance"] = provenance.as_dict(complete=False)  # best.json until the end
    baseline = evaluate_policy(AdmittancePolicy(AdmittanceConfig()), selection_eval(args))
    run_config["baseline_eval"] = baseline
    venv = make_vec_env(args)
    t0 = time.time()
    try:
        model = build_model(args, venv, out)
        if args.bc_episodes > 0:
            env_kw, res = env_kwargs(args, training=True), residual_config(args)
            run_config["bc_final_loss"] = behaviour_clone(model, args, out, env_kw, res)
        callbacks = make_callbacks(args, out, run_config, lambda m: evaluate_model(m, args, out))
        model.learn(args.timesteps, callback=callbacks, tb_log_name=args.name)
    finally:
        venv.close()
    path = out / f"{args.name}.zip"
    model.save(path)
    run_config.update(wall_time_s=time.time() - t0, timesteps_trained=model.num_timesteps)
    run_config["provenance"] = provenance.as_dict(complete=True)
    write_json(run_config_path(path), run_config)
    embed_run_config(path, run_config)  # the zip alone rebuilds the policy
    best = out / "best.zip"
    if best.is_file() and run_config_path(best).is_file():
        embed_run_config(best, json.loads(run_config_path(best).read_text()))
    plot_curve(out, args.name, baseline, args.eval_s)
    return path


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``inspect-env train``; 0 on success, 2 on bad input. ``--first-round`` or
    a JSON ``--config`` trains here; anything else is an rl-zoo3 hyperparameter file
    (:mod:`inspect_env.training.train_zoo`, by default ``ppo_residual.yml``)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not {"-h", "--help"} & set(argv):
        require("rl", "inspect-env train")
    if not first_round(argv):
        from inspect_env.training.train_zoo import main as zoo_main

        return zoo_main(argv)
    from inspect_env.training.optimize import FLAGS

    if search := set(FLAGS) & {a.split("=")[0] for a in argv}:
        print(
            f"inspect-env train: error: {', '.join(sorted(search))}: the hyperparameter search "
            "runs on the rl-zoo3 file path (a .yml --config), not on the first-round residual",
            file=sys.stderr,
        )
        return EXIT_BAD_INPUT
    try:
        args = parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    except (InspectEnvError, TypeError, ValueError) as exc:
        print(f"inspect-env train: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    path = train(args, argv)
    print(f"saved {path} and {run_config_path(path)}")
    return 0


def first_round(argv: list[str]) -> bool:
    """Whether ``argv`` asks for this path: ``--first-round``, or a ``--config`` JSON file."""
    for i, arg in enumerate(argv):
        if arg == "--first-round":
            return True
        value = arg.partition("=")[2] if arg.startswith("--config=") else None
        if arg == "--config" and i + 1 < len(argv):
            value = argv[i + 1]
        if value is not None and value.lower().endswith(".json"):
            return True
    return False


if __name__ == "__main__":
    raise SystemExit(main())
