"""Rollouts as a Minari dataset (Farama's format for offline RL and imitation learning).

``inspect-env dataset --policy P --scenario S --episodes N --id NAMESPACE/NAME-v0`` runs ``P``
on the scenario's seeds, through the same per-episode function as ``inspect-env eval``
(:func:`inspect_env.envs.rollout.rollout`), and writes every step: the env's observation (the
``Dict`` of :mod:`inspect_env.envs.observation`, ``T + 1`` entries per episode, the reset
observation first), the env action (the 6-D camera twist in ``[-1, 1]``), the reward, the
termination and truncation flags, and per-step infos (``INFO_KEYS``: the true error, the sim
clock, the camera speed, whether perception was valid). The env is the image-free one, or for a
policy that reads the depth image the image env with the options it records (a pixels policy's
``depth_obs_source``; ``--depth-obs`` over it), as ``inspect-env eval`` builds it
(``ResolvedPolicy.episode_env``); its observations then hold the ``depth`` image. The dataset's
env spec is the registered id with the scenario's options and those, so
``minari.load_dataset(ID).recover_environment()`` builds the env the data came from. Minari
stores under ``MINARI_DATASETS_PATH`` (default ``~/.minari/datasets``; ``--dir`` sets it for
one command).

Episodes are cut where the harness cuts them (the scenario's duration, or ``--duration``); the
last step of an episode that was not terminated is marked truncated, as a ``TimeLimit`` would.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import EnvSpec

from inspect_env.core.cli_help import HelpFormatter
from inspect_env.core.errors import ConfigError, InspectEnvError
from inspect_env.core.extras import require
from inspect_env.envs.registration import env_id
from inspect_env.scene.scenarios import SCENARIOS, Scenario, get_scenario

INFO_KEYS = ("error_deg", "t_s", "camera_speed_mps", "perception_valid")


def require_minari() -> Any:
    """The ``minari`` module, or ``MissingExtraError`` naming the ``[data]`` extra (one line)."""
    require("data", "inspect-env dataset")
    import minari

    return minari


@dataclass
class _Episode:
    observations: dict[str, list[np.ndarray]] = field(default_factory=dict)
    actions: list[np.ndarray] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    terminations: list[bool] = field(default_factory=list)
    truncations: list[bool] = field(default_factory=list)
    infos: dict[str, list[float]] = field(default_factory=dict)

    def add(self, obs: Mapping[str, Any], info: Mapping[str, Any]) -> None:
        for k, v in obs.items():
            self.observations.setdefault(k, []).append(np.array(v, copy=True))
        for k in INFO_KEYS:
            self.infos.setdefault(k, []).append(float(info[k]))


class EpisodeRecorder(gym.Wrapper):
    """Keeps every step of every episode it sees (``episodes``, one ``_Episode`` each)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.episodes: list[tuple[int | None, _Episode]] = []

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        episode = _Episode()
        episode.add(obs, info)
        self.episodes.append((seed, episode))
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        episode = self.episodes[-1][1]
        episode.add(obs, info)
        episode.actions.append(np.array(action, dtype=np.float32, copy=True))
        episode.rewards.append(float(reward))
        episode.terminations.append(bool(terminated))
        episode.truncations.append(bool(truncated))
        return obs, reward, terminated, truncated, info


def _plain(value: Any) -> Any:
    """JSON-friendly copy of an option (Gymnasium writes the spec's kwargs as JSON)."""
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def scenario_spec(
    sc: Scenario,
    noise: str = "d405",
    perception_model: str = "pipeline",
    episode_s: float | None = None,
    image: bool = False,
    env: tuple[tuple[str, Any], ...] = (),
) -> EnvSpec:
    """The image-free id's spec (the image env's with ``image``) with the scenario's options
    and ``env`` (``EnvConfig`` fields) over them, cut at ``episode_s`` (the scenario's duration
    by default) by ``make_timed`` alone: the spec a dataset carries, so
    ``recover_environment()`` builds the env the data came from."""
    import inspect_env  # noqa: F401  (registers the ids)

    kwargs = _plain(sc.env_kwargs(noise, include_depth=image))
    base = gym.spec(env_id(image))
    kwargs.update(_plain(dict(env)))
    kwargs.update(episode_s=episode_s or sc.duration_s, perception_model=perception_model)
    return dataclasses.replace(base, kwargs={**base.kwargs, **kwargs}, max_episode_steps=None)


def collect(
    make_policy: Callable[[Any, float], Any],
    sc: Scenario,
    seeds: Sequence[int],
    noise: str = "d405",
    perception_model: str = "pipeline",
    duration_s: float | None = None,
    image: bool = False,
    env_options: tuple[tuple[str, Any], ...] = (),
) -> tuple[list[Any], EnvSpec]:
    """Run a policy (``make_policy(controller, ctrl_dt_s)``, as ``resolve_policy`` gives it)
    on ``seeds`` for ``duration_s`` (the scenario's by default) on the env of ``image`` and
    ``env_options`` (``ResolvedPolicy.episode_env``): the episodes as Minari
    ``EpisodeBuffer`` s, and the spec of their env."""
    from inspect_env.controllers.admittance import scenario_controller
    from inspect_env.envs.rollout import rollout

    spec = scenario_spec(sc, noise, perception_model, duration_s, image, env_options)
    made = gym.make(spec)
    env = EpisodeRecorder(made)
    dt = made.unwrapped.cfg.ctrl_dt_s
    policy = make_policy(scenario_controller(sc), dt)
    n_steps = sc.n_steps(dt, duration_s)
    for seed in seeds:
        rollout(env, policy, int(seed), n_steps)
    return episode_buffers(env), spec


