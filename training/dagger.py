"""Imitation warm start of a pixels policy (``inspect-env train --dagger-rounds R``; issue 26
item 1): DAgger from a privileged teacher, before PPO fine-tunes it.

The teacher is the paper's admittance law acting on the ground truth: the env's
``info["n_true_cam"]`` as ``error_cam`` (``frames.alignment_error``; perception invalid when the
optical axis misses the surface), never the perception pipeline's estimate, so a label is a
function of the geometry the image shows and not of the estimator's noise and one-frame
latency. Before each label the law's tilt state is set to the executed tilt (the env's
``prev_action``), so the label is the law's next command from where the camera is, whoever
drove it there. Its env action becomes the policy's action by ``bc.label_of`` (the twist about
the pivot over ``w_max``; the tilt ``(w_x, w_y)`` of it). ``--dagger-teacher proportional``
labels the stateless tilt rate ``e / TAU_S`` about the pivot instead, on the same ground truth.

Round 0 rolls out the teacher, round ``r > 0`` the deterministic student (each with
N(0, ``--dagger-noise``) added to the policy action executed), ``--dagger-episodes`` each,
through the training file's own env and wrappers (``make_env_fn``: the observation is the one
PPO sees, bit for bit), training seeds from ``--seed + 5000`` (``SeededResets`` refuses one
that reaches ``--eval-seed``: never a selection or held-out seed). After each round the actor
(its CNN features, mlp and action mean) is fitted on all the pairs so far by ``bc.fit`` (MSE
on the mean action), ``--dagger-epochs`` passes. One row per round goes to ``dagger.csv``: the
student's MSE on the round's new pairs before the fit (the on-policy imitation error), after
it, and times.
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from inspect_env.controllers.policy import AdmittancePolicy
from inspect_env.core.constants import ACTION_ANGULAR_SCALE_RADPS
from inspect_env.core.errors import ConfigError
from inspect_env.core.frames import alignment_error
from inspect_env.training.bc import action_mse, fit, label_of, to_tensor
from inspect_env.training.policy_io import PolicyIOConfig

SEED_OFFSET = 5_000  # DAgger's episodes: seeds from --seed + this (PPO's start at --seed)
TAU_S = 1.0  # the proportional teacher's time constant [s]
FIELDS = ("round", "episodes", "pairs", "mse_before", "mse_after", "collect_s", "fit_s")


class RawStep(gym.Wrapper):
    """Keeps the env's own last observation and info (under ``PolicyIO``) for the teacher."""

    def reset(self, **kwargs: Any):
        self.obs, self.info = self.env.reset(**kwargs)
        return self.obs, self.info

    def step(self, action):
        self.obs, reward, terminated, truncated, self.info = self.env.step(action)
        return self.obs, reward, terminated, truncated, self.info


def truth_observation(obs: dict[str, np.ndarray], info: dict[str, Any]) -> dict[str, np.ndarray]:
    """``obs`` with the true error as ``error_cam`` (invalid where the axis misses)."""
    n = np.asarray(info["n_true_cam"], dtype=float)
    valid = bool(info.get("in_view", True)) and bool(np.all(np.isfinite(n)))
    error = alignment_error(n) if valid else np.zeros(3)
    return {**obs, "error_cam": error, "perception_valid": np.array([float(valid)])}


def teacher_label(teacher: AdmittancePolicy | None, obs: dict, info: dict, io: PolicyIOConfig):
    """The policy action (2,) in [-1, 1] the law commands next from the executed tilt; with no
    law (``--dagger-teacher proportional``) the tilt rate ``e / TAU_S`` about the pivot."""
    if teacher is None:
        error = truth_observation(obs, info)["error_cam"][:2]
        return np.clip(error / (TAU_S * io.w_max_radps), -1.0, 1.0).astype(np.float32)
    executed = np.asarray(obs["prev_action"], dtype=float).reshape(6)[3:6]
    teacher.controller.omega_cam = executed * ACTION_ANGULAR_SCALE_RADPS
    env_action = teacher.act(truth_observation(obs, info))
    return label_of(env_action, io)[3:5].astype(np.float32)


