"""``inspect-env train``: train from an rl-zoo3 hyperparameter file (the default path).

Usage::

    inspect-env train [--config ppo_residual.yml] [--env InspectSurfaceLite-v1]
        [--algo ppo|sac] [--seed S [S ...]] [--timesteps N] [--out DIR] [--name NAME] [...]

Without ``--config`` the recommended PPO residual (``ppo_residual.yml``) trains. A ``--config``
that is not a file is looked up by name among the files shipped with the package
(:func:`resolve_config`: ``training/hyperparams/``, installed as
``inspect_env/training/hyperparams/``), so ``--config ppo.yml`` works from any folder.
The file is the one rl-zoo3 reads (:mod:`inspect_env.training.zoo`); the algorithm comes from
``--algo`` or the file name (``ppo*.yml``, ``sac*.yml``). ``--timesteps`` is met as closely as
the algorithm's whole rollouts allow (:func:`plan_timesteps`). Envs:
``gymnasium.make(env, **env_kwargs)`` under ``Monitor`` and the file's ``env_wrapper``
(:class:`inspect_env.training.policy_io.PolicyIO`: the policy's scaled observation, and the
direct or residual action); env ``i`` of ``K`` resets episode ``j``
with seed ``seed + i + j K`` and refuses to reach ``--eval-seed``
(``inspect_env.training.train.SeededResets``).

Every ``--eval-every`` env steps the deterministic policy runs ``--eval-episodes`` episodes of
``--eval-s`` seconds (seeds from ``--eval-seed``, the selection seeds, never the held-out ones)
through the harness' rollout and metrics, with ``--eval-perception``: the surrogate by default,
like the training envs of the shipped files, so the curves are cheap; ``pipeline`` evaluates the
curves on the depth image + estimator instead. The held-out comparison is ``inspect-env eval``,
on the pipeline.

Output, per seed in ``DIR/seed<S>/``: ``<name>.zip`` and ``<name>.json`` (the run config:
file, hyperparameters, the policy interface, seeds, versions, wall time; loadable by
``inspect-env eval --policy``; the zip carries the same config, so it loads alone),
``best.zip``/``best.json``, ``eval.csv``; and in ``DIR``:
``curve.csv`` and ``curve.png``, the learning curves over the seeds
(:mod:`inspect_env.training.curves`).

``--ray [ADDRESS]`` trains each seed as a Ray task (:func:`train_on_ray`; the cluster and its
token as ``inspect-env eval --ray``, :mod:`inspect_env.core.ray_backend`): a task trains
into a temporary folder of its node and returns the seed folder's files, which this process
writes to ``DIR/seed<S>/``; the curves are then drawn here. A seed's files are the files a local
run writes, and with the same seed the same model (same parameters on CPU; the json differs in
its wall time and in the command, which names ``--ray``).

``--optimize --n-trials N`` searches the file's hyperparameters with Optuna and rl-zoo3's sampler
instead, each trial a run of :func:`train_one` from its own file (``DIR/trial_<N>/``), locally
or as Ray tasks: :mod:`inspect_env.training.optimize`.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym

from inspect_env.core.cli_help import HelpFormatter
from inspect_env.core.errors import ConfigError, InspectEnvError
from inspect_env.envs.calibration_file import calibration_record, resolve_calibration
from inspect_env.envs.cli_options import add_env_option, add_env_options
from inspect_env.envs.registration import ENV_ID, LITE_ENV_ID
from inspect_env.training import optimize, zoo
from inspect_env.training.policy_io import PolicyIO, PolicyIOConfig

EXIT_FAILED, EXIT_BAD_INPUT = 1, 2
ENV_IDS = (LITE_ENV_ID, ENV_ID)  # image-free (PolicyIO's vector), with the image (mode pixels)
HYPERPARAMS = Path(__file__).resolve().parent / "hyperparams"  # the shipped files
DEFAULT_CONFIG = "ppo_residual.yml"  # the recommended set-up: PPO residual on the paper's law


def shipped_configs() -> list[str]:
    """File names of the hyperparameter files shipped with the package."""
    return sorted(p.name for p in HYPERPARAMS.glob("*.yml"))


def resolve_config(path: Path) -> Path:
    """``path`` if it is a file; else the shipped file of that name (a bare name, or one under a
    ``training/hyperparams/`` folder that is not here, e.g. the README's commands run outside a
    checkout); else ``ConfigError`` naming the shipped files."""
    path = Path(path)
    if path.is_file():
        return path
    shipped = HYPERPARAMS / path.name
    by_name = path.parent == Path(".") or path.parent.parts[-2:] == ("training", "hyperparams")
    if by_name and shipped.is_file():
        return shipped
    raise ConfigError(
        f"--config {path}: no such file, and not a shipped hyperparameter file; shipped: "
        f"{', '.join(shipped_configs())} (in {HYPERPARAMS})"
    )


def plan_timesteps(algo: str, hp: dict[str, Any], requested: int) -> tuple[int, str | None]:
    """The env steps a run of ``requested`` steps trains, and a note when that differs.

    SB3 counts steps in whole vector steps (``n_envs`` at a time), and PPO in whole rollouts of
    ``n_steps x n_envs``: its ``learn`` collects rollouts until the count is reached, so a
    budget smaller than one rollout used to train a whole one (1000 steps asked, 8 x 256 =
    2048 trained). Here a budget smaller than one rollout shortens the rollout to
    ``ceil(requested / n_envs)`` steps per env (``n_steps`` and, if larger, ``batch_size``
    lowered in ``hp``); a larger budget keeps the file's ``n_steps`` (a hyperparameter) and
    trains the next whole rollout count, which the note says."""
    n_envs = int(hp.get("n_envs", 1))
    per_env = math.ceil(requested / n_envs)
    if algo != "ppo":
        planned = per_env * n_envs
        note = None if planned == requested else f"whole vector steps of {n_envs} envs"
        return planned, note
    n_steps = int(hp.get("n_steps", PPO_N_STEPS))
    if per_env < n_steps:
        hp["n_steps"] = per_env
        if int(hp.get("batch_size", PPO_BATCH_SIZE)) > per_env * n_envs:
            hp["batch_size"] = per_env * n_envs
        planned = per_env * n_envs
        note = f"n_steps {n_steps} -> {per_env}: a budget smaller than one PPO rollout"
        if planned != requested:
            note += f" (whole vector steps of {n_envs} envs)"
        return planned, note
    rollout = n_steps * n_envs
    planned = math.ceil(requested / rollout) * rollout
    note = None if planned == requested else f"whole PPO rollouts of {n_steps} x {n_envs} steps"
    return planned, note


PPO_N_STEPS, PPO_BATCH_SIZE = 2048, 64  # stable-baselines3's PPO defaults


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="inspect-env train",
        description="Train a policy with stable-baselines3 (CPU) from an rl-zoo3 hyperparameter "
        f"file; without --config the recommended PPO residual on the admittance law "
        f"({DEFAULT_CONFIG}). Shipped files, found by name from any folder: "
        f"{', '.join(shipped_configs())}. Trains on the env_kwargs of the file (the shipped "
        "ones: the perception surrogate), evaluates the learning curves on the selection seeds "
        "with --eval-perception, and writes DIR/seed<S>/<name>.zip and .json (loadable by "
        "inspect-env eval --policy), best.zip, eval.csv, and DIR/curve.png and curve.csv.",
        formatter_class=HelpFormatter,
    )
    add = p.add_argument
    add(
        "--config",
        type=Path,
        default=Path(DEFAULT_CONFIG),
        help="rl-zoo3 hyperparameter file (.yml): a path, or the name of a shipped one",
    )
    add(
        "--env",
        default=None,
        choices=ENV_IDS,
        help=f"env id in the file; default: the file's only one, else {LITE_ENV_ID}",
    )
    add("--algo", choices=zoo.ALGOS, default=None, help="algorithm; default: from the file name")
    add("--seed", type=int, nargs="+", default=[0], help="one training run per seed")
    add(
        "--timesteps",
        type=int,
        default=None,
        help="env steps per seed; default: the file's n_timesteps (PPO trains whole rollouts: "
        "a budget under one rollout shortens n_steps, a larger one rounds up to whole rollouts)",
    )
    add("--n-envs", type=int, default=None, help="training envs; default: the file's n_envs")
    add(
        "--hyperparams",
        nargs="*",
        default=[],
        metavar="KEY:VALUE",
        help="override hyperparameters, as rl-zoo3's flag (e.g. n_steps:64 learning_starts:50)",
    )
    add(
        "--vec",
        choices=("dummy", "subproc"),
        default="dummy",
        help="envs in this process (dummy) or one process each (subproc)",
    )
    add("--eval-seed", type=int, default=10_000, help="first evaluation (selection) seed")
    add("--eval-episodes", type=int, default=10, help="episodes per evaluation")
    add("--eval-every", type=int, default=50_000, help="env steps between evaluations")
    add("--eval-s", type=float, default=15.0, help="evaluation episode length [s]")
    add_env_option(
        p,
        "perception_model",
        flag="--eval-perception",
        default=None,
        help="perception of the learning-curve evaluations: the fast stand-in the shipped "
        "vector files train on, or the depth image + estimator (about 6x slower); default: the "
        "training envs' (the file's perception_model, else surrogate); held-out results: "
        "inspect-env eval, which uses the pipeline",
    )
    add_env_options(
        p, "calibration", help={"calibration": "train and evaluate in the sim fitted to the "
        "arm and camera: this calibration file (inspect-env calibrate ... --out FILE) in every "
        "env; overrides a calibration: in the file's env_kwargs"},
    )  # fmt: skip
    add(
        "--max-wall-s",
        type=float,
        default=None,
        metavar="S",
        help="stop a seed's training after S seconds of wall time (at the next env step; its "
        "model is then evaluated and saved as at the end, the json records the steps trained)",
    )
    add("--torch-threads", type=int, default=1, help="torch CPU threads")
    add(
        "--ray",
        nargs="?",
        const="",
        default=None,
        metavar="ADDRESS",
        help="train each --seed (or each trial of --optimize) as a Ray task on the cluster at "
        "ADDRESS (auto, HOST:PORT, "
        "ray://HOST:PORT, or local for a private instance; no value: $RAY_ADDRESS or auto); "
        "each seed's files come back and are written under --out here, as a local run writes "
        "them; needs pip install 'inspect-env[ray]'",
    )
    add(
        "--dagger-rounds",
        type=int,
        default=0,
        help="pixels files only: before PPO, warm-start the actor by DAgger from the admittance "
        "law on the ground truth, this many rounds (0: none; inspect_env.training.dagger)",
    )
    add(
        "--dagger-teacher",
        choices=("law", "proportional"),
        default="law",
        help="DAgger's teacher, on the ground truth: the admittance law, or the tilt rate "
        "e / 1 s about the pivot",
    )
    add("--dagger-episodes", type=int, default=10, help="episodes per DAgger round")
    add("--dagger-epochs", type=int, default=5, help="fitting passes per DAgger round")
    add("--dagger-lr", type=float, default=1e-3, help="DAgger's Adam learning rate")
    add("--dagger-noise", type=float, default=0.1, help="action noise of DAgger's rollouts")
    optimize.add_options(p)
    add("--out", type=Path, default=Path("runs/zoo"), help="output folder")
    add("--name", default="policy", help="file name of the saved models, without .zip")
    add(
        "--first-round",
        action="store_true",
        help="train the first-round residual instead (Dict observation, SAC or PPO from flags "
        "or a JSON file, behaviour-cloning warm start; its options: inspect-env train "
        "--first-round --help)",
    )
    return p


def algo_of(args: argparse.Namespace) -> str:
    if args.algo:
        return args.algo
    stem = args.config.stem.lower()
    for algo in zoo.ALGOS:
        if stem.startswith(algo):
            return algo
    raise ConfigError(
        f"cannot tell the algorithm from the file name {args.config.name!r}: "
        f"pass --algo ({', '.join(zoo.ALGOS)})"
    )


def _first_round_only(unknown: list[str]) -> list[str]:
    """The options in ``unknown`` that the first-round path takes (an earlier command line)."""
    from inspect_env.training.train import build_parser as first_round_parser

    theirs = {o for a in first_round_parser()._actions for o in a.option_strings}
    return [u.split("=")[0] for u in unknown if u.split("=")[0] in theirs]


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, dict[str, Any]]:
    parser = build_parser()
    args, unknown = parser.parse_known_args(argv)
    if theirs := _first_round_only(unknown):
        raise ConfigError(
            f"{', '.join(theirs)}: option(s) of the first-round residual, not of the "
            "hyperparameter-file path: add --first-round (inspect-env train --first-round --help)"
        )
    if unknown:
        parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    args.config = resolve_config(args.config)
    args.algo = algo_of(args)
    if args.env is None:
        ids = list(zoo.read_yaml(args.config))
        args.env = ids[0] if len(ids) == 1 and ids[0] in ENV_IDS else LITE_ENV_ID
    hp = zoo.load_hyperparams(args.config, args.env, args.algo, zoo.overrides(args.hyperparams))
    if zoo.wrapper_options(hp, PolicyIO) is None:
        raise ConfigError(
            f"--config {args.config}: env_wrapper must include "
            "inspect_env.training.policy_io.PolicyIO (the policy's observation and action "
            "scales); a plain Dict-observation run is the JSON path of inspect-env train"
        )
    norm = zoo.normalize_kwargs(hp)
    if norm is not None and norm.get("norm_obs", True):
        raise ConfigError(
            "normalize must not normalise observations (PolicyIO scales them, and a saved "
            'policy carries no running statistics): use "dict(norm_obs=False, norm_reward=True)"'
        )
    _check_env(args, hp)
    _calibrate(args, hp)
    if args.timesteps is not None:
        hp["n_timesteps"] = args.timesteps
    if args.n_envs is not None:
        hp["n_envs"] = args.n_envs
    if int(hp["n_timesteps"]) < 1 or int(hp.get("n_envs", 1)) < 1:
        raise ConfigError("n_timesteps and n_envs must be >= 1")
    if args.dagger_rounds and (io_config(hp).mode != "pixels" or args.algo != "ppo"):
        raise ConfigError("--dagger-rounds warm-starts a PPO pixels file (PolicyIO mode pixels)")
    if min(args.dagger_rounds, args.dagger_episodes - 1, args.dagger_epochs - 1) < 0 or not (
        math.isfinite(args.dagger_lr) and args.dagger_lr > 0 and args.dagger_noise >= 0
    ):
        raise ConfigError("--dagger-rounds >= 0, --dagger-episodes and --dagger-epochs >= 1, "
                          "--dagger-lr > 0 and --dagger-noise >= 0")  # fmt: skip
    if args.max_wall_s is not None and not (math.isfinite(args.max_wall_s) and args.max_wall_s > 0):
        raise ConfigError(f"--max-wall-s must be a number of seconds > 0, got {args.max_wall_s}")
    args.timesteps_asked = int(hp["n_timesteps"])
    optimize.check(args)
    hp["n_timesteps"], note = plan_timesteps(args.algo, hp, args.timesteps_asked)
    if note and not args.optimize:  # a search plans each trial's own n_steps
        print(
            f"inspect-env train: {hp['n_timesteps']} env steps for {args.timesteps_asked} "
            f"asked ({note})"
        )
    return args, hp


def _check_env(args: argparse.Namespace, hp: dict[str, Any]) -> None:
    """The env id fits the interface (the image env for mode pixels, the image-free one for the
    vector modes), and ``--eval-perception`` defaults to the training envs' perception;
    ``ConfigError`` on a mismatch, before anything runs."""
    pixels = io_config(hp).mode == "pixels"
    want = ENV_ID if pixels else LITE_ENV_ID
    if args.env != want:
        raise ConfigError(
            f"--config {args.config}: PolicyIO mode {io_config(hp).mode!r} trains on {want}, "
            f"the file's entry is for {args.env}"
        )
    trained = (hp.get("env_kwargs") or {}).get("perception_model", "surrogate")
    if args.eval_perception is None:
        args.eval_perception = trained
    if pixels and args.eval_perception == "surrogate":
        raise ConfigError(
            "--eval-perception surrogate makes no depth image, which a pixels policy needs: "
            "use --eval-perception pipeline"
        )


def _calibrate(args: argparse.Namespace, hp: dict[str, Any]) -> None:
    """``--calibration FILE``, else the file's ``env_kwargs: {calibration: FILE}``, checked now
    (``ConfigError`` naming the file and the problem) and put into ``hp``'s env_kwargs as an
    absolute path; ``args.calibration`` is the same path (None: no calibration)."""
    env_kwargs = dict(hp.get("env_kwargs") or {})
    given = args.calibration if args.calibration is not None else env_kwargs.get("calibration")
    args.calibration = resolve_calibration(given)
    if args.calibration is not None:
        hp["env_kwargs"] = {**env_kwargs, "calibration": args.calibration}


def make_env_fn(args: argparse.Namespace, hp: dict[str, Any], seed: int, rank: int,
                dagger: bool = False):  # fmt: skip
    """Env ``rank``'s maker; ``dagger``: one env of seeds from ``seed``, its raw steps kept
    under the wrappers for the teacher (``dagger.RawStep``) in place of ``Monitor``."""

    def make() -> gym.Env:
        from stable_baselines3.common.monitor import Monitor

        from inspect_env.training.dagger import RawStep
        from inspect_env.training.train import SeededResets

        env = gym.make(args.env, **dict(hp.get("env_kwargs") or {}))
        n = 1 if dagger else int(hp.get("n_envs", 1))
        env = SeededResets(env, seed, rank, n, args.eval_seed)
        env = RawStep(env) if dagger else Monitor(env)
        for cls, kwargs in zoo.wrappers(hp):
            env = cls(env, **kwargs)
        return env

    return make


def make_vec_env(args: argparse.Namespace, hp: dict[str, Any], seed: int):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecNormalize

    n = int(hp.get("n_envs", 1))
    fns = [make_env_fn(args, hp, seed, i) for i in range(n)]
    venv: VecEnv = (
        SubprocVecEnv(fns, start_method="spawn")
        if args.vec == "subproc" and n > 1
        else DummyVecEnv(fns)
    )
    norm = zoo.normalize_kwargs(hp)
    return venv if norm is None else VecNormalize(venv, **norm)


def io_config(hp: dict[str, Any]) -> PolicyIOConfig:
    return PolicyIOConfig.from_dict(zoo.wrapper_options(hp, PolicyIO) or {})


def build_model(args: argparse.Namespace, hp: dict[str, Any], venv: Any, seed: int) -> Any:
    """The SB3 model; a residual policy starts at a zero residual (mean layer zeroed)."""
    import torch

    cls = zoo.algo_class(args.algo)
    model = cls(hp.get("policy", "MlpPolicy"), venv, seed=seed, device="cpu", verbose=0,
                **zoo.model_kwargs(hp))  # fmt: skip
    if io_config(hp).mode == "residual":
        layer = model.actor.mu if args.algo == "sac" else model.policy.action_net
        if isinstance(layer, torch.nn.Sequential):  # SAC with gSDE: Linear, then Hardtanh
            layer = next(m for m in layer if isinstance(m, torch.nn.Linear))
        with torch.no_grad():
            layer.weight.zero_()
            layer.bias.zero_()
    return model


def eval_env_kwargs(hp: dict[str, Any], perception: str) -> dict[str, Any]:
    """The evaluation env: the scene of the training env (its env_kwargs less the training-only
    reward and episode length), with ``perception``."""
    kw = {k: v for k, v in (hp.get("env_kwargs") or {}).items()}
    kw = {k: v for k, v in kw.items() if k not in ("reward", "max_episode_steps")}
    kw.update(include_depth=io_config(hp).mode == "pixels", perception_model=perception)
    return kw


def evaluator(args: argparse.Namespace, hp: dict[str, Any], run_config: dict[str, Any]):
    """``evaluate(model) -> metrics`` on the selection seeds (``inspect_env.training.train``
    metrics)."""
    from inspect_env.training.policies import LoadedModel, ModelPolicy
    from inspect_env.training.train import SelectionEval, evaluate_policy

    spec = SelectionEval.of(args, eval_env_kwargs(hp, args.eval_perception))
    io = io_config(hp)

    def evaluate(model: Any) -> dict[str, float]:
        loaded = LoadedModel(
            model, args.algo.upper(), Path("."), run_config, io.residual_config(),
            io.mode == "pixels", io,
        )  # fmt: skip
        return evaluate_policy(ModelPolicy(loaded), spec)

    return evaluate


def run_config_of(args, hp, raw_hp, argv, seed) -> dict[str, Any]:
    from inspect_env.training.train import _cpus, _versions

    io = io_config(hp)
    res = io.residual_config()
    return {
        "format": "inspect-env-run/1",
        "algorithm": args.algo.upper(),
        "residual": res is not None,
        "residual_config": None if res is None else res.as_dict(),
        "policy_io": io.as_dict(),
        "env_id": args.env,
        "env": eval_env_kwargs(hp, "pipeline"),
        "calibration": calibration_record(args.calibration),
        "config_file": str(args.config),
        "hyperparams": raw_hp,
        "timesteps_asked": args.timesteps_asked,
        "seed": seed,
        "train_seeds": f"from {seed}, env i episode j: seed + i + j * n_envs",
        "eval_seeds": f"{args.eval_seed} .. {args.eval_seed + args.eval_episodes - 1}",
        "command": "inspect-env train " + " ".join(argv),
        "versions": _versions(),
        "machine": {"cpus": _cpus(), "platform": platform.platform()},
    }


def baseline_eval(args: argparse.Namespace, hp: dict[str, Any]) -> dict[str, float]:
    """The admittance law on the selection seeds, as the curves' reference."""
    from inspect_env.controllers.policy import AdmittancePolicy
    from inspect_env.training.train import SelectionEval, evaluate_policy

    spec = SelectionEval.of(args, eval_env_kwargs(hp, args.eval_perception))
    return evaluate_policy(AdmittancePolicy(), spec)


