"""``inspect-env train --optimize``: a hyperparameter search with Optuna, rl-zoo3's search space.

Usage::

    inspect-env train --config ppo_residual.yml --optimize --n-trials N [--study-name NAME]
        [--storage FILE_OR_URL] [--sampler tpe|random] [--sampler-seed S] [--ray [ADDRESS]]

Each trial samples hyperparameters with rl-zoo3's own sampler for the algorithm
(``rl_zoo3.hyperparams_opt.sample_ppo_params`` / ``sample_sac_params``, the space
``python -m rl_zoo3.train -optimize`` searches: they set only the algorithm's arguments and
``policy_kwargs``, so they fit the ``PolicyIO`` wrapper unchanged). The sampled values replace
the file's (and ``--hyperparams``'); ``policy_kwargs`` keeps the file's keys the sampler does
not set (``log_std_init``). The trial's file, the base file's entry with the sampled values
merged, is written to ``DIR/trial_<N>/<config name>`` and trained by
:func:`inspect_env.training.train_zoo.train_one` for the one ``--seed``, exactly as
``inspect-env train --config DIR/trial_<N>/<config name> --seed S`` would (same eval flags):
``DIR/trial_<N>/seed<S>/`` holds the normal files (``<name>.zip`` and ``.json``, ``best.zip``,
``eval.csv``). A trial's model is thus determined by its file and its seed alone.

The objective (maximised), from the final model's selection evaluation (the last row of
``eval.csv``): ``success_rate - t / (L * (E + 1))``, ``t`` the median convergence time [s]
(``L`` = ``--eval-s`` when some episode never converged), ``E`` = ``--eval-episodes``. The second
term is smaller than one episode's share of the success rate, so a higher success rate always
wins and equal ones are ordered by convergence time, the order ``best.zip`` is chosen by.

The study lives in an Optuna storage: by default a journal file ``DIR/optuna.journal``; a path
is a journal file; ``sqlite:///FILE``, ``postgresql://...`` or ``mysql://...`` an RDB. Only
this process reads and writes it (it asks the storage for a trial's values, trains or sends the
trial, and tells the result), so several processes, on one machine or many, share one study
through a storage they all reach; the same ``--study-name`` and ``--storage`` again continue it
(the search's settings are kept in the study and a different set-up is refused). A trial that
raises, or whose run is interrupted (Ctrl-C, SIGTERM), is marked failed; one left running by a
killed process of this machine is marked failed by the next search of the study.

``--ray [ADDRESS]``: as many trials at a time as the cluster has CPUs, each a Ray task
(:func:`inspect_env.training.train_zoo.train_seed_task`: its files come back and are written
under ``DIR`` here); a new trial is asked for as each one ends. The Ray nodes need no access to
the storage.

At the end: ``DIR/trials.csv`` (every trial of the study), ``DIR/best_trial.json`` and
``DIR/<config stem>_best.yml`` (the best trial's file, ready for ``inspect-env train --config``).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import socket
import sys
import time
from pathlib import Path
from typing import Any

from inspect_env.core.errors import ConfigError
from inspect_env.core.tasks import terminate_as_interrupt
from inspect_env.training import zoo

SAMPLERS = ("tpe", "random")
FLAGS = ("--optimize", "--optimize-hyperparameters", "--n-trials", "--study-name", "--storage",
         "--sampler", "--sampler-seed")  # fmt: skip
RDB_SCHEMES = ("sqlite", "postgresql", "mysql")
JOURNAL = "optuna.journal"  # the default storage, in --out
TPE_STARTUP_TRIALS = 10  # random trials before TPE models the results (rl-zoo3's default)
INSTALL_HINT = "pip install 'inspect-env[rl]' (rl-zoo3 and Optuna >= 4)"
SEARCH_KEYS = ("config", "env", "algo", "seed", "timesteps_asked", "eval_seed", "eval_episodes",
               "eval_s", "eval_perception", "calibration", "max_wall_s")  # fmt: skip


def add_options(p: argparse.ArgumentParser) -> None:
    """The search's flags (rl-zoo3's names) on ``inspect-env train``'s parser."""
    add = p.add_argument
    add(
        "--optimize",
        "--optimize-hyperparameters",
        action="store_true",
        help="search hyperparameters with Optuna (rl-zoo3's sampler for the algorithm): each "
        "trial trains the one --seed into DIR/trial_<N>/; objective: the final selection "
        "success rate, then the median convergence time (docs/rl.md)",
    )
    add("--n-trials", type=int, default=None, help="trials of this search (default 10)")
    add(
        "--study-name",
        default=None,
        help="Optuna study; the same name and --storage again continue it; default: "
        "<config stem>-<env id>",
    )
    add(
        "--storage",
        default=None,
        metavar="FILE_OR_URL",
        help=f"the study's storage: a journal file (default: DIR/{JOURNAL}), or an RDB URL "
        "(sqlite:///FILE, postgresql://..., mysql://...) shared by several searches",
    )
    add(
        "--sampler", choices=SAMPLERS, default=None, help="Optuna sampler; default: tpe (rl-zoo3's)"
    )
    add(
        "--sampler-seed",
        type=int,
        default=None,
        help="seed of the sampler (default: --seed), offset by the trials already in the study",
    )


