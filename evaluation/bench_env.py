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
from typing import Any

import numpy as np

from inspect_env.core.cli_help import HelpFormatter

ANCHOR_SHAPE = (424, 240)  # (width, height) of the anchor's depth render
ANCHOR_ROW = "Pusher-v5 + 424x240 depth (anchor)"


def bench_anchor(steps: int, seed: int = 0) -> dict[str, float]:
    """Pusher-v5 with a (240, 424) depth render after every step."""
    import gymnasium as gym

    from inspect_env.core.extras import require

    require("bench", "inspect-env bench env's Pusher-v5 anchor")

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
    include_depth: bool,
    steps: int,
    seed: int = 0,
    perception_model: str = "pipeline",
    **options: Any,
) -> dict[str, float]:
    from inspect_env.controllers.policy import AdmittancePolicy
    from inspect_env.envs.env import InspectSurfaceEnv

    env = InspectSurfaceEnv(
        preset="randomised",
        include_depth=include_depth,
        perception_model=perception_model,
        **options,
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
    num_envs: int,
    steps: int,
    seed: int = 0,
    perception_model: str = "surrogate",
    workers: int = 1,
    **options: Any,
) -> dict[str, float]:
    """``steps`` calls of the batched Lite env; episodes of 150 steps (autoreset). With
    ``workers`` > 1 the batch is spread over that many processes
    (:mod:`inspect_env.envs.vector_procs`): then the CPU time counted is this process's only,
    so steps/cpu-s is not a per-core figure there (use wall time)."""
    import gymnasium as gym

    import inspect_env  # noqa: F401  (registers the ids)
    from inspect_env.controllers.policy import AdmittancePolicy

    envs = gym.make_vec(
        "InspectSurfaceLite-v1",
        num_envs=num_envs,
        vectorization_mode="vector_entry_point",
        max_episode_steps=150,
        perception_model=perception_model,
        workers=workers,
        **options,
    )
    ctrl_dt_s = float(envs.unwrapped.env_attr("cfg", [0])[0].ctrl_dt_s)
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
    if workers > 1:  # the workers' CPU time is not this process's: no per-core figure
        out["steps_per_cpu_s"] = float("nan")
    return out


def _batched_job(job: tuple[int, int, int, str, dict[str, Any]]) -> dict[str, float]:
    num_envs, steps, seed, perception, options = job
    return bench_batched(num_envs, steps, seed, perception, **options)


def bench_batched_procs(
    num_envs: int, steps: int, procs: int, perception_model: str, **options: Any
) -> dict[str, float]:
    """``procs`` processes of :func:`bench_batched` at once; steps/s and RTF summed."""
    if procs == 1:
        return bench_batched(num_envs, steps, 0, perception_model, **options)
    jobs = [(num_envs, steps, 1000 * p, perception_model, options) for p in range(procs)]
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


ANALYTIC = {"raycast_method": "analytic"}

# Issue 24's targets, per row name prefix: (figure, threshold, text). Figures: "rtf_core"
# (real-time factor from CPU time: one core's), "core" (steps per CPU second), "x_anchor_cpu".
TARGETS: dict[str, list[tuple[str, float, str]]] = {
    "InspectSurface-v1 (image)": [
        ("rtf_core", 5.0, "RTF >= 5"),
        ("x_anchor_cpu", 6.0, ">= 6x anchor"),
    ],
    "InspectSurface-v1, ray-cast depth obs": [("rtf_core", 15.0, "RTF >= 15")],
    "InspectSurfaceLite-v1": [("rtf_core", 15.0, "RTF >= 15")],
}  # the batched rows' targets: _targets


def _targets(name: str) -> list[tuple[str, float, str]]:
    if "batched" in name and "workers" not in name:
        if "surrogate" in name:
            return [("core", 5000.0, ">= 5,000 steps/s/core")]
        return [("core", 1000.0, ">= 1,000 steps/s/core")]
    if "workers" in name and "surrogate" in name:
        return [("x_single", 1.8, ">= 1.8x one process (wall)")]
    for prefix, targets in TARGETS.items():
        if name.startswith(prefix) and "surrogate" not in name:
            return targets
    return []


