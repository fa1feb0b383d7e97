"""Named evaluation scenarios: env options + controller config + episode length.

============ ====================================================================== ========
name         what it is                                                             episodes
============ ====================================================================== ========
paper-15     paper IV case (a): flat plane, 15 deg start, theta_max = 90 deg            3
             (unsaturated), 15 s
paper-40     paper IV case (b): flat plane, 40 deg start, theta_max = 20 deg            3
             (saturated at first), 15 s
human-30     Table I's task: flat plane, 30 deg start, nominal controller              10
             (theta_max = 20 deg), 15 s; compared with the ten human trials
randomised   the env's ``randomised`` preset (every surface kind, 5-45 deg, camera     50
             error terms, servo and mount errors), nominal controller, 15 s
scan         a scanning operator (0.02 m/s raster, occasional roll) over curved         30
             surfaces (cylinders, sphere, freeform), 5-20 deg start, 20 s; judged on
             the mean error while tracking, after the initial convergence
scan-slow,   ``scan`` with the operator at 0.01 / 0.05 m/s (the speed sweep)            30
scan-fast
scan-r<R>    ``scan`` over convex and concave cylinders and spheres of radius R          12
             (0.05, 0.1, 0.2, 0.5 m: the curvature sweep)
part         your part (``--part FILE``, a mesh): static alignment from 5-45 deg at     30
             a random point of it, error terms on, 15 s (``randomised`` on a part)
part-scan    a scanning operator (0.02 m/s, 1.5 s legs: a 3 cm raster) over your       30
             part, 5-20 deg start, starts with 3 cm of part around them, 20 s; also
             judged on coverage in spec (incidence <= 30 deg, ``scene.coverage``)
============ ====================================================================== ========

The part scenarios run on ``--part FILE`` (``needs_part``; without it, on the parts shipped in
``models/parts/``); the raster of part-scan is shorter than scan's 8 cm so that it stays on
parts 7-30 cm across (a blade's chord), and its starts keep 3 cm of part around them in every
direction (``part_scan_margin_m``; the operator's direction is drawn after the start). Its
operator slows where the part curves (``part_scan_turn_frac``): at most 0.02 m/s, and at each
step no faster than makes the normal under the axis turn at 0.8 of the law's rotation limit
v_max / standoff where the axis is (v <= 0.8 x 0.33 rad/s / turn rate [rad/m]). It turns
around where the optical axis 1 cm ahead would leave the inspectable surface, the one its
starts are drawn on (``part_scan_lookahead_m``: the axis meets the part, facing, in the
workspace, the aligned ROI all on the part and free of sharp features), and holds where
neither way is inspectable; so the raster stays on the part instead of running off a tooth's
edge or into a housing's opening.

Episode counts: the paper-* and human-30 scenes are one flat plane with one start angle; the
seed changes only the tilt axis azimuth and the camera's error draws, so a few episodes show
the spread (3 for the paper cases, 10 for human-30 to match the ten human trials). The
randomised scenario is the statistical one (50). The default run is the first four (66
episodes, image-free env); its run time is in the README.

Success (``inspect_env.envs.metrics``): not terminated, the judged error <=
``success_error_deg`` and the peak camera speed <= 1.05 v_max. Flat and randomised scenes judge
``final_error_deg`` against 1.0 deg (the convergence band). scan judges the mean error while
tracking against 2.0 deg, our choice: the paper reports no scanning number, and on a curved
surface under a moving camera the plane fit lags the local normal by a fraction of a degree to
a few degrees. The scanning scenarios (scan*, part-scan) also ask the camera to follow the
operator (``min_follow_ratio``, judge version 2): while tracking it must travel at least half
(part-scan: a quarter) of the operator's commanded lateral path along the command
(``metrics.follow_ratio``), so a camera that aligns but holds still under the moving operator
fails (docs/scanning.md, "Following the operator").

Durations: 15 s (450 steps at 30 Hz, the registered envs' ``TimeLimit``) leaves 5 s after the
slowest case's convergence (paper-15: 9.7 s to 1 deg in the 1-DOF model, theta_max = 90 deg).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from inspect_env.core.config import check_options, option
from inspect_env.core.errors import ConfigError


@dataclass(frozen=True)
class Scenario:
    """One evaluation scenario.

    Attributes:
        name: CLI name.
        description: one line for the report.
        preset: env preset ("paper" or "randomised").
        env_options: ``EnvConfig`` fields on top of the preset (noise is set by the harness).
        controller: the admittance controller's parameters for this scenario, as
            ``AdmittanceConfig`` fields (``controllers.admittance.scenario_controller``).
        duration_s: episode length [s].
        default_episodes: episodes when ``--episodes`` is not given.
        reference_1dof: compare with the 1-DOF reference model (flat-plane scenes).
        judge: which error decides success: "final" (``final_error_deg``) or "tracking"
            (``tracking_error_deg``, for scanning).
        success_error_deg: the success threshold on that error [deg].
        human_baseline: compare the convergence times with the paper's ten human trials.
        needs_part: runs on a part given by the user (``env_options["part"]``, ``--part``).
        coverage_incidence_deg: on a part, record each episode's coverage in spec at this
            incidence limit [deg] (``inspect_env.evaluation.part_coverage``); None: none.
        min_follow_ratio: the following condition of a scanning scenario: success also needs
            the camera to have travelled at least this share of the operator's commanded
            lateral path along it, while tracking (``metrics.follow_ratio``); None: none.
    """

    name: str
    description: str
    preset: str
    env_options: Mapping[str, Any]
    controller: Mapping[str, Any]
    duration_s: float
    default_episodes: int
    reference_1dof: bool = False
    judge: str = "final"
    success_error_deg: float = 1.0
    human_baseline: bool = False
    needs_part: bool = False
    coverage_incidence_deg: float | None = None
    min_follow_ratio: float | None = option(
        None, help="success needs follow_ratio >= this (scanning); None: no condition",
        low=0.0, high=1.0, optional=True,
    )  # fmt: skip

    def __post_init__(self) -> None:
        check_options(self)

    def env_kwargs(self, noise: str, include_depth: bool) -> dict[str, Any]:
        """Keyword arguments of ``InspectSurfaceEnv`` for this scenario."""
        options = {
            k: (dict(v) if isinstance(v, Mapping) else v) for k, v in self.env_options.items()
        }
        return {"preset": self.preset, "include_depth": include_depth, "noise": noise, **options}

    def n_steps(self, ctrl_dt_s: float, duration_s: float | None = None) -> int:
        """Control steps of one episode of ``duration_s`` (the scenario's by default)."""
        return max(1, int(round((duration_s or self.duration_s) / ctrl_dt_s)))


def _frozen(**kw: Any) -> Mapping[str, Any]:
    return MappingProxyType(kw)


CURVED_KINDS = ("cyl_convex", "cyl_concave", "sphere", "freeform")
RADIUS_KINDS = ("cyl_convex", "cyl_concave", "sphere")
SWEEP_RADII_M = (0.05, 0.1, 0.2, 0.5)
PART_SCAN_LEG_M = 0.03  # part-scan's raster leg (0.02 m/s for 1.5 s), kept on the part
# part-scan's operator slows where the part curves: the normal under the axis turns at most
# 0.8 of the law's rotation limit v_max / standoff (0.33 rad/s), 20 % left for the law's lag
PART_SCAN_TURN_FRAC = 0.8
# part-scan's operator turns around where the axis, 1 cm ahead (half a second at 0.02 m/s),
# would leave the surface its starts are drawn on (PartStartSampler.inspectable)
PART_SCAN_LOOKAHEAD_M = 0.01
# the scanning scenarios' following condition, from each one's tuning seeds (docs/scanning.md,
# "Following the operator"): scan's 4 s raster legs let a following camera go 0.85 and more of
# the commanded path; part-scan's operator turns around every 0.6 s or so, and the camera's lag
# at each turn leaves a following camera 0.47-0.77 of it
MIN_FOLLOW_RATIO = 0.5
PART_SCAN_MIN_FOLLOW_RATIO = 0.25
SWEEP_SPEEDS_MPS = {"scan": 0.02, "scan-slow": 0.01, "scan-fast": 0.05}


def _scan(name: str, what: str, speed_mps: float, episodes: int, **env: Any) -> Scenario:
    """A scanning scenario: a raster operator at ``speed_mps`` over curved surfaces."""
    options = {"surface_kinds": CURVED_KINDS, "initial_error_deg": (5.0, 20.0), **env}
    options["operator"] = _frozen(kind="scan", speed_mps=speed_mps)
    return Scenario(
        name, what, "randomised", _frozen(**options), _frozen(), 20.0, episodes,
        judge="tracking", success_error_deg=2.0, min_follow_ratio=MIN_FOLLOW_RATIO,
    )  # fmt: skip


def _scan_family() -> dict[str, Scenario]:
    out = {
        name: _scan(
            name, f"scanning operator ({v} m/s) over curved surfaces, 5-20 deg start", v, 30
        )
        for name, v in SWEEP_SPEEDS_MPS.items()
    }
    for r in SWEEP_RADII_M:
        name = f"scan-r{r:g}"
        what = f"scanning operator (0.02 m/s) over cylinders (convex, concave) and spheres, R {r} m"
        out[name] = _scan(name, what, 0.02, 12, surface_kinds=RADIUS_KINDS, radius_m=(r, r))
    return out


SCENARIOS: Mapping[str, Scenario] = MappingProxyType({
    "paper-15": Scenario(
        "paper-15", "flat plane, 15 deg start, theta_max 90 deg (paper case a, unsaturated)",
        "paper", _frozen(initial_error_deg=(15.0, 15.0)),
        _frozen(theta_max_deg=90.0), 15.0, 3, reference_1dof=True),
    "paper-40": Scenario(
        "paper-40", "flat plane, 40 deg start, theta_max 20 deg (paper case b, saturated first)",
        "paper", _frozen(initial_error_deg=(40.0, 40.0)),
        _frozen(theta_max_deg=20.0), 15.0, 3, reference_1dof=True),
    "human-30": Scenario(
        "human-30", "flat plane, 30 deg start, nominal controller (Table I's task)",
        "paper", _frozen(initial_error_deg=(30.0, 30.0)),
        _frozen(), 15.0, 10, reference_1dof=True, human_baseline=True),
    "randomised": Scenario(
        "randomised", "env preset 'randomised': all surface kinds, 5-45 deg, error terms on",
        "randomised", _frozen(), _frozen(), 15.0, 50),
    **_scan_family(),
    "part": Scenario(
        "part", "your part (--part FILE): 5-45 deg start at a random point, error terms on",
        "randomised", _frozen(), _frozen(), 15.0, 30, needs_part=True),
    "part-scan": Scenario(
        "part-scan", "scanning operator (0.02 m/s, 3 cm raster) over your part, 5-20 deg start",
        "randomised", _frozen(initial_error_deg=(5.0, 20.0), part_scan_margin_m=PART_SCAN_LEG_M,
                              part_scan_turn_frac=PART_SCAN_TURN_FRAC,
                              part_scan_lookahead_m=PART_SCAN_LOOKAHEAD_M,
                              operator=_frozen(kind="scan", speed_mps=0.02, leg_s=1.5)),
        _frozen(), 20.0, 30, judge="tracking", success_error_deg=2.0, needs_part=True,
        coverage_incidence_deg=30.0, min_follow_ratio=PART_SCAN_MIN_FOLLOW_RATIO),
})  # fmt: skip

DEFAULT_SCENARIOS: tuple[str, ...] = ("paper-15", "paper-40", "human-30", "randomised")


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name``, or ``ConfigError`` listing the valid names."""
    if name not in SCENARIOS:
        raise ConfigError(f"unknown scenario {name!r}; valid: {', '.join(SCENARIOS)}")
    return SCENARIOS[name]