def check(args: argparse.Namespace) -> None:
    """The search's flags, before anything runs (``ConfigError``, one line)."""
    flags = {"--n-trials": args.n_trials, "--study-name": args.study_name,
             "--storage": args.storage, "--sampler": args.sampler,
             "--sampler-seed": args.sampler_seed}  # fmt: skip
    given = [f for f, v in flags.items() if v is not None]
    if not args.optimize:
        if given:
            raise ConfigError(f"{', '.join(given)}: option(s) of a search: add --optimize")
        return
    import_optuna()
    if args.n_trials is None:
        args.n_trials = 10
    if args.sampler is None:
        args.sampler = "tpe"
    if args.n_trials < 1:
        raise ConfigError(f"--n-trials must be >= 1, got {args.n_trials}")
    if len(args.seed) != 1:
        raise ConfigError(
            f"--optimize trains one seed per trial: give one --seed, got {len(args.seed)}"
        )
    if args.algo not in ("ppo", "sac"):
        raise ConfigError(f"--optimize: no rl-zoo3 sampler for {args.algo!r}")
    storage_kind(args.storage)
    if args.study_name is None:
        args.study_name = f"{args.config.stem}-{args.env}"


def _timelimit_homes() -> list[Any]:
    """The modules that hold gymnasium's ``TimeLimit`` (rl_zoo3's gym_patches replaces it in
    each of them)."""
    import gymnasium
    import gymnasium.envs.registration

    homes = [gymnasium.wrappers, gymnasium.envs.registration]
    for name in ("common", "time_limit"):
        module = getattr(gymnasium.wrappers, name, None)
        if module is not None:
            homes.append(module)
    return homes


def import_rl_zoo3_samplers() -> Any:
    """``rl_zoo3.hyperparams_opt``, with gymnasium as it was. Importing rl_zoo3 replaces
    gymnasium's ``TimeLimit`` for the whole process (``rl_zoo3.gym_patches``: a subclass that adds
    ``info["TimeLimit.truncated"]``), which would change every env made afterwards in this
    process (the batched env's infos no longer matched gym.make's); each module gets back what
    it held before (nothing, where it held no ``TimeLimit``)."""
    homes = _timelimit_homes()
    held = [getattr(h, "TimeLimit", None) for h in homes]
    try:
        from rl_zoo3 import hyperparams_opt
    finally:
        for home, cls in zip(homes, held, strict=True):
            if cls is not None:
                home.TimeLimit = cls
            elif hasattr(home, "TimeLimit"):
                delattr(home, "TimeLimit")
    return hyperparams_opt


def import_optuna() -> Any:
    try:
        import optuna

        import_rl_zoo3_samplers()
    except ImportError as exc:
        raise ConfigError(
            f"--optimize needs {exc.name}, which is not installed: {INSTALL_HINT}"
        ) from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