def _rows(args: argparse.Namespace) -> list[tuple[str, Callable[[], dict[str, float]]]]:
    n, steps, procs, calls = args.num_envs, args.steps, args.procs, args.batched_calls
    tag = f"batched x{n}" + (f" x{procs} procs" if procs > 1 else "")
    w = args.workers
    rows: list[tuple[str, Callable[[], dict[str, float]]]] = [
        (ANCHOR_ROW, lambda: bench_anchor(args.anchor_steps)),
        ("InspectSurface-v1 (image)", lambda: bench_variant(True, steps)),
        (
            "InspectSurface-v1, ray-cast depth obs, analytic",
            lambda: bench_variant(
                True, steps, 0, "pipeline", depth_obs_source="raycast", **ANALYTIC
            ),
        ),
        ("InspectSurfaceLite-v1", lambda: bench_variant(False, steps)),
        (
            "InspectSurfaceLite-v1, analytic rays",
            lambda: bench_variant(False, steps, 0, "pipeline", **ANALYTIC),
        ),
        ("Lite, surrogate perception", lambda: bench_variant(False, steps, 0, "surrogate")),
        (
            f"Lite {tag}, pipeline",
            lambda: bench_batched_procs(n, calls, procs, "pipeline"),
        ),
        (
            f"Lite {tag}, pipeline, analytic rays",
            lambda: bench_batched_procs(n, calls, procs, "pipeline", **ANALYTIC),
        ),
        (
            f"Lite {tag}, surrogate",
            lambda: bench_batched_procs(n, calls, procs, "surrogate"),
        ),
    ]
    if w > 1:
        rows.append(
            (
                f"Lite batched x{n * w} in {w} workers, surrogate",
                lambda: bench_batched(n * w, calls, 0, "surrogate", workers=w),
            )
        )
    if getattr(args, "per_env_finish", False):  # the batched env's old path, same run
        for label, perception, extra in (
            ("pipeline", "pipeline", {}),
            ("pipeline, analytic rays", "pipeline", ANALYTIC),
            ("surrogate", "surrogate", {}),
        ):
            rows.append(
                (
                    f"Lite {tag}, {label}, per-env finish",
                    lambda p=perception, e=extra: bench_batched_procs(
                        n, calls, procs, p, batched_finish=False, **e
                    ),
                )
            )
    return rows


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
        "--workers",
        type=int,
        default=1,
        metavar="W",
        help="also run one batched env of num-envs x W scenes spread over W processes "
        "(inspect_env.envs.vector_procs); its ratio to the one-process surrogate row is the "
        "2-core scaling target",
    )
    parser.add_argument(
        "--repeat", type=int, default=1, metavar="N", help="interleaved rounds (medians)"
    )
    parser.add_argument(
        "--per-env-finish",
        action="store_true",
        help="also run the batched rows with batched_finish=False (each env's finish_step: "
        "the path before the batch finished the step over all envs), for a before/after "
        "in one run",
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
        f"{'variant':<46}{'steps/s':>9}{'RTF':>7}{'x anchor':>9}{'median ms':>10}"
        f"{'steps/cpu-s':>12}{'RTF/core':>9}{'x anchor':>9}  target"
    )
    medians = {
        name: {key: float(np.median([r[key] for r in runs])) for key in runs[0]}
        for name, runs in results.items()
    }
    single = next(
        (
            m
            for k, m in medians.items()
            if "batched" in k
            and "surrogate" in k
            and not any(tag in k for tag in ("procs", "workers", "per-env"))
        ),
        None,
    )
    for name, m in medians.items():
        m["core"] = m["steps_per_cpu_s"]
        m["rtf_core"] = m["steps_per_cpu_s"] * m["real_time_factor"] / m["steps_per_s"]
        if single is not None and "workers" in name:
            m["x_single"] = m["steps_per_s"] / single["steps_per_s"]
        verdicts = [
            f"{text}: {'met' if m[key] >= bar else 'NOT met'}"
            + (f" ({m[key]:.2f}x)" if key == "x_single" else "")
            for key, bar, text in _targets(name)
        ]
        print(
            f"{name:<46}{m['steps_per_s']:>9.1f}{m['real_time_factor']:>7.2f}"
            f"{m['x_anchor']:>9.2f}{m['median_ms']:>10.2f}"
            f"{m['steps_per_cpu_s']:>12.1f}{m['rtf_core']:>9.2f}{m['x_anchor_cpu']:>9.2f}"
            f"  {'; '.join(verdicts)}"
        )
    print("per core: steps/cpu-s and RTF/core count this process's CPU time (one core's work);")
    print("whole machine: steps/s (wall), summed over processes with --procs; the workers row")
    print("has no per-core figure (its CPU time is in the workers). Batched rows: median ms")
    print("is per env step (call time / num_envs). Targets are issue 24's.")
    return 0
