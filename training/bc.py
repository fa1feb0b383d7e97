"""Behaviour cloning from a Minari dataset: ``inspect-env train-bc ID --out bc.zip``.

The dataset is one that ``inspect-env dataset`` wrote (or any Minari dataset of this env's
observation and action). Each step gives one pair: the input is the learned policies' vector
of :mod:`inspect_env.training.policy_io` (``policy_observation`` of the env observation), the
label the env action as that module's direct policy would have to command it:
``mode="direct", dofs="twist", twist_point="pivot"``, i.e. the recorded twist about the camera
moved to the pivot (``a_P = M^-1 a_B``), over ``(v_max, w_max)``, clipped to ``[-1, 1]``.
So the clone acts through the same ``direct_action`` map as a PPO policy trained with
``inspect-env train``, and ``inspect-env eval --policy bc.zip`` loads it as such one.

The network is a stable-baselines3 PPO ``MlpPolicy`` (so the file can be fine-tuned with PPO);
its action mean is fitted by mean squared error with Adam, the last ``--val-fraction`` of the
episodes held out; its log-std is set to ``--log-std`` (exploration for a later fine-tune; the
eval is deterministic). The loss per epoch goes to ``<out>_loss.csv``, the run config (dataset
id, sizes, epochs, versions, command) into the zip and beside it as ``<out>.json``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from inspect_env.core.cli_help import HelpFormatter
from inspect_env.core.constants import ACTION_ANGULAR_SCALE_RADPS, ACTION_LINEAR_SCALE_MPS
from inspect_env.core.errors import ConfigError, InspectEnvError
from inspect_env.core.extras import require
from inspect_env.training.policy_io import PolicyIOConfig, policy_observation, to_camera_matrix

BC_IO = PolicyIOConfig(mode="direct", dofs="twist", twist_point="pivot")


def label_of(env_action: np.ndarray, io: PolicyIOConfig = BC_IO) -> np.ndarray:
    """The direct policy action (6,) in [-1, 1] whose ``direct_action`` is ``env_action``
    (exact where no clip or speed scaling acts)."""
    twist_p = np.linalg.solve(to_camera_matrix(io), np.asarray(env_action, float).reshape(6))
    a = np.concatenate(
        [
            twist_p[:3] * (ACTION_LINEAR_SCALE_MPS / io.v_max_mps),
            twist_p[3:] * (ACTION_ANGULAR_SCALE_RADPS / io.w_max_radps),
        ]
    )
    return np.clip(a, -1.0, 1.0)


def pairs(episodes: Sequence[Any], io: PolicyIOConfig = BC_IO) -> tuple[np.ndarray, np.ndarray]:
    """(inputs (N, n_obs) float32, labels (N, 6) float32) of every step of ``episodes``
    (Minari ``EpisodeData``: ``observations`` a dict of (T + 1, ...) arrays, ``actions`` (T, 6))."""
    xs, ys = [], []
    for ep in episodes:
        obs, actions = ep.observations, np.asarray(ep.actions)
        for t in range(actions.shape[0]):
            xs.append(policy_observation({k: v[t] for k, v in obs.items()}, io))
            ys.append(label_of(actions[t], io))
    if not xs:
        raise ConfigError("the dataset holds no steps")
    return np.asarray(xs, np.float32), np.asarray(ys, np.float32)


def _take(x: Any, idx: Any) -> Any:
    """Rows ``idx`` of an input batch: an array, or a dict of arrays (a Dict observation)."""
    return {k: v[idx] for k, v in x.items()} if isinstance(x, dict) else x[idx]


def _size(x: Any) -> int:
    return len(next(iter(x.values()))) if isinstance(x, dict) else len(x)


def to_tensor(x: Any) -> Any:
    import torch

    return (
        {k: torch.as_tensor(v) for k, v in x.items()} if isinstance(x, dict) else torch.as_tensor(x)
    )


def action_mse(policy: Any, x: Any, y: Any, batch: int = 1024) -> float:
    """Mean squared error of ``policy``'s mean action on inputs ``x`` (tensors) to labels ``y``
    (nan with no rows), in batches of ``batch`` rows."""
    import torch

    n, total = _size(x), 0.0
    with torch.no_grad():
        for i in range(0, n, batch):
            idx = slice(i, i + batch)
            mean = policy.get_distribution(_take(x, idx)).distribution.mean
            total += float(((mean - y[idx]) ** 2).sum())
    return total / (n * y.shape[1]) if n else float("nan")


def fit(
    model: Any,
    train: tuple[Any, np.ndarray],
    val: tuple[Any, np.ndarray],
    epochs: int,
    batch: int,
    lr: float,
    seed: int,
) -> list[tuple[int, float, float]]:
    """Fit the PPO policy's action mean to the labels: ``(epoch, train mse, val mse)`` rows.
    The inputs are arrays, or dicts of arrays for a Dict observation (mode pixels)."""
    import torch

    torch.manual_seed(seed)
    policy = model.policy
    opt = torch.optim.Adam(policy.parameters(), lr=lr)
    (x, y), (xv, yv) = ((to_tensor(a), torch.as_tensor(b)) for a, b in (train, val))
    rng = np.random.default_rng(seed)
    rows = []
    for epoch in range(1, epochs + 1):
        policy.train()
        order = torch.as_tensor(rng.permutation(_size(x)))
        total = 0.0
        for i in range(0, _size(x), batch):
            idx = order[i : i + batch]
            mean = policy.get_distribution(_take(x, idx)).distribution.mean
            loss = ((mean - y[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        policy.eval()
        rows.append((epoch, total / _size(x), action_mse(policy, xv, yv)))
    return rows


def _split(episodes: list[Any], val_fraction: float) -> tuple[list[Any], list[Any]]:
    n_val = int(round(len(episodes) * val_fraction))
    if len(episodes) - n_val < 1:
        raise ConfigError(f"{len(episodes)} episodes leave none to train on at --val-fraction")
    return episodes[: len(episodes) - n_val], episodes[len(episodes) - n_val :]


def _model(env: Any, log_std: float, seed: int) -> Any:
    import torch
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0)
    with torch.no_grad():
        model.policy.log_std.fill_(log_std)
    return model


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="inspect-env train-bc",
        formatter_class=HelpFormatter,
        description="Clone a policy from a Minari dataset (inspect-env dataset writes one) into "
        "a stable-baselines3 PPO zip that inspect-env eval --policy loads.",
    )
    p.add_argument("dataset", help="Minari dataset id")
    p.add_argument("--out", type=Path, required=True, help="the model file to write (.zip)")
    p.add_argument("--dir", type=Path, help="datasets folder (sets MINARI_DATASETS_PATH)")
    p.add_argument("--epochs", type=int, default=30, help="passes over the data (default 30)")
    p.add_argument("--batch", type=int, default=256, help="minibatch size (default 256)")
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default 0.001)")
    p.add_argument(
        "--val-fraction", type=float, default=0.1, help="episodes held out (default 0.1)"
    )
    p.add_argument("--log-std", type=float, default=-2.0, help="policy log-std (default -2)")
    p.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    return p


def _check(args: argparse.Namespace) -> None:
    if args.out.suffix != ".zip":
        raise ConfigError(f"--out must name a .zip file, got {args.out}")
    if args.epochs < 1 or args.batch < 1:
        raise ConfigError("--epochs and --batch must be >= 1")
    if not 0 <= args.val_fraction < 1:
        raise ConfigError(f"--val-fraction must lie in [0, 1), got {args.val_fraction}")


def train_bc(args: argparse.Namespace, argv: Sequence[str]) -> dict[str, Any]:
    """Load, fit, save; the run config written."""
    import minari

    from inspect_env.training.policies import embed_run_config
    from inspect_env.training.policy_io import PolicyIO
    from inspect_env.training.train import _versions

    t0 = time.monotonic()
    try:
        ds = minari.load_dataset(args.dataset)
    except (ValueError, FileNotFoundError, KeyError) as exc:
        raise ConfigError(f"Minari dataset {args.dataset!r} cannot be loaded: {exc}") from None
    episodes = list(ds.iterate_episodes())
    train_eps, val_eps = _split(episodes, args.val_fraction)
    env = PolicyIO(ds.recover_environment(), **BC_IO.as_dict())
    model = _model(env, args.log_std, args.seed)
    empty = (np.zeros((0, 1), np.float32), np.zeros((0, 6), np.float32))
    val = pairs(val_eps) if val_eps else empty
    rows = fit(model, pairs(train_eps), val, args.epochs, args.batch, args.lr, args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    model.save(args.out)
    with args.out.with_name(args.out.stem + "_loss.csv").open("w", newline="") as f:
        csv.writer(f).writerows([("epoch", "train_mse", "val_mse"), *rows])
    spec = ds.spec.env_spec
    run_config = {
        "format": "inspect-env-run/1",
        "algorithm": "PPO",
        "residual": False,
        "residual_config": None,
        "policy_io": BC_IO.as_dict(),
        "env_id": spec.id if spec else None,
        "env": dict(spec.kwargs) if spec else {},
        "behaviour_cloning": {
            "dataset": args.dataset,
            "episodes_train": len(train_eps),
            "episodes_val": len(val_eps),
            "steps": int(ds.total_steps),
            "epochs": args.epochs,
            "final_train_mse": rows[-1][1],
            "final_val_mse": rows[-1][2],
        },
        "seed": args.seed,
        "command": "inspect-env train-bc " + " ".join(argv),
        "versions": _versions(),
        "wall_time_s": round(time.monotonic() - t0, 1),
    }
    embed_run_config(args.out, run_config)
    args.out.with_suffix(".json").write_text(json.dumps(run_config, indent=2, default=str) + "\n")
    return run_config


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        require("rl", "inspect-env train-bc")
        require("data", "inspect-env train-bc")
        _check(args)
        if args.dir is not None:
            os.environ["MINARI_DATASETS_PATH"] = str(args.dir.resolve())
        rc = train_bc(args, argv)
    except InspectEnvError as exc:
        print(f"inspect-env train-bc: {exc}", file=sys.stderr)
        return 2
    bc = rc["behaviour_cloning"]
    print(
        f"wrote {args.out}: {bc['steps']} steps of {args.dataset}, {args.epochs} epochs, "
        f"mse train {bc['final_train_mse']:.4g} / held-out {bc['final_val_mse']:.4g}"
    )
    return 0