def train_one(args, hp, raw_hp, argv, seed: int, baseline: dict[str, float]) -> Path:
    from inspect_env.training.callbacks import Harness, WallClockLimit, write_json
    from inspect_env.training.policies import embed_run_config, run_config_path

    class HarnessFromZero(Harness):
        """Also evaluates the initial policy (the curves start at step 0)."""

        def _on_training_start(self) -> None:
            super()._on_training_start()
            self._evaluate()

    out = args.out / f"seed{seed}"
    out.mkdir(parents=True, exist_ok=True)
    run_config = run_config_of(args, hp, raw_hp, argv, seed)
    run_config["baseline_eval"] = baseline
    steps = int(hp["n_timesteps"])
    venv = make_vec_env(args, hp, seed)
    t0 = time.time()
    try:
        model = build_model(args, hp, venv, seed)
        if args.dagger_rounds:
            from inspect_env.training import dagger

            def make(base: int) -> gym.Env:
                return make_env_fn(args, hp, base, 0, dagger=True)()

            run_config["dagger"] = dagger.warm_start(model, make, io_config(hp), args, seed, out)
            imitation = out / "dagger.zip"  # the imitation policy alone, before PPO
            model.save(imitation)
            done = {"timesteps_trained": 0, "wall_time_s": time.time() - t0}
            write_json(run_config_path(imitation), {**run_config, **done})
            embed_run_config(imitation, json.loads(run_config_path(imitation).read_text()))
        evaluate = evaluator(args, hp, run_config)
        harness = HarnessFromZero(steps, args.eval_every, out, run_config, evaluate)
        extra = [cls(**kwargs) for cls, kwargs in zoo.callbacks(hp)]  # the file's, first
        if args.max_wall_s is not None:
            extra.append(WallClockLimit(args.max_wall_s))
        model.learn(steps, callback=[*extra, harness])
    finally:
        venv.close()
    path = out / f"{args.name}.zip"
    model.save(path)
    run_config.update(wall_time_s=time.time() - t0, timesteps_trained=model.num_timesteps)
    if args.max_wall_s is not None:
        run_config["max_wall_s"] = args.max_wall_s
    write_json(run_config_path(path), run_config)
    embed_run_config(path, run_config)  # the zip alone rebuilds the policy, as train.py's
    best = out / "best.zip"
    if best.is_file() and run_config_path(best).is_file():
        embed_run_config(best, json.loads(run_config_path(best).read_text()))
    return path


