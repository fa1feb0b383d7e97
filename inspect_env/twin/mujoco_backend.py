"""``MujocoTwinBackend``: the twin's arm is the simulated env's MuJoCo UR5e, in its scene.

The scene is the one ``InspectSurfaceEnv`` builds for a named evaluation scenario
(``inspect_env.scene.scenarios``) and a seed: :func:`twin_scene` resets that env with the seed, so
the surface, the start pose and the camera mount are exactly those of the simulated episode. The
twin controller calls ``step(0.002)`` once per period; speedL / speedStop go to the env's
``SpeedLServo`` (base-frame twist about the active TCP, acceleration-limited). A contact of
the arm or camera with the inspected surface raises a protective stop, as the real arm's
force limits would.

The bridge's ``TwinCamera`` rebuilds the same scene with the same (scenario, seed) on its
side and renders it at the joint angles RTDE reports (see ``inspect_env.twin.camera``); a twin
run with ``ControllerConfig(serial_number=twin_serial(config))`` lets it check the match.
"""

from __future__ import annotations

import hashlib
import zlib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from inspect_env.core.config import require
from inspect_env.core.errors import ActionError
from inspect_env.core.frames import pose_to_T
from inspect_env.core.vectors import finite_vector
from inspect_env.envs.env import InspectSurfaceEnv
from inspect_env.robot.servo import ServoConfig
from inspect_env.twin.backend import SafetyMode, TwinBackend, TwinState, positive


@dataclass(frozen=True)
class TwinSceneConfig:
    """Which simulated scene the twin (and its camera) stand in: scenario, seed, noise."""

    scenario: str = "human-30"
    seed: int = 0
    noise: str = "d405"
    protective_stop_decel: float = 20.0  # [m/s^2, rad/s^2]
    # The arm the twin plays (None: the scenario's episode values): speedL dead time [s],
    # tracking gain, first-order time constant [s] (``ServoConfig``), e.g. from a calibration.
    servo_latency_s: float | None = None
    servo_gain: float | None = None
    servo_time_constant_s: float | None = None
    calibration: str | None = None  # a calibration file: the env's (servo; the flags win)
    # the user's part (mesh files, their units and scale: EnvConfig's part options); empty: the
    # scenario's own surface (a part scenario: the shipped parts)
    part: tuple[str, ...] = ()
    part_units: str = "m"
    part_scale: float = 1.0

    def part_options(self) -> dict[str, Any]:
        """The env options of the part, if any (``scene.scenarios``' part scenarios without a
        part run on the shipped parts, as ``inspect-env eval`` does)."""
        from inspect_env.scene.part import shipped_parts
        from inspect_env.scene.scenarios import get_scenario

        files = self.part or (shipped_parts() if get_scenario(self.scenario).needs_part else ())
        if not files:
            return {}
        units = self.part_units if self.part else "m"
        return {"part": tuple(files), "part_units": units, "part_scale": self.part_scale}

    def __post_init__(self) -> None:
        from inspect_env.scene.scenarios import SCENARIOS

        require(
            self.scenario in SCENARIOS,
            f"unknown scenario {self.scenario!r}; valid: {', '.join(SCENARIOS)}",
        )
        require(self.protective_stop_decel > 0, "protective_stop_decel must be > 0")


def twin_serial(config: TwinSceneConfig) -> str:
    """The serial number a twin of ``config`` reports on its dashboard (``get serial number``):
    UR's 11-digit form, ``2018`` + 7 digits of a CRC of (scenario, seed, noise). The twin
    camera checks it, so a bridge cannot render a scene other than the twin's."""
    text = f"{config.scenario}:{config.seed}:{config.noise}"
    part = config.part_options()
    if part:  # the parts' contents, units and scale: a bridge must render the same part
        digests = [hashlib.sha256(Path(f).read_bytes()).hexdigest() for f in part["part"]]
        text += f":{','.join(digests)}:{part['part_units']}:{part['part_scale']!r}"
    crc = zlib.crc32(text.encode())
    return f"2018{crc % 10**7:07d}"


def twin_servo_config(base: ServoConfig, config: TwinSceneConfig) -> ServoConfig:
    """``base`` with the servo values ``config`` sets (range-checked by ``ServoConfig``)."""
    values = {
        "latency_s": config.servo_latency_s,
        "velocity_gain": config.servo_gain,
        "time_constant_s": config.servo_time_constant_s,
    }
    return replace(base, **{k: float(v) for k, v in values.items() if v is not None})