def episode_buffers(recorder: EpisodeRecorder) -> list[Any]:
    """The recorder's episodes with at least one step, as Minari ``EpisodeBuffer`` s."""
    kept = [(seed, ep) for seed, ep in recorder.episodes if ep.actions]
    return [_buffer(i, seed, ep) for i, (seed, ep) in enumerate(kept)]


def _buffer(index: int, seed: int | None, ep: _Episode) -> Any:
    from minari.data_collector import EpisodeBuffer

    truncations = list(ep.truncations)
    if not ep.terminations[-1]:
        truncations[-1] = True  # cut at the scenario's duration, as a TimeLimit would
    return EpisodeBuffer(
        id=index,
        seed=seed,
        observations={k: np.stack(v) for k, v in ep.observations.items()},
        actions=np.stack(ep.actions),
        rewards=list(ep.rewards),
        terminations=list(ep.terminations),
        truncations=truncations,
        infos={k: np.asarray(v) for k, v in ep.infos.items()},
    )


def write_dataset(
    dataset_id: str,
    buffers: list[Any],
    spec: EnvSpec,
    algorithm: str,
    description: str,
    overwrite: bool = False,
) -> Any:
    """Write ``buffers`` as the Minari dataset ``dataset_id``; an existing one is refused
    unless ``overwrite``."""
    minari = require_minari()
    from minari.storage.datasets_root_dir import get_dataset_path

    if not buffers:
        raise ConfigError("no episodes to write")
    if get_dataset_path(dataset_id).exists():
        if not overwrite:
            raise ConfigError(
                f"Minari dataset {dataset_id!r} exists ({get_dataset_path(dataset_id)}); "
                "pass --overwrite or a new id"
            )
        minari.delete_dataset(dataset_id)
    # the depth image stored as it is: Minari JPEG-encodes a uint8 image by default (lossy,
    # and it cannot encode the image's one channel)
    lossless = {"jpeg_encoding": False} if spec.kwargs.get("include_depth") else {}
    with warnings.catch_warnings():
        for what in ("author_email", "code_permalink"):  # none to give; not a defect
            warnings.filterwarnings("ignore", message=f"`{what}` is set to None")
        return minari.create_dataset_from_buffers(
            dataset_id,
            buffers,
            env=spec,
            eval_env=spec,
            algorithm_name=algorithm,
            author="inspect-env",
            description=description,
            **lossless,
        )


def write_teleop_dataset(session: Any, dataset_id: str, overwrite: bool = False) -> Any:
    """The trials of a ``TeleopSession(record_steps=True)`` that ran at least one step, as a
    dataset; the env spec is the session's scenario (``human-30``) without an episode limit of
    its own (a trial ends when the operator says so)."""
    if session.recorder is None:
        raise ConfigError("the teleop session kept no steps (record_steps=False)")
    mode = "assisted" if session.assist else "manual"
    spec = scenario_spec(session.scenario, session.env.cfg.noise, episode_s=3600.0)
    return write_dataset(
        dataset_id,
        episode_buffers(session.recorder),
        spec,
        algorithm=f"teleop-{mode}",
        description=f"human teleoperation ({mode}) of scenario {session.scenario.name}",
        overwrite=overwrite,
    )


def build_parser() -> argparse.ArgumentParser:
    from inspect_env.envs.cli_options import add_depth_obs_argument, add_env_options

    p = argparse.ArgumentParser(
        prog="inspect-env dataset",
        formatter_class=HelpFormatter,
        description="Run a policy over a scenario's seeds and write every step as a Minari "
        "dataset (minari.load_dataset(ID) reads it; inspect-env train-bc ID clones a policy "
        "from it).",
    )
    p.add_argument("--id", required=True, help="dataset id, e.g. inspect/randomised-admittance-v0")
    p.add_argument("--policy", default="admittance", help="as in inspect-env eval --policy")
    p.add_argument("--scenario", default="randomised", choices=list(SCENARIOS))
    p.add_argument("--episodes", type=int, default=20, help="episodes (default 20)")
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument(
        "--duration", type=float, default=None, metavar="S",
        help="episode length [s] (default: the scenario's)",
    )  # fmt: skip
    add_env_options(p, "noise", "perception_model")
    add_depth_obs_argument(p)
    p.add_argument("--dir", type=Path, help="datasets folder (sets MINARI_DATASETS_PATH)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset id")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        require_minari()
        if args.episodes < 1:
            raise ConfigError(f"--episodes must be >= 1, got {args.episodes}")
        from inspect_env.envs.cli_options import check_duration

        check_duration(args.duration)
        if args.dir is not None:
            os.environ["MINARI_DATASETS_PATH"] = str(args.dir.resolve())
        from inspect_env.training.policies import resolve_policy

        resolved = resolve_policy(args.policy)
        image, env = resolved.episode_env(False, args.depth_obs, args.perception)
        sc = get_scenario(args.scenario)
        seeds = range(args.seed, args.seed + args.episodes)
        buffers, spec = collect(resolved.make, sc, seeds, args.noise, args.perception,
                                args.duration, image, env)  # fmt: skip
        ds = write_dataset(
            args.id,
            buffers,
            spec,
            algorithm=str(args.policy),
            description=f"{args.policy} on scenario {sc.name} ({sc.description}), seeds "
            f"{seeds.start}-{seeds.stop - 1}, noise {args.noise}, perception {args.perception}",
            overwrite=args.overwrite,
        )
    except InspectEnvError as exc:
        print(f"inspect-env dataset: {exc}", file=sys.stderr)
        return 2
    print(f"wrote Minari dataset {args.id}: {ds.total_episodes} episodes, {ds.total_steps} steps")
    return 0