def train_seed_task(task: tuple[Any, ...]) -> dict[str, bytes]:
    """One seed of a run where a Ray task runs it: :func:`train_one` into a temporary folder
    of the task's machine; returns that seed folder's files (path relative to it -> bytes), for
    the submitting process to write where a local run writes them."""
    import tempfile

    import torch

    args, hp, raw_hp, argv, seed, baseline = task
    torch.set_num_threads(args.torch_threads)
    with tempfile.TemporaryDirectory(prefix="inspect-env-train-") as tmp:
        here = argparse.Namespace(**{**vars(args), "out": Path(tmp)})
        folder = train_one(here, hp, raw_hp, argv, seed, baseline).parent
        return {
            str(p.relative_to(folder)): p.read_bytes()
            for p in sorted(folder.rglob("*"))
            if p.is_file()
        }


def write_seed_files(folder: Path, files: dict[str, bytes]) -> None:
    """Write what :func:`train_seed_task` returned (paths relative to the seed folder) into
    ``folder``, as a local run leaves them."""
    for rel, data in files.items():
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        (folder / rel).write_bytes(data)


def train_on_ray(args, hp, raw_hp, argv, baseline, address: str) -> tuple[list[Path], list[str]]:
    """Every ``--seed`` as a Ray task (:func:`train_seed_task`, on the cluster ``connect`` has
    joined); each seed's files are written to ``args.out/seed<S>/`` as it finishes. Returns the
    seed folders in ``--seed`` order (those that finished) and a line per seed that failed."""
    from inspect_env.core import ray_backend

    print(f"inspect-env train: {len(args.seed)} seeds as Ray tasks on {address}", flush=True)
    done: dict[int, Path] = {}
    failures: list[str] = []

    def on_result(seed: int, files: dict[str, bytes]) -> None:
        folder = args.out / f"seed{seed}"
        write_seed_files(folder, files)
        path = folder / f"{args.name}.zip"
        print(f"saved {path} and {path.with_suffix('.json')}", flush=True)
        done[seed] = folder

    def on_failure(seed: int, failure: Any) -> None:
        failures.append(f"seed {seed} failed {failure.attempts} times: {failure.error}")

    tasks = [(seed, (args, hp, raw_hp, argv, seed, baseline)) for seed in args.seed]
    # a seed that raised or whose worker or node died is tried once more, then reported
    ray_backend.run_tasks(train_seed_task, tasks, on_result, on_failure, attempts=2)
    return [done[s] for s in args.seed if s in done], failures


