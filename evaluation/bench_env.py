"""``inspect-env bench env``: steps per second and real-time factor of the env variants.

Rows: the anchor, Gymnasium's ``Pusher-v5`` rendering a 424x240 ``depth_array`` every step
(random actions; the image size of our D405 frame), then the image variant, the image-free one
(``Lite``) and ``Lite`` with the perception surrogate (``perception_model="surrogate"``), then
the batched env (:mod:`inspect_env.envs.vector`, ``--num-envs`` scenes a call, in ``--procs``
processes) with each perception. Our rows run the reference controller on the randomised
preset (a new seeded scene every 150 steps, or at an episode's end); only ``step`` is timed.
The batched rows run ``--batched-calls`` calls of ``--num-envs`` scenes (episodes of 150
steps, autoreset). Real-time factor = simulated seconds / wall seconds; ``x anchor`` =
steps/s over the anchor's steps/s in the same round (nan where ``--only`` leaves the
anchor out); ``steps/cpu-s`` counts the process's CPU
time instead of wall time (see ``_Clock``). With ``--repeat R`` the rows run R
rounds, interleaved, and each figure is the median over the rounds. One process per row
(``--procs`` for the batched rows).
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import time
from collections.abc import Callable

import numpy as np

from inspect_env.core.cli_help import HelpFormatter

ANCHOR_SHAPE = (424, 240)  # (width, height) of the anchor's depth render
ANCHOR_ROW = "Pusher-v5 + 424x240 depth (anchor)"


def bench_anchor(steps: int, seed: int = 0) -> dict[str, float]:
    """Pusher-v5 with a (240, 424) depth render after every step."""
    import gymnasium as gym

    width, height = ANCHOR_SHAPE
    env = gym.make("Pusher-v5", render_mode="depth_array", width=width, height=height)
    env.action_space.seed(seed)
    env.reset(seed=seed)
    env.render()  # the GL context is made on the first render: not timed
    clock = _Clock()
    for _ in range(steps):
        action = env.action_space.sample()
        clock.start()
        _, _, terminated, truncated, _ = env.step(action)
        env.render()
        clock.stop()
        if terminated or truncated:
            env.reset()
    dt = float(env.unwrapped.dt)
    env.close()
    return _summary(clock, steps, steps * dt)


def bench_variant(
    include_depth: bool, steps: int, seed: int = 0, perception_model: str = "pipeline"
) -> dict[str, float]:
    from inspect_env.controllers.policy import AdmittancePolicy
    from inspect_env.envs.env import InspectSurfaceEnv

    env = InspectSurfaceEnv(
        preset="randomised", include_depth=include_depth, perception_model=perception_model
    )
    policy = AdmittancePolicy(ctrl_dt_s=env.cfg.ctrl_dt_s)
    clock = _Clock()
    sim_s = 0.0
    obs, _ = env.reset(seed=seed)
    for k in range(steps):
        if k and k % 150 == 0:
            obs, _ = env.reset(seed=seed + k)
            policy.reset()
        action = policy.act(obs)
        clock.start()
        t_sim0 = env.sim.time_s
        obs, _, terminated, _, _ = env.step(action)
        clock.stop()
        sim_s += env.sim.time_s - t_sim0
        if terminated:
            obs, _ = env.reset(seed=seed + 10_000 + k)
            policy.reset()
    env.close()
    return _summary(clock, steps, sim_s)


def bench_batched(
    num_envs: int, steps: int, seed: int = 0, perception_model: str = "surrogate"
) -> dict[str, float]:
    """``steps`` calls of the batched Lite env; episodes of 150 steps (autoreset)."""
    import gymnasium as gym

    import inspect_env  # noqa: F401  (registers the ids)
    from inspect_env.controllers.policy import AdmittancePolicy

    envs = gym.make_vec(
        "InspectSurfaceLite-v1",
        num_envs=num_envs,
        vectorization_mode="vector_entry_point",
        max_episode_steps=150,
        perception_model=perception_model,
    )
    ctrl_dt_s = envs.unwrapped.envs[0].cfg.ctrl_dt_s
    policies = [AdmittancePolicy(ctrl_dt_s=ctrl_dt_s) for _ in range(num_envs)]
    obs, _ = envs.reset(seed=seed)
    ended = np.zeros(num_envs, dtype=bool)
    clock = _Clock()
    stepped = 0
    for _ in range(steps):
        actions = np.stack(
            [p.act({k: v[i] for k, v in obs.items()}) for i, p in enumerate(policies)]
        )
        clock.start()
        obs, _, terminated, truncated, _ = envs.step(actions)
        clock.stop()
        stepped += int(np.count_nonzero(~ended))  # an ended env is reset, not stepped
        for i in np.flatnonzero(ended).tolist():
            policies[i].reset()
        ended = terminated | truncated
    envs.close()
    out = _summary(clock, stepped, stepped * ctrl_dt_s)
    out["median_ms"] /= num_envs  # per env step
    out["p90_ms"] /= num_envs
    return out


def _batched_job(job: tuple[int, int, int, str]) -> dict[str, float]:
    num_envs, steps, seed, perception = job
    return bench_batched(num_envs, steps, seed, perception)


def bench_batched_procs(
    num_envs: int, steps: int, procs: int, perception_model: str
) -> dict[str, float]:
    """``procs`` processes of :func:`bench_batched` at once; steps/s and RTF summed."""
    if procs == 1:
        return bench_batched(num_envs, steps, 0, perception_model)
    jobs = [(num_envs, steps, 1000 * p, perception_model) for p in range(procs)]
    with multiprocessing.get_context("spawn").Pool(procs) as pool:
        parts = pool.map(_batched_job, jobs)
    summed = ("steps_per_s", "steps_per_cpu_s", "real_time_factor")
    total = {key: float(sum(p[key] for p in parts)) for key in summed}
    for key in ("median_ms", "p90_ms"):
        total[key] = float(np.median([p[key] for p in parts]))
    return total


class _Clock:
    """Wall time of each timed region, and the process's CPU time summed over them (all its
    threads: llvmpipe's and BLAS's count). On a shared machine steps per CPU second is the
    steadier figure: roughly what one idle core would give."""

    def __init__(self) -> None:
        self.wall: list[float] = []
        self.cpu_s = 0.0

    def start(self) -> None:
        self._t0 = (time.perf_counter(), time.process_time())

    def stop(self) -> None:
        wall0, cpu0 = self._t0
        self.wall.append(time.perf_counter() - wall0)
        self.cpu_s += time.process_time() - cpu0


def _summary(clock: _Clock, steps: int, sim_s: float) -> dict[str, float]:
    per_step = clock.wall
    wall = float(np.sum(per_step))
    return {
        "steps_per_s": steps / wall,
        "steps_per_cpu_s": steps / max(clock.cpu_s, 1e-9),
        "real_time_factor": sim_s / wall,
        "median_ms": 1e3 * float(np.median(per_step)),
        "p90_ms": 1e3 * float(np.percentile(per_step, 90)),
    }


def _rows(args: argparse.Namespace) -> list[tuple[str, Callable[[], dict[str, float]]]]:
    n, steps, procs, calls = args.num_envs, args.steps, args.procs, args.batched_calls
    tag = f"batched x{n}" + (f" x{procs} procs" if procs > 1 else "")
    return [
        (ANCHOR_ROW, lambda: bench_anchor(args.anchor_steps)),
        ("InspectSurface-v1 (image)", lambda: bench_variant(True, steps)),
        ("InspectSurfaceLite-v1", lambda: bench_variant(False, steps)),
        ("Lite, surrogate perception", lambda: bench_variant(False, steps, 0, "surrogate")),
        (
            f"Lite {tag}, pipeline",
            lambda: bench_batched_procs(n, calls, procs, "pipeline"),
        ),
        (
            f"Lite {tag}, surrogate",
            lambda: bench_batched_procs(n, calls, procs, "surrogate"),
        ),
    ]


def select_rows(
    rows: list[tuple[str, Callable[[], dict[str, float]]]], only: list[str] | None
) -> list[tuple[str, Callable[[], dict[str, float]]]]:
    """The rows whose name contains any of ``only`` (case-insensitive; None or empty: all).

    The anchor is a row like the others: ``--only Lite`` does not run Pusher-v5 (its ``x
    anchor`` columns are then nan); ``--only Lite anchor`` does.
    """
    if not only:
        return rows
    return [row for row in rows if any(s.lower() in row[0].lower() for s in only)]


def _load() -> str:
    return f"{os.getloadavg()[0]:.2f}" if hasattr(os, "getloadavg") else "n/a"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="inspect-env bench env",
        description="Steps per second and real-time factor of the env variants (image, Lite, "
        "Lite with the perception surrogate, batched), the reference controller on randomised "
        "scenes, beside Gymnasium's Pusher-v5 rendering a 424x240 depth image as the anchor.",
        formatter_class=HelpFormatter,
    )
    parser.add_argument(
        "--steps",
        type=int,
        default=600,
        metavar="N",
        help="env steps per row and round (default 600)",
    )
    parser.add_argument(
        "--anchor-steps", type=int, default=60, metavar="N", help="Pusher-v5 steps a round"
    )
    parser.add_argument(
        "--num-envs", type=int, default=16, metavar="N", help="scenes of the batched env"
    )
    parser.add_argument(
        "--procs", type=int, default=1, metavar="N", help="processes of the batched rows"
    )
    parser.add_argument(
        "--batched-calls", type=int, default=160, metavar="N", help="batched steps a round"
    )
    parser.add_argument(
        "--repeat", type=int, default=1, metavar="N", help="interleaved rounds (medians)"
    )
    parser.add_argument(
        "--only",
        nargs="*",
        metavar="NAME",
        help="rows whose name contains any of these (the anchor only if named: 'anchor')",
    )
    args = parser.parse_args(argv)
    rows = select_rows(_rows(args), args.only)
    results: dict[str, list[dict[str, float]]] = {name: [] for name, _ in rows}
    load0 = _load()
    for _ in range(args.repeat):
        anchor = {"steps_per_s": math.nan, "steps_per_cpu_s": math.nan}
        for name, run in rows:
            r = run()
            if name == ANCHOR_ROW:
                anchor = dict(r)
            r["x_anchor"] = r["steps_per_s"] / anchor["steps_per_s"]
            r["x_anchor_cpu"] = r["steps_per_cpu_s"] / anchor["steps_per_cpu_s"]
            results[name].append(r)
    print(f"load average (1 min) {load0} before, {_load()} after; {args.repeat} round(s)")
    print(
        f"{'variant':<36}{'steps/s':>10}{'RTF':>8}{'x anchor':>10}{'median ms':>11}{'p90 ms':>8}"
        f"{'steps/cpu-s':>13}{'x anchor':>10}"
    )
    for name, runs in results.items():
        m = {key: float(np.median([r[key] for r in runs])) for key in runs[0]}
        print(
            f"{name:<36}{m['steps_per_s']:>10.1f}{m['real_time_factor']:>8.2f}"
            f"{m['x_anchor']:>10.2f}{m['median_ms']:>11.2f}{m['p90_ms']:>8.2f}"
            f"{m['steps_per_cpu_s']:>13.1f}{m['x_anchor_cpu']:>10.2f}"
        )
    print("batched rows: median / p90 ms are per env step (call time / num_envs); with --procs")
    print("the steps/s columns are the processes' sum")
    return 0