def storage_kind(spec: str | None) -> str:
    """``journal`` (a file path, or none given) or ``rdb`` (a URL of :data:`RDB_SCHEMES`, with
    or without a ``+driver``); ``ConfigError`` for another scheme."""
    if spec is None or "://" not in spec:
        if spec is not None and not spec.strip():
            raise ConfigError("--storage: empty; give a file path or an RDB URL")
        return "journal"
    scheme = spec.split("://", 1)[0]
    if scheme.split("+", 1)[0].lower() in RDB_SCHEMES:
        return "rdb"
    raise ConfigError(
        f"--storage {spec}: unknown scheme {scheme!r}; give a file path (an Optuna journal "
        f"file) or an RDB URL: {', '.join(s + '://...' for s in RDB_SCHEMES)}"
    )


def open_storage(spec: str | None, out: Path) -> tuple[Any, str]:
    """The Optuna storage of ``--storage`` and a name of it for messages."""
    optuna = import_optuna()
    if storage_kind(spec) == "rdb":
        try:
            return optuna.storages.RDBStorage(spec), spec
        except Exception as exc:  # noqa: BLE001 - a driver missing, a server not answering
            line = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ConfigError(f"--storage {spec}: cannot open: {line}") from None
    from optuna.storages.journal import JournalFileBackend

    path = Path(spec) if spec is not None else out / JOURNAL
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        backend = JournalFileBackend(str(path))
    except OSError as exc:
        raise ConfigError(f"--storage {path}: cannot open: {exc}") from None
    return optuna.storages.JournalStorage(backend), str(path)


def settings(args: argparse.Namespace, base: dict[str, Any]) -> dict[str, Any]:
    """What makes trials comparable: kept in the study, checked when it is continued."""
    s = {k: getattr(args, k) for k in SEARCH_KEYS}
    s.update(config=args.config.name, seed=args.seed[0])
    s.update({f"hyperparams.{k}": v for k, v in base.items() if k != "n_timesteps"})
    return json.loads(json.dumps(s, default=str))


def open_study(args: argparse.Namespace, base: dict[str, Any]) -> tuple[Any, str]:
    """The study (created, or continued), with this process's sampler."""
    optuna = import_optuna()
    storage, where = open_storage(args.storage, args.out)
    study = optuna.create_study(
        study_name=args.study_name, storage=storage, direction="maximize", load_if_exists=True
    )
    mine = settings(args, base)
    theirs = study.user_attrs.get("search")
    if theirs is None:
        study.set_user_attr("search", mine)
    elif theirs != mine:
        diff = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
        raise ConfigError(
            f"study {args.study_name!r} in {where} was made with other settings ({', '.join(diff)}"
            "): continue it with the same flags, or give another --study-name"
        )
    if study.direction != optuna.study.StudyDirection.MAXIMIZE:
        raise ConfigError(f"study {args.study_name!r} in {where} is not one of this search's")
    n_before = len(study.trials)
    seed = (args.seed[0] if args.sampler_seed is None else args.sampler_seed) + n_before
    if args.sampler == "random":
        study.sampler = optuna.samplers.RandomSampler(seed=seed)
    else:
        import warnings

        with warnings.catch_warnings():  # multivariate TPE is "experimental" (rl-zoo3 uses it)
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            study.sampler = optuna.samplers.TPESampler(
                n_startup_trials=TPE_STARTUP_TRIALS, seed=seed, multivariate=True
            )
    return study, where


def owner() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def fail_orphans(study: Any) -> list[int]:
    """Trials left running by a process of this machine that is gone (killed): marked failed.
    Those of other machines, or of live processes, are left alone."""
    from optuna.trial import TrialState

    host = socket.gethostname()
    failed = []
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        who, _, pid = str(t.user_attrs.get("owner", "")).rpartition(":")
        if who != host or not pid.isdigit():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            study.tell(t.number, state=TrialState.FAIL)
            failed.append(t.number)
        except PermissionError:  # alive, another user's
            pass
    return failed