def main(argv: list[str] | None = None) -> int:
    """Entry point; 0 on success, 2 on bad input (nothing trained), 1 if a seed failed on
    Ray (the others' files are written)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args, hp = parse_args(argv)
        raw_hp = {**zoo.read_yaml(args.config)[args.env], **zoo.overrides(args.hyperparams)}
        raw_hp.update(n_timesteps=args.timesteps_asked, n_envs=hp.get("n_envs", 1))  # as run
        base = dict(raw_hp)  # a search's trials: this entry with their sampled values merged
        raw_hp.update({k: hp[k] for k in ("n_steps", "batch_size") if k in hp})  # as planned
        study = optimize.open_study(args, base) if args.optimize else None
    except SystemExit as exc:
        return int(exc.code or 0)
    except (InspectEnvError, TypeError, ValueError) as exc:
        print(f"inspect-env train: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    address = None
    if args.ray is not None:
        from inspect_env.core import ray_backend
        from inspect_env.training.train import _cpus

        try:  # before anything is trained or written
            tasks = args.n_trials if args.optimize else len(args.seed)
            address = ray_backend.connect(args.ray, num_cpus=min(tasks, _cpus()))
        except InspectEnvError as exc:
            print(f"inspect-env train: error: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
    import torch

    from inspect_env.training.curves import write_curves

    torch.set_num_threads(args.torch_threads)
    runs = []
    baseline = baseline_eval(args, hp)
    if study is not None:
        try:
            return optimize.run(args, hp, argv, base, baseline, study, address)
        finally:
            if address == "local":
                ray_backend.disconnect()
    if args.ray is not None:
        try:
            runs, failures = train_on_ray(args, hp, raw_hp, argv, baseline, address)
        finally:
            if address == "local":
                ray_backend.disconnect()
        for line in failures:
            print(f"inspect-env train: error: {line}", file=sys.stderr)
        if failures:
            return EXIT_FAILED
    for seed in args.seed if args.ray is None else ():
        path = train_one(args, hp, raw_hp, argv, seed, baseline)
        print(f"saved {path} and {path.with_suffix('.json')}", flush=True)
        runs.append(path.parent)
    title = f"{args.algo.upper()} {args.config.name}"
    png = write_curves(runs, args.out / "curve", title, args.eval_s, baseline)
    print(f"curves: {png} and {png.with_suffix('.csv')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
