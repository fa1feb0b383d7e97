"""Why the direct PPO tracks scans best: its actions against the curvature controller's.

Runs each policy on the same ``scan`` episodes (held-out seeds, d405, pipeline perception,
image-free, 20 s) and prints, per policy, what its twist is made of and what it does to the
scan (docs/scanning.md, "Why the direct policy tracks best"):

- tracking error (the harness's while-tracking mean) and success;
- the surface point's travel: the true optical-axis hit on the surface, path length over the
  episode, against the operator's commanded travel (the integral of ``|u_xy|``);
- the twist's parts, camera frame: ``|w_xy|`` (tilt rate about the camera's x/y), the lateral
  translation of the pivot ``v_P = v + w x p`` (``p = (0, 0, s)``, the observed standoff; a pure
  tilt about the surface point has ``v_P = 0``), and the operator's ``|u_xy|``;
- the effective tilt gain ``|w_xy| / |e|`` [1/s] (``e`` the observed error, rad) while the
  error is above 3 deg (initial convergence) and the time to the 1 deg band;
- how fast the policy reacts to the operator: the lag [s] that maximises the correlation
  between the operator's command and the pivot's lateral velocity.

    MUJOCO_GL=egl OMP_NUM_THREADS=1 nice -n 19 .venv/bin/python scripts/scan_why_direct.py \
        --seed 40000 --episodes 8

Prints plain-text tables; writes nothing.
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from inspect_env.controllers.admittance import scenario_controller
from inspect_env.core.constants import ACTION_ANGULAR_SCALE_RADPS, ACTION_LINEAR_SCALE_MPS
from inspect_env.core.frames import rotvec_to_matrix
from inspect_env.envs.env import InspectSurfaceEnv
from inspect_env.envs.metrics import convergence_time_s, tracking_error_deg
from inspect_env.scene.scenarios import get_scenario
from inspect_env.training.policies import resolve_policy

SCALE = np.array([ACTION_LINEAR_SCALE_MPS] * 3 + [ACTION_ANGULAR_SCALE_RADPS] * 3)
DEFAULT_POLICIES = (
    "admittance-curvature",
    "models/policies/direct_ppo.zip",
    "models/policies/residual_ppo.zip",
)


def run_episode(policy, env, seed: int, n_steps: int) -> dict[str, np.ndarray]:
    obs, info = env.reset(seed=seed)
    policy.reset()
    rows = []
    for _ in range(n_steps):
        a = np.asarray(policy.act(obs), dtype=float).reshape(6)
        tw = a * SCALE  # the commanded camera twist (v, w), cam frame
        e = np.asarray(obs["error_cam"], dtype=float)[:2]
        valid = float(obs["perception_valid"][0]) > 0.5
        p = np.asarray(obs["pivot_cam"], dtype=float)
        s = float(p[2]) if valid and p[2] > 0 else env.cfg.standoff_m
        v_p = tw[:3] + np.cross(tw[3:], [0.0, 0.0, s])
        u = np.asarray(obs["operator_cmd"], dtype=float)
        pose = np.asarray(info["T_base_cam_true"], dtype=float)
        R = rotvec_to_matrix(pose[3:6])
        hit = pose[:3] + float(info["standoff_m"]) * R[:, 2]
        hit = hit if info["in_view"] else np.full(3, np.nan)
        rows.append([info["t_s"], info["error_deg"], *tw, *e, float(valid), *v_p, *u[:3], *hit])
        obs, _, terminated, _, info = env.step(a.astype(np.float32))
        if terminated:
            break
    A = np.asarray(rows, dtype=float)
    return {
        "t": A[:, 0], "err": A[:, 1], "tw": A[:, 2:8], "e": A[:, 8:10], "valid": A[:, 10] > 0.5,
        "v_p": A[:, 11:14], "u": A[:, 14:17], "hit": A[:, 17:20], "terminated": terminated,
    }  # fmt: skip


def lag_s(u_xy: np.ndarray, v_xy: np.ndarray, dt: float, max_lag: int = 30) -> float:
    """Lag [s] of ``v`` behind ``u`` maximising the summed correlation of both components."""
    best, best_k = -math.inf, 0
    for k in range(max_lag + 1):
        a, b = u_xy[: len(u_xy) - k], v_xy[k:]
        c = float(np.sum(a * b))
        if c > best:
            best, best_k = c, k
    return best_k * dt if best > 0 else math.nan


def summarise(tr: dict[str, np.ndarray], dt: float) -> dict[str, float]:
    t, err = tr["t"], tr["err"]
    hit = tr["hit"]
    step = np.linalg.norm(np.diff(hit, axis=0), axis=1)
    u_xy = tr["u"][:, :2]
    w_xy = np.linalg.norm(tr["tw"][:, 3:5], axis=1)
    e = np.linalg.norm(tr["e"], axis=1)
    coarse = tr["valid"] & (np.degrees(e) > 3.0)
    k0 = int(np.argmax(err <= 1.0)) if np.any(err <= 1.0) else len(err) // 2
    track = slice(k0, None)
    vp_xy = tr["v_p"][:, :2]
    return {
        "track_err": tracking_error_deg(t, err),
        "final_err": float(np.nanmean(err[-10:])),
        "success": float(not tr["terminated"] and np.nanmean(err[-10:]) <= 1.0),
        "surf_travel_mm": 1e3 * float(np.nansum(step)),
        "op_travel_mm": 1e3 * float(np.sum(np.linalg.norm(u_xy, axis=1)) * dt),
        "u_xy": 1e3 * float(np.mean(np.linalg.norm(u_xy[track], axis=1))),
        "vp_xy": 1e3 * float(np.mean(np.linalg.norm(vp_xy[track], axis=1))),
        "w_track": math.degrees(float(np.mean(w_xy[track]))),
        "w_conv": math.degrees(float(np.mean(w_xy[coarse]))) if coarse.any() else math.nan,
        "gain_conv": float(np.median(w_xy[coarse] / e[coarse])) if coarse.any() else math.nan,
        "t_conv": convergence_time_s(t, err),
        "lag": lag_s(u_xy[track], vp_xy[track], dt),
    }


COLS = (
    ("success", "succ", "{:.0f}"), ("track_err", "track err[deg]", "{:.2f}"),
    ("final_err", "final[deg]", "{:.2f}"), ("surf_travel_mm", "surf travel[mm]", "{:.0f}"),
    ("op_travel_mm", "op cmd travel[mm]", "{:.0f}"), ("u_xy", "|u_xy|[mm/s]", "{:.1f}"),
    ("vp_xy", "|v_P,xy|[mm/s]", "{:.1f}"), ("w_track", "|w_xy| track[deg/s]", "{:.2f}"),
    ("w_conv", "|w_xy| >3deg[deg/s]", "{:.1f}"), ("gain_conv", "gain >3deg[1/s]", "{:.2f}"),
    ("t_conv", "t to 1deg[s]", "{:.2f}"), ("lag", "lag v_P|u[s]", "{:.2f}"),
)  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=40000)
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--scenario", default="scan")
    ap.add_argument("--policy", nargs="+", default=list(DEFAULT_POLICIES))
    args = ap.parse_args(argv)
    sc = get_scenario(args.scenario)
    env = InspectSurfaceEnv(**sc.env_kwargs("d405", include_depth=False))
    dt = env.cfg.ctrl_dt_s
    n_steps = sc.n_steps(dt)
    per: dict[str, list[tuple[str, dict[str, float]]]] = {}
    for name in args.policy:
        make = resolve_policy(name).make
        for i in range(args.episodes):
            seed = args.seed + i
            tr = run_episode(make(scenario_controller(sc), dt), env, seed, n_steps)
            per.setdefault(name, []).append((env.episode.surface.kind, summarise(tr, dt)))
    head = "| policy | seed | kind | " + " | ".join(c[1] for c in COLS) + " |"
    print(head)
    print("|" + "---|" * (3 + len(COLS)))
    for name, rows in per.items():
        short = name.rsplit("/", 1)[-1]
        for i, (kind, m) in enumerate(rows):
            cells = " | ".join(f.format(m[k]) for k, _, f in COLS)
            print(f"| {short} | {args.seed + i} | {kind} | {cells} |")
    print("\nmean over the episodes")
    print("| policy | " + " | ".join(c[1] for c in COLS) + " |")
    print("|" + "---|" * (1 + len(COLS)))
    for name, rows in per.items():
        cells = " | ".join(f.format(float(np.nanmean([m[k] for _, m in rows]))) for k, _, f in COLS)
        print(f"| {name.rsplit('/', 1)[-1]} | {cells} |")
    env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