def expression(value: Any) -> str:
    """``value`` as the expression :func:`zoo.parse_expression` reads back: ``dict(k=v)``,
    lists, literals, ``nn.<Name>``."""
    if isinstance(value, dict):
        return "dict(" + ", ".join(f"{k}={expression(v)}" for k, v in value.items()) + ")"
    if isinstance(value, list):
        return "[" + ", ".join(expression(v) for v in value) + "]"
    if isinstance(value, tuple):
        return "(" + "".join(expression(v) + ", " for v in value).rstrip(" ") + ")"
    if isinstance(value, type) and value.__module__.startswith("torch.nn"):
        return f"nn.{value.__name__}"
    return repr(value)


def sample(trial: Any, algo: str, hp: dict[str, Any], n_actions: int) -> dict[str, Any]:
    """rl-zoo3's sampled hyperparameters for ``algo`` (algorithm arguments, ``policy_kwargs``)."""
    opt = import_rl_zoo3_samplers()
    n_envs = int(hp.get("n_envs", 1))
    if algo == "ppo":
        return opt.sample_ppo_params(trial, n_actions, n_envs, {})
    return opt.sample_sac_params(trial, n_actions, n_envs, {"using_her_replay_buffer": False})


def trial_entry(base: dict[str, Any], sampled: dict[str, Any]) -> dict[str, Any]:
    """The base file's entry with the sampled values merged, in the file's form (expressions
    as strings); ``policy_kwargs`` merged key by key."""
    entry, sampled = dict(base), dict(sampled)
    kwargs = entry.get("policy_kwargs") or {}
    if isinstance(kwargs, str):
        kwargs = zoo.parse_expression(kwargs, "policy_kwargs")
    if "policy_kwargs" in sampled or kwargs:
        entry["policy_kwargs"] = {**kwargs, **sampled.pop("policy_kwargs", {})}
    entry.update(sampled)
    for key in ("policy_kwargs", "normalize"):
        if isinstance(entry.get(key), dict):
            entry[key] = expression(entry[key])
    return entry


def dump_entry(env_id: str, entry: dict[str, Any], header: list[str]) -> str:
    import yaml

    body = yaml.safe_dump({env_id: entry}, sort_keys=False, default_flow_style=False)
    return "".join(f"# {line}\n" for line in header) + body


def trial_hyperparams(args: argparse.Namespace, path: Path) -> tuple[dict, dict]:
    """``hp`` and the run config's hyperparameters of the trial file ``path``, as
    ``inspect-env train --config path`` builds them (same flags)."""
    from inspect_env.training.train_zoo import plan_timesteps

    hp = zoo.load_hyperparams(path, args.env, args.algo)
    if args.calibration is not None:
        hp["env_kwargs"] = {**(hp.get("env_kwargs") or {}), "calibration": args.calibration}
    hp["n_timesteps"], _ = plan_timesteps(args.algo, hp, args.timesteps_asked)
    raw = dict(zoo.read_yaml(path)[args.env])
    raw.update({k: hp[k] for k in ("n_steps", "batch_size") if k in hp})
    return hp, raw


def objective(row: dict[str, str], eval_s: float, episodes: int) -> tuple[float, float, float]:
    """``(value, success_rate, median_convergence_s)`` of an ``eval.csv`` row (module doc)."""
    success, tc = float(row["success_rate"]), float(row["median_convergence_s"])
    t = min(tc, eval_s) if math.isfinite(tc) else eval_s
    return success - t / (eval_s * (episodes + 1)), success, tc


