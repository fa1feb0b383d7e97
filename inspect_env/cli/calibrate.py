"""``inspect-env calibrate servo|depth``: fit the sim to a real (or twin) run.

    inspect-env calibrate servo DIR|LOG [--out calib.yml]
    inspect-env calibrate depth DIR|FILE.npz|FILE.bag [--out calib.yml] [--distances M,M,...]

``servo``: a recording (``bridge --policy excitation --record DIR``) or its JSON-lines log;
prints per camera axis the dead time, gain and time constant with their standard errors and
the fit's residual (``inspect_env.calibration.servo``). ``depth``: frames of a flat target at
several distances; prints, per distance, the measured and the modelled axial standard
deviation and hole fraction (``inspect_env.calibration.depth``). ``--out`` writes (or updates)
the calibration file (``inspect_env.envs.calibration_file``); a fit that fails prints one line,
exits 2 and writes nothing.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from inspect_env.core.cli_help import HelpFormatter
from inspect_env.core.errors import InspectEnvError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="inspect-env calibrate",
        description="Fit the simulated servo or depth error model to a recorded run; --out "
        "writes the calibration file that gym.make(..., calibration=FILE) and the twin read.",
        formatter_class=HelpFormatter,
    )
    sub = p.add_subparsers(dest="what", required=True)
    s = sub.add_parser("servo", help="dead time, gain, time constant of speedL per axis")
    s.add_argument("source", help="a recording DIR (bridge --record) or a bridge log (JSON lines)")
    s.add_argument("--out", default=None, help="write the servo block into this YAML file")
    d = sub.add_parser("depth", help="the D405 error model's terms from a flat target")
    d.add_argument(
        "source", help="a recording DIR, a FILE.npz or a RealSense recording (FILE.bag, .db3)"
    )
    d.add_argument("--out", default=None, help="write the depth block into this YAML file")
    d.add_argument(
        "--distances",
        default=None,
        help="the target's true distances [m], one per stage, comma separated (fits the bias)",
    )
    return p


def _servo(args: argparse.Namespace) -> dict[str, Any]:
    from inspect_env.calibration.servo import fit_servo, load_servo_data

    result = fit_servo(load_servo_data(args.source))
    print(f"servo response of {result['source']} (camera axes; +- one standard error):")
    print("axis  dead time [ms]     gain             time constant [ms]  residual")
    for name, f in result["per_axis"].items():
        print(
            f"{name:4}  {f['latency_s'] * 1e3:6.2f} +- {f['latency_std_s'] * 1e3:4.2f}   "
            f"{f['gain']:.4f} +- {f['gain_std']:.4f}   {f['time_constant_s'] * 1e3:6.2f} +- "
            f"{f['time_constant_std_s'] * 1e3:5.2f}       {f['residual_ratio']:.1%}"
        )
    for name, why in result["not_identified"].items():
        print(f"{name:4}  not identified, left out: {why}")
    print(
        f"all   {result['latency_s'] * 1e3:6.2f} +- {result['latency_std_s'] * 1e3:4.2f}   "
        f"{result['gain']:.4f} +- {result['gain_std']:.4f}   "
        f"{result['time_constant_s'] * 1e3:6.2f} +- {result['time_constant_std_s'] * 1e3:5.2f}"
    )
    return result


def _depth(args: argparse.Namespace) -> dict[str, Any]:
    from inspect_env.calibration.depth import fit_depth, load_frames, parse_distances

    stages = load_frames(args.source, parse_distances(args.distances))
    result = fit_depth(stages)
    result["source"] = str(args.source)
    print(f"depth error model from {result['source']}:")
    for k, v in result["terms"].items():
        print(f"  {k} = {v:.6g}")
    for note in result.get("not_fitted", []):
        print(f"  not fitted: {note}")
    print("distance [m]  axial std [mm] measured / model   hole fraction measured / model")
    for r in result["report"]:
        print(
            f"{r['distance_m']:10.3f}    {r['axial_std_m_measured'] * 1e3:7.3f} / "
            f"{r['axial_std_m_model'] * 1e3:7.3f}           {r['hole_fraction_measured']:.4f} / "
            f"{r['hole_fraction_model']:.4f}"
        )
    return result


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        result = _servo(args) if args.what == "servo" else _depth(args)
        if args.out:
            from inspect_env.envs.calibration_file import write_block

            write_block(args.out, args.what, result)
            print(f"wrote the {args.what} block of {args.out}")
    except (InspectEnvError, OSError) as exc:
        print(f"inspect-env calibrate {args.what}: {exc} (nothing written)", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
