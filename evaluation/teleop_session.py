"""The teleoperation session: trials of the ``human-30`` task, input events in, records out.

No window here (``teleop_view`` draws it, ``teleop_record`` writes the files), so the whole
trial logic runs headlessly in tests with scripted key events and a fake clock. Key codes are
GLFW's. Timing: the wall clock decides how many control steps run (:meth:`TeleopSession.advance`);
a trial's time is wall time from its start to SPACE, its simulated time is kept beside it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum, StrEnum
from typing import Any

import numpy as np

from inspect_env.controllers.admittance import scenario_controller
from inspect_env.controllers.policy import AdmittancePolicy
from inspect_env.core.task import TASK
from inspect_env.envs.metrics import SUCCESS_ERROR_DEG
from inspect_env.scene.scenarios import get_scenario

# GLFW key codes (letters are their upper-case ASCII)
KEY_SPACE, KEY_ENTER, KEY_KP_ENTER, KEY_BACKSPACE, KEY_ESCAPE = 32, 257, 335, 259, 256
KEY_LEFT_SHIFT, KEY_RIGHT_SHIFT = 340, 344
# key -> (twist index, sign): twist = (vx, vy, vz, wx, wy, wz), camera frame
KEYMAP = {
    ord("A"): (0, -1),
    ord("D"): (0, 1),
    ord("W"): (1, -1),
    ord("S"): (1, 1),
    ord("I"): (3, 1),
    ord("K"): (3, -1),
    ord("J"): (4, -1),
    ord("L"): (4, 1),
    ord("Q"): (5, -1),
    ord("E"): (5, 1),
}
TILT_AXES = (3, 4)
KEYS_HELP = (
    "hold I/K J/L tilt, W/S A/D move, Q/E roll (SHIFT: slow)\n"
    "ENTER start, SPACE done, BACKSPACE give up, ESC quit"
)
ACTION_SCALE = TASK.action_scale


class Phase(Enum):
    READY = "ready"  # the scene is shown, the clock stopped: ENTER starts
    RUNNING = "running"
    ENDED = "ended"  # a trial ended; ENTER starts the next
    FINISHED = "finished"  # every trial is recorded


class TrialEnd(StrEnum):
    """How a trial ended; every value but DONE is a failure, its value the reason written."""

    DONE = "done"
    TERMINATED = "terminated"  # the env's own reason is written instead (lost view, ...)
    AXIS_OFF_SURFACE = "optical axis off the surface at SPACE"  # no true error to judge
    GAVE_UP = "given up by the operator"
    WINDOW_CLOSED = "window closed"
    INTERRUPTED = "interrupted"


@dataclass(frozen=True)
class TeleopConfig:
    """Speeds at full key/stick deflection [m/s, rad/s], SHIFT's factor, the dead time after a
    start in which SPACE is ignored [s], the most control steps run to catch up with the wall
    clock per frame, and the real-time factor below which a trial is flagged as behind."""

    linear_mps: float = 0.02
    tilt_radps: float = 0.15
    roll_radps: float = 0.3
    fine_factor: float = 0.25
    dead_time_s: float = 0.5
    max_catchup_steps: int = 8
    behind_factor: float = 0.95


@dataclass(frozen=True)
class TrialRecord:
    """One trial as written to the trials file (see the module docstring for the columns)."""

    trial: int
    time_s: float
    sim_time_s: float
    final_error_deg: float
    mode: str
    practice: bool
    seed: int
    end: TrialEnd
    reason: str
    realtime_factor: float
    behind_real_time: bool

    @property
    def success(self) -> bool:
        return self.end is TrialEnd.DONE and self.final_error_deg <= SUCCESS_ERROR_DEG


class TeleopSession:
    """Trials of the ``human-30`` task: input events in, camera twists to the env, records out.

    ``clock`` gives the wall time [s] (monotonic); ``on_record(record, rows)`` receives each
    finished trial and its trajectory rows (:data:`TRAJECTORY_COLUMNS` of ``teleop_record``).
    """

    def __init__(
        self,
        assist: bool,
        noise: str = "d405",
        seed: int = 0,
        trials: int = 10,
        practice: bool = False,
        first_trial: int = 1,
        config: TeleopConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
        on_record: Callable[[TrialRecord, list], None] | None = None,
        env_options: dict[str, Any] | None = None,
        record_steps: bool = False,
    ) -> None:
        """``env_options``: env options over the human-30 scene's (``--part FILE``: the user's
        part instead of the flat plane)."""
        from inspect_env.envs.env import InspectSurfaceEnv
        from inspect_env.evaluation.dataset import EpisodeRecorder

        self.scenario = get_scenario("human-30")
        kwargs = {**self.scenario.env_kwargs(noise, include_depth=False), **(env_options or {})}
        self.env = InspectSurfaceEnv(**kwargs)
        # record_steps: every step kept for a Minari dataset (inspect-env teleop --dataset)
        self.recorder = EpisodeRecorder(self.env) if record_steps else None
        self._stepped = self.recorder or self.env
        self.dt_s = self.env.cfg.ctrl_dt_s
        self.assist, self.practice, self.seed = assist, practice, seed
        self.config, self.clock, self.on_record = config or TeleopConfig(), clock, on_record
        self.policy = AdmittancePolicy(scenario_controller(self.scenario), ctrl_dt_s=self.dt_s)
        self.n_trials, self.first_trial = trials, first_trial
        self.records: list[TrialRecord] = []
        self.held: set[int] = set()
        self.analog = np.zeros(6)  # gamepad deflections in [-1, 1], twist order
        self.message = ""  # a transient line for the screen (ignored key, last result)
        self._prepare()

    # --- trial state ---------------------------------------------------------------------
    @property
    def trial(self) -> int:
        """The number of the current (or next) trial in the file."""
        return self.first_trial + len(self.records)

    @property
    def trial_seed(self) -> int:
        """Trial N of the file uses seed ``seed + N - 1``: a file continued in a later session
        gets new scenes, not the same ones again."""
        return self.seed + self.trial - 1

    def _prepare(self) -> None:
        self.phase = Phase.READY if len(self.records) < self.n_trials else Phase.FINISHED
        if self.phase is Phase.FINISHED:
            return
        self.obs, self.info = self._stepped.reset(seed=self.trial_seed)
        self.policy.reset()
        self.rows: list[list[float]] = []
        self.t0_wall = self.t0_sim = math.nan
        self._steps, self._lag_s = 0, 0.0

    def start(self) -> None:
        if self.phase is Phase.ENDED:
            self._prepare()
        if self.phase is not Phase.READY:
            return
        self.phase, self.message = Phase.RUNNING, ""
        self.t0_wall, self.t0_sim = self.clock(), self.env.sim.time_s
        self.rows.append(self._row(np.zeros(6)))

    def elapsed(self) -> tuple[float, float]:
        """Wall and simulated time of the running trial [s] (0, 0 before a start)."""
        if math.isnan(self.t0_wall):
            return 0.0, 0.0
        return self.clock() - self.t0_wall, self.env.sim.time_s - self.t0_sim

    def end(self, how: TrialEnd, reason: str = "") -> None:
        """End the running trial (a no-op otherwise) and hand its record to ``on_record``."""
        if self.phase is not Phase.RUNNING:
            return
        if how is TrialEnd.DONE and not math.isfinite(float(self.info["error_deg"])):
            how = TrialEnd.AXIS_OFF_SURFACE  # SPACE with the axis past the plate's edge
        wall, sim = self.elapsed()
        factor = sim / wall if wall > 0 else 1.0
        rec = TrialRecord(
            trial=self.trial,
            time_s=wall,
            sim_time_s=sim,
            final_error_deg=float(self.info["error_deg"]),
            mode="assisted" if self.assist else "manual",
            practice=self.practice,
            seed=self.trial_seed,
            end=how,
            reason="" if how is TrialEnd.DONE else (reason or how.value),
            realtime_factor=factor,
            behind_real_time=factor < self.config.behind_factor,
        )
        self.records.append(rec)
        self.held.clear()
        if self.on_record is not None:
            self.on_record(rec, self.rows)
        self.message = f"trial {rec.trial} " + (
            f"recorded: {wall:.2f} s" if how is TrialEnd.DONE else f"failed: {rec.reason}"
        )
        if self.practice and how is TrialEnd.DONE:
            self.message += f", true error {rec.final_error_deg:.2f} deg"
        last = len(self.records) >= self.n_trials
        self.phase = Phase.FINISHED if last else Phase.ENDED

    # --- input events ----------------------------------------------------------------------
    def press(self, key: int) -> None:
        """A key went down (from the window, a gamepad button or a script)."""
        if key in (KEY_ENTER, KEY_KP_ENTER):
            self.start()
        elif key == KEY_SPACE:
            self._done()
        elif key == KEY_BACKSPACE:
            self.end(TrialEnd.GAVE_UP)
        elif key in KEYMAP or key in (KEY_LEFT_SHIFT, KEY_RIGHT_SHIFT):
            self.held.add(key)
            if self.phase is not Phase.RUNNING and key in KEYMAP:
                self.message = "press ENTER to start the trial"

    def release(self, key: int) -> None:
        self.held.discard(key)

    def _done(self) -> None:
        if self.phase is not Phase.RUNNING:
            self.message = "SPACE ignored: no trial is running (ENTER starts one)"
        elif self.elapsed()[0] < self.config.dead_time_s:
            self.message = "SPACE ignored: pressed right after the start"
        else:
            self.end(TrialEnd.DONE)

    def operator_twist(self) -> np.ndarray:
        """The camera twist the held keys and the gamepad command now [m/s, rad/s]."""
        c = self.config
        deflection = np.clip(self.analog, -1.0, 1.0).copy()
        for key in self.held & KEYMAP.keys():
            axis, sign = KEYMAP[key]
            deflection[axis] = np.clip(deflection[axis] + sign, -1.0, 1.0)
        speed = np.array([c.linear_mps] * 3 + [c.tilt_radps] * 2 + [c.roll_radps])
        fine = c.fine_factor if self.held & {KEY_LEFT_SHIFT, KEY_RIGHT_SHIFT} else 1.0
        return deflection * speed * fine

    # --- stepping --------------------------------------------------------------------------
    def advance(self) -> int:
        """Run the control steps the wall clock asks for now (at most ``max_catchup_steps``;
        time beyond that is dropped and shows as a real-time factor below 1)."""
        if self.phase is not Phase.RUNNING:
            return 0
        owed = int((self.clock() - self.t0_wall - self._lag_s) / self.dt_s) - self._steps
        cap = self.config.max_catchup_steps
        if owed > cap:
            self._lag_s += (owed - cap) * self.dt_s
            owed = cap
        for _ in range(max(0, owed)):
            self.step()
            if self.phase is not Phase.RUNNING:
                break
        return max(0, owed)

    def step(self) -> dict:
        """One control step of the running trial; returns the env's info (ground truth)."""
        if self.phase is not Phase.RUNNING:
            return self.info
        cmd = self.operator_twist()
        if self.assist:  # the operator keeps translation and roll; the controller aligns
            obs = dict(self.obs)
            op = cmd.copy()
            op[list(TILT_AXES)] = 0.0
            obs["operator_cmd"] = op.astype(np.float32)
            action = self.policy.act(obs)
        else:
            action = np.clip(cmd / ACTION_SCALE, -1, 1).astype(np.float32)
        self.obs, _, terminated, _, self.info = self._stepped.step(action)
        self._steps += 1
        self.rows.append(self._row(cmd))
        if terminated:
            self.end(TrialEnd.TERMINATED, self.info["termination_reason"])
        return self.info

    def _row(self, cmd: np.ndarray) -> list[float]:
        """A trajectory row (``teleop_record.TRAJECTORY_COLUMNS``) of the state now."""
        info = self.info
        out = getattr(self.policy, "last_output", None) if self.assist else None
        tau = out.torque_norm_nm if out is not None else math.nan
        wall, sim = self.elapsed()
        return [
            round(sim, 9),
            float(info["error_deg"]),
            tau,
            float(info["camera_speed_mps"]),
            float(info["camera_angular_speed_radps"]),
            float(info["perception_valid"]),
            wall,
            *cmd,
            *np.asarray(info["twist_cam"], dtype=float),
        ]

    def close(self) -> None:
        self.env.close()