def twin_scene(config: TwinSceneConfig) -> InspectSurfaceEnv:
    """The image-free simulated env of ``config.scenario``, reset with ``config.seed``."""
    from inspect_env.scene.scenarios import get_scenario

    scenario = get_scenario(config.scenario)
    kwargs = {**scenario.env_kwargs(config.noise, include_depth=False), **config.part_options()}
    if config.calibration is not None:
        kwargs["calibration"] = config.calibration
    env = InspectSurfaceEnv(**kwargs)
    env.reset(seed=config.seed)
    return env


class MujocoTwinBackend(TwinBackend):
    """A ``TwinBackend`` on ``ArmSim`` (2 ms physics, speedL servo) in a scenario's scene."""

    def __init__(self, config: TwinSceneConfig | None = None) -> None:
        self.config = config or TwinSceneConfig()
        self.env = twin_scene(self.config)
        self.sim = self.env.sim
        self.sim.servo.config = twin_servo_config(self.sim.servo.config, self.config)
        self._n_per_s = 1.0 / self.sim.sim_dt
        self._surface_geoms = frozenset(self.env.scene.geoms.values())
        self._tcp_offset = np.concatenate([self.sim.servo.T_flange_tcp[:3, 3], np.zeros(3)])
        self._safety = SafetyMode.NORMAL
        self.collided = False
        self._last_speed_l: tuple[tuple[float, ...], float] | None = None

    def step(self, dt_s: float) -> None:
        n = int(round(dt_s * self._n_per_s))
        if n < 1 or abs(n / self._n_per_s - dt_s) > 1e-9:
            raise ActionError(f"dt_s must be a multiple of the physics step, got {dt_s}")
        self.sim.step(n)
        if self._safety == SafetyMode.NORMAL and self._touches_surface():
            self.collided = True
            self.protective_stop()

    def _touches_surface(self) -> bool:
        if self.env.part_kinds:  # a part: the env's clearance test against its triangles
            return self.env._contact_with_surface()
        data = self.sim.data
        for i in range(data.ncon):
            c = data.contact[i]
            if c.geom1 in self._surface_geoms or c.geom2 in self._surface_geoms:
                return True
        return False

    def speed_l(self, twist_base: ArrayLike, accel: float) -> None:
        twist = finite_vector(twist_base, 6, "twist_base")
        if self._safety != SafetyMode.NORMAL:
            return  # a stopped arm ignores motion until the stop is cleared
        command = (tuple(twist.tolist()), float(accel))
        if command == self._last_speed_l:
            # The control script runs a held speedL every 2 ms cycle; the same command again
            # changes nothing, and queueing it every cycle kept the servo from its quiet steps
            # (the twin's clock then fell behind on a loaded PC).
            return
        self.sim.servo.speed_l(twist, positive(accel, "accel"))
        self._last_speed_l = command

    def speed_stop(self, decel: float) -> None:
        self._last_speed_l = None
        self.sim.servo.speed_stop(positive(decel, "decel"))

    def set_tcp(self, pose_flange_tcp: ArrayLike) -> None:
        pose = finite_vector(pose_flange_tcp, 6, "pose_flange_tcp")
        self.sim.servo.set_tcp(pose_to_T(pose))
        self._tcp_offset = pose

    def protective_stop(self, mode: SafetyMode = SafetyMode.PROTECTIVE_STOP) -> None:
        self._safety = mode
        self._last_speed_l = None
        self.sim.servo.speed_stop(self.config.protective_stop_decel)

    def unlock_protective_stop(self) -> None:
        self._safety = SafetyMode.NORMAL

    def state(self) -> TwinState:
        sim = self.sim
        pose, twist = sim.tcp_pose_base(), sim.tcp_twist_base()
        q, qd = sim.q(), sim.qd()
        return TwinState(
            time_s=sim.time_s,
            actual_q=q,
            actual_qd=qd,
            target_q=q.copy(),
            target_qd=qd.copy(),
            actual_TCP_pose=pose,
            actual_TCP_speed=twist,
            target_TCP_pose=pose.copy(),
            target_TCP_speed=sim.servo.executed_twist_base,
            actual_TCP_force=np.zeros(6),
            tcp_offset=self._tcp_offset.copy(),
            safety_mode=self._safety,
        )