class Search:
    """One process's part of a search: asks for trials, prepares, trains or sends them, and
    tells their results."""

    def __init__(self, args, study, base, baseline, argv, n_actions: int) -> None:
        self.args, self.study, self.base, self.baseline = args, study, base, baseline
        self.argv, self.n_actions = argv, n_actions
        self.seed = args.seed[0]
        self.running: dict[int, Any] = {}  # trial number -> optuna Trial, asked, not told
        self.failures: list[str] = []
        self.asked = 0

    def ask(self) -> tuple[int, tuple[Any, ...]]:
        """A new trial: sampled, its file written; returns its number and
        :func:`train_seed_task`'s argument."""
        args = self.args
        trial = self.study.ask()
        self.running[trial.number] = trial
        self.asked += 1
        trial.set_user_attr("owner", owner())
        folder = args.out / f"trial_{trial.number}"
        folder.mkdir(parents=True, exist_ok=True)
        entry = trial_entry(self.base, sample(trial, args.algo, self.base, self.n_actions))
        header = [
            f"trial {trial.number} of study {args.study_name!r} (inspect-env train --optimize), "
            f"from {args.config.name}: rl-zoo3's sampled values merged",
            f"params: {json.dumps(trial.params)}",
        ]
        path = folder / args.config.name
        path.write_text(dump_entry(args.env, entry, header))
        trial.set_user_attr("hyperparams", json.dumps(entry))
        trial.set_user_attr("folder", str(folder.resolve()))
        hp, raw = trial_hyperparams(args, path)
        here = argparse.Namespace(**{**vars(args), "out": folder, "config": path})
        return trial.number, (here, hp, raw, self.argv, self.seed, self.baseline)

    def tell(self, number: int, t0: float) -> None:
        """The trial's result from its ``eval.csv`` (written under ``DIR/trial_<N>/``)."""
        args, trial = self.args, self.running.pop(number)
        seed_dir = args.out / f"trial_{number}" / f"seed{self.seed}"
        rows = list(csv.DictReader((seed_dir / "eval.csv").open()))
        value, success, tc = objective(rows[-1], args.eval_s, args.eval_episodes)
        config = json.loads((seed_dir / f"{args.name}.json").read_text())
        for key, v in (("success_rate", success), ("median_convergence_s", tc),
                       ("timesteps_trained", config.get("timesteps_trained")),
                       ("wall_s", round(time.time() - t0, 1))):  # fmt: skip
            trial.set_user_attr(key, v if not isinstance(v, float) or math.isfinite(v) else None)
        self.study.tell(trial, value)
        tc_s = f"{tc:.2f} s" if math.isfinite(tc) else "never"
        print(
            f"trial {number}: objective {value:.4f} (success {success:.2f}, median convergence "
            f"{tc_s}), {seed_dir}",
            flush=True,
        )

    def fail(self, number: int, why: str) -> None:
        from optuna.trial import TrialState

        trial = self.running.pop(number, None)
        if trial is None:
            return
        trial.set_user_attr("error", why[:500])
        self.study.tell(trial, state=TrialState.FAIL)
        self.failures.append(f"trial {number} failed: {why}")

    def fail_running(self, why: str) -> list[int]:
        numbers = sorted(self.running)
        for number in numbers:
            self.fail(number, why)
        return numbers

    def run_local(self) -> None:
        from inspect_env.training.train_zoo import train_one

        for _ in range(self.args.n_trials):
            t0 = time.time()
            number, (here, hp, raw, argv, seed, baseline) = self.ask()
            try:
                train_one(here, hp, raw, argv, seed, baseline)
            except Exception as exc:  # noqa: BLE001 - a trial's values can break training
                self.fail(number, f"{type(exc).__name__}: {exc}")
                print(f"inspect-env train: error: {self.failures[-1]}", file=sys.stderr)
                continue
            self.tell(number, t0)

    def run_ray(self, address: str) -> None:
        from inspect_env.core import ray_backend
        from inspect_env.training.train_zoo import train_seed_task, write_seed_files

        width = min(self.args.n_trials, ray_backend.cluster_cpus())
        print(
            f"inspect-env train: {self.args.n_trials} trials as Ray tasks on {address}, "
            f"{width} at a time",
            flush=True,
        )
        started: dict[int, float] = {}

        def new(k: int) -> list[tuple[int, tuple[Any, ...]]]:
            out = []
            while len(out) < k and self.asked < self.args.n_trials:
                number, task = self.ask()
                started[number] = time.time()
                out.append((number, task))
            return out

        def on_result(number: int, files: dict[str, bytes]) -> None:
            write_seed_files(self.args.out / f"trial_{number}" / f"seed{self.seed}", files)
            self.tell(number, started[number])

        def on_failure(number: int, failure: Any) -> None:
            self.fail(number, f"{failure.attempts} attempts: {failure.error}")
            print(f"inspect-env train: error: {self.failures[-1]}", file=sys.stderr)

        ray_backend.run_tasks(
            train_seed_task, new(width), on_result, on_failure, attempts=2, more=lambda: new(1)
        )