def collect(model: Any, env: gym.Env, raw: RawStep, io: PolicyIOConfig, episodes: int,
            steps: int, student: bool, rng: np.random.Generator, noise: float,
            teacher: str = "law"):  # fmt: skip
    """``(pixels observations, labels)`` of ``episodes`` episodes of ``steps`` steps."""
    law = AdmittancePolicy.for_env(env) if teacher == "law" else None
    xs: list[dict] = []
    ys = []
    for _ in range(episodes):
        obs, _ = env.reset()
        if law is not None:
            law.reset()
        for _ in range(steps):
            label = teacher_label(law, raw.obs, raw.info, io)
            xs.append(obs)
            ys.append(label)
            a = model.predict(obs, deterministic=True)[0] if student else label
            obs, _, terminated, truncated, _ = env.step(np.clip(a + rng.normal(0, noise, 2), -1, 1))
            if terminated or truncated:
                break
    return _as_policy_sees(model, {k: np.stack([x[k] for x in xs]) for k in xs[0]}), np.asarray(
        ys, np.float32
    )


def _as_policy_sees(model: Any, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``batch`` in the model's observation layout: SB3 stores images channel first
    (``VecTransposeImage``), the env gives them channel last."""
    from stable_baselines3.common.vec_env import VecTransposeImage

    space = model.observation_space.spaces
    return {
        k: v if v.shape[1:] == space[k].shape else VecTransposeImage.transpose_image(v)
        for k, v in batch.items()
    }


def _tensors(pairs: tuple[dict[str, np.ndarray], np.ndarray]) -> tuple[Any, Any]:
    import torch

    return to_tensor(pairs[0]), torch.as_tensor(pairs[1])


def warm_start(model: Any, make_env: Any, io: PolicyIOConfig, args: argparse.Namespace,
               seed: int, out: Path) -> dict[str, Any]:  # fmt: skip
    """DAgger on ``model`` (an SB3 PPO ``MultiInputPolicy``) in place; ``make_env(base_seed)``
    builds the training env (``PolicyIO`` outermost) with seeded resets from ``base_seed``.
    Writes ``out/dagger.csv``; returns the run config's ``dagger`` entry."""
    if io.mode != "pixels":
        raise ConfigError("--dagger-rounds warm-starts a pixels policy (PolicyIO mode pixels)")
    seed += SEED_OFFSET
    env = make_env(seed)
    raw = env.env if isinstance(env.env, RawStep) else None
    if raw is None:
        raise ConfigError("DAgger needs the file's PolicyIO as its only env_wrapper")
    steps = int(round(args.eval_s / env.unwrapped.cfg.ctrl_dt_s))
    rng = np.random.default_rng(seed)
    data: tuple[dict[str, np.ndarray], np.ndarray] | None = None
    rows = []
    try:
        for r in range(args.dagger_rounds):
            t0 = time.monotonic()
            new = collect(model, env, raw, io, args.dagger_episodes, steps, r > 0, rng,
                          args.dagger_noise, args.dagger_teacher)  # fmt: skip
            t1 = time.monotonic()
            if data is None:
                data = new
            else:
                data = ({k: np.concatenate([data[0][k], new[0][k]]) for k in data[0]},
                        np.concatenate([data[1], new[1]]))  # fmt: skip
            before = action_mse(model.policy, *_tensors(new))
            after = fit(model, data, new, args.dagger_epochs, 256, args.dagger_lr, seed + r)
            rows.append((r, args.dagger_episodes, len(data[1]), before, after[-1][2],
                         round(t1 - t0, 1), round(time.monotonic() - t1, 1)))  # fmt: skip
            print(f"dagger round {r}: {len(data[1])} pairs, on-policy mse {before:.4g} -> "
                  f"{after[-1][2]:.4g}", flush=True)  # fmt: skip
    finally:
        env.close()
    with (out / "dagger.csv").open("w", newline="") as f:
        csv.writer(f).writerows([FIELDS, *rows])
    return {
        "teacher": f"{args.dagger_teacher} on the ground-truth normal",
        "rounds": args.dagger_rounds,
        "episodes_per_round": args.dagger_episodes,
        "epochs_per_round": args.dagger_epochs,
        "lr": args.dagger_lr,
        "noise": args.dagger_noise,
        "seeds": f"{seed} .. {seed + args.dagger_rounds * args.dagger_episodes - 1}",
        "pairs": rows[-1][2] if rows else 0,
        "wall_time_s": round(sum(r[5] + r[6] for r in rows), 1),
    }
