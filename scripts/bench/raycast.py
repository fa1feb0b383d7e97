"""The ROI ray cast, mj_multiRay against the analytic caster, per surface kind: median time of
one ROI capture (1296 rays to planar depth; interleaved, the same states) and the largest
depth difference.

    python scripts/bench/raycast.py [--seeds 6] [--repeat 30]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from inspect_env.envs.env import InspectSurfaceEnv
from inspect_env.scene.surfaces import SURFACE_KINDS, height_field
from inspect_env.sensing.raycast import RoiRaycaster


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seeds", type=int, default=6)
    p.add_argument("--repeat", type=int, default=30)
    args = p.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f}")
    print(
        f"{'kind':<12}{'mj_multiRay ms':>15}{'analytic ms':>13}{'speed-up':>10}{'max |dz| m':>14}"
    )
    for kind in SURFACE_KINDS:
        env = InspectSurfaceEnv(include_depth=False, surface_kinds=(kind,))
        rc = env.sensor._raycaster
        analytic = RoiRaycaster(env.model, env.intrinsics, env.perception_cfg, method="analytic")
        site = env.sim.idx.site_camera
        t_mj, t_an, worst = [], [], 0.0
        for seed in range(args.seeds):
            env.reset(seed=seed)
            analytic.set_height_field(height_field(env.episode.surface))
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                z_mj = rc.capture(env.data, site)
                t1 = time.perf_counter()
                z_an = analytic.capture(env.data, site)
                t2 = time.perf_counter()
                t_mj.append(t1 - t0)
                t_an.append(t2 - t1)
            hit = (z_mj > 0) & (z_an > 0)
            if hit.any():
                worst = max(worst, float(np.abs(z_mj[hit] - z_an[hit]).max()))
        m, a = 1e3 * np.median(t_mj), 1e3 * np.median(t_an)
        print(f"{kind:<12}{m:>15.3f}{a:>13.3f}{m / a:>9.1f}x{worst:>14.1e}")
        env.close()


if __name__ == "__main__":
    main()