def summary(study: Any, args: argparse.Namespace, where: str) -> Path | None:
    """``trials.csv`` of the whole study, and the best trial's ``best_trial.json`` and
    ``<config stem>_best.yml`` in ``DIR`` (printed); the yml's path, None without a complete
    trial."""
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    names = sorted({k for t in trials for k in t.params})
    attrs = ("success_rate", "median_convergence_s", "timesteps_trained", "wall_s", "folder")
    args.out.mkdir(parents=True, exist_ok=True)
    with (args.out / "trials.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["number", "state", "value", *attrs, *(f"params_{n}" for n in names)])
        for t in trials:
            w.writerow([t.number, t.state.name, "" if t.value is None else f"{t.value:.6g}",
                        *(t.user_attrs.get(a, "") for a in attrs),
                        *(t.params.get(n, "") for n in names)])  # fmt: skip
    done = [t for t in trials if t.state == TrialState.COMPLETE]
    counts = {s.name.lower(): sum(t.state == s for t in trials) for s in TrialState}
    print(
        f"study {args.study_name!r} in {where}: {len(trials)} trials ("
        + ", ".join(f"{n} {s}" for s, n in counts.items() if n)
        + f"); {args.out / 'trials.csv'}"
    )
    if not done:
        return None
    best = study.best_trial
    entry = json.loads(best.user_attrs["hyperparams"])
    tc = best.user_attrs.get("median_convergence_s")
    tc_s = "never" if tc is None else f"{tc:.2f} s"
    record = {
        "study": args.study_name, "storage": where, "trial": best.number, "value": best.value,
        "success_rate": best.user_attrs.get("success_rate"), "median_convergence_s": tc,
        "params": best.params, "hyperparams": entry, "folder": best.user_attrs.get("folder"),
        "complete_trials": len(done),
    }  # fmt: skip
    (args.out / "best_trial.json").write_text(json.dumps(record, indent=2) + "\n")
    path = args.out / f"{args.config.stem}_best.yml"
    header = [
        f"best of {len(done)} complete trials of study {args.study_name!r} ({where}): trial "
        f"{best.number}, objective {best.value:.4f} (selection success "
        f"{best.user_attrs.get('success_rate')}, median convergence {tc_s})",
        f"from {args.config.name}, rl-zoo3's sampled values merged; "
        f"train it: inspect-env train --config {path}",
        f"params: {json.dumps(best.params)}",
    ]
    path.write_text(dump_entry(args.env, entry, header))
    print(f"best: trial {best.number}, objective {best.value:.4f}, params {best.params}")
    print(f"hyperparameters: {path} (and {args.out / 'best_trial.json'})")
    return path


def run(args, hp, argv, base, baseline, opened: tuple[Any, str], address: str | None) -> int:
    """The search (after ``parse_args`` and :func:`open_study`; Ray connected when
    ``address``); the exit status: 0, 1 if a trial failed, 130 if interrupted."""
    from inspect_env.training.train_zoo import io_config

    study, where = opened
    if orphans := fail_orphans(study):
        print(f"inspect-env train: trials {orphans} of a killed run marked failed")
    print(
        f"inspect-env train: study {args.study_name!r} in {where}, {len(study.trials)} trials "
        f"so far; {args.n_trials} more ({args.sampler} sampler)",
        flush=True,
    )
    search = Search(args, study, base, baseline, argv, io_config(hp).action_size)
    undo = terminate_as_interrupt()  # SIGTERM as Ctrl-C: the running trials marked failed
    try:
        if address is None:
            search.run_local()
        else:
            search.run_ray(address)
    except KeyboardInterrupt:
        numbers = search.fail_running("interrupted")
        print(
            f"inspect-env train: interrupted; trials {numbers} marked failed; the same "
            "--study-name and --storage continue the study",
            file=sys.stderr,
        )
        summary(study, args, where)
        return 130
    except BaseException:
        search.fail_running("the search stopped")
        raise
    finally:
        undo()
    summary(study, args, where)
    for line in search.failures:
        print(f"inspect-env train: error: {line}", file=sys.stderr)
    return 1 if search.failures else 0
