"""The stable-baselines3 callbacks of ``inspect-env train`` (:mod:`inspect_env.training.train`
wires them).

* :class:`CriticBurnIn` holds the SAC actor at its initial weights for ``--burn-in`` env steps.
* :class:`Harness` evaluates the deterministic policy every ``--eval-every`` env steps and at the
  end, appends a row of :data:`EVAL_FIELDS` to ``eval.csv``, logs ``eval/<metric>`` to
  TensorBoard and keeps the best evaluation as ``best.zip`` and ``best.json``.
* :class:`WallClockLimit` stops training after ``--max-wall-s`` seconds.
* A ``CheckpointCallback`` saves ``checkpoints/<name>_<steps>_steps.zip``.

These classes know nothing of envs or policies: the evaluation comes in as a function of the
model (:func:`inspect_env.training.train.evaluate_model`). Importing this module imports
stable-baselines3
(and torch), so :mod:`inspect_env.training.train` imports it only once training starts.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from tqdm import tqdm

EVAL_FIELDS = (
    "timesteps",
    "wall_s",
    "median_convergence_s",
    "p90_convergence_s",
    "mean_final_error_deg",
    "success_rate",
    "max_speed_mps",
    "mean_return",
)

Evaluate = Callable[[BaseAlgorithm], dict[str, float]]
"""Harness metrics of the model as it is now (keys: the ``EVAL_FIELDS`` after ``wall_s``,
less ``mean_return``)."""


def write_json(path: Path, data: dict[str, Any]) -> None:
    """The one writer of run configs (``<name>.json`` and ``best.json``), so both read alike."""
    path.write_text(json.dumps(data, indent=2, default=str) + "\n")


class Harness(BaseCallback):
    """Periodic harness evaluation, ``eval.csv``, best model, progress bar.

    ``evaluate`` runs every ``eval_every`` env steps and once more at the end of training unless
    the last step was just evaluated. The best evaluation (highest success rate, then lowest
    median convergence time [s]) is saved to ``out/best.zip`` with ``out/best.json``: the
    ``run_config`` plus ``timesteps_trained`` and the selecting ``eval.csv`` row.
    """

    def __init__(
        self,
        total_timesteps: int,
        eval_every: int,
        out: Path,
        run_config: dict[str, Any],
        evaluate: Evaluate,
    ) -> None:
        super().__init__()
        self.total_timesteps, self.eval_every = total_timesteps, eval_every
        self.out, self.run_config, self.evaluate = out, run_config, evaluate

    def _on_training_start(self) -> None:
        self.bar = tqdm(total=self.total_timesteps, unit="step", desc="train", smoothing=0.05)
        self.t0, self.next_eval, self.best = time.time(), self.eval_every, (-1.0, math.inf)
        self.last_eval = -1
        (self.out / "eval.csv").write_text(",".join(EVAL_FIELDS) + "\n")

    def _on_step(self) -> bool:
        self.bar.update(self.num_timesteps - self.bar.n)
        if self.num_timesteps >= self.next_eval:
            self.next_eval += self.eval_every
            self._evaluate()
        return True

    def _evaluate(self) -> None:
        self.last_eval = self.num_timesteps
        m = self.evaluate(self.model)
        rets = [ep["r"] for ep in self.model.ep_info_buffer or []] or [math.nan]
        row = {
            "timesteps": self.num_timesteps,
            "wall_s": time.time() - self.t0,
            **m,
            "mean_return": float(np.mean(rets)),
        }
        for k, v in m.items():
            self.logger.record(f"eval/{k}", v)
        with open(self.out / "eval.csv", "a") as f:
            f.write(",".join(f"{row[k]:.6g}" for k in EVAL_FIELDS) + "\n")
        score = (m["success_rate"], m["median_convergence_s"])
        if score[0] > self.best[0] or (score[0] == self.best[0] and score[1] < self.best[1]):
            self.best = score
            self.model.save(self.out / "best.zip")
            write_json(
                self.out / "best.json",
                {**self.run_config, "timesteps_trained": self.num_timesteps, "selection": row},
            )
        self.bar.set_postfix(tc=f"{m['median_convergence_s']:.2f}s", ok=f"{m['success_rate']:.2f}")

    def _on_training_end(self) -> None:
        if self.last_eval != self.num_timesteps:  # not evaluated at this step already
            self._evaluate()
        self.bar.close()


class WallClockLimit(BaseCallback):
    """Stop training once ``max_wall_s`` seconds have passed since it started (checked at every
    env step, so a PPO update already under way finishes first); the run then ends as at its
    last step (the harness's final evaluation, the model saved)."""

    def __init__(self, max_wall_s: float) -> None:
        super().__init__()
        self.max_wall_s = max_wall_s

    def _on_training_start(self) -> None:
        self.t0 = time.time()

    def _on_step(self) -> bool:
        return time.time() - self.t0 < self.max_wall_s


class CriticBurnIn(BaseCallback):
    """Hold the SAC actor at its initial (zero-residual) weights for ``burn_in`` env steps, so
    the critic first learns the value of the base law before the actor follows it (an
    untrained critic otherwise drags the residual to a harmful constant). A no-op for a model
    without an ``actor`` (PPO)."""

    def __init__(self, burn_in: int) -> None:
        super().__init__()
        self.burn_in = burn_in

    def _on_training_start(self) -> None:
        actor: Any = getattr(self.model, "actor", None)
        self.actor = actor
        self.saved = (
            None if actor is None else {k: v.clone() for k, v in actor.state_dict().items()}
        )

    def _on_step(self) -> bool:
        if self.saved is not None and self.num_timesteps < self.burn_in:
            self.actor.load_state_dict(self.saved)
        return True

    def _on_training_end(self) -> None:  # the last update ran after the last _on_step
        if self.saved is not None and self.num_timesteps <= self.burn_in:
            self.actor.load_state_dict(self.saved)


def make_callbacks(
    args: argparse.Namespace, out: Path, run_config: dict[str, Any], evaluate: Evaluate
) -> list[BaseCallback]:
    """Burn-in, harness and checkpoints, in that order (the burn-in restores the actor before
    the harness evaluates it at the same step)."""
    every = max(1, args.checkpoint_every // args.n_envs)
    ckpt = CheckpointCallback(every, str(out / "checkpoints"), name_prefix=args.name)
    harness = Harness(args.timesteps, args.eval_every, out, run_config, evaluate)
    return [CriticBurnIn(args.burn_in), harness, ckpt]
