"""``RealInspectEnv``: the real arm (or the twin) as a Gymnasium env with the simulated spaces.

Observation and action spaces are exactly ``InspectSurfaceEnv``'s: the observation is built by
the shared ``observation.build_observation`` from the camera's depth frame and perception
estimate, the TCP pose and twist the arm reports (the camera TCP, base frame) and the
operator's command; the action is a camera-frame twist in [-1, 1]^6 scaled by
``ACTION_LINEAR_SCALE_MPS`` (0.25 m/s) and ``ACTION_ANGULAR_SCALE_RADPS`` (1 rad/s), as in
simulation. Every action passes the safety ``Supervisor`` before it reaches the arm.

``step`` (one camera period): read the arm now, supervise the action's twist, send it (speedL
about the camera, converted to base with the live TCP pose) or speedStop, then wait for the
next frame and observe. The reward is 0 (no ground truth on a real arm); ``terminated`` means
the supervisor ended the run (``info["decision"]`` says why). ``info["record"]`` is the cycle's
log record. Time-outs are the caller's (the bridge's ``--duration``).

``estimator="fused"`` (bridge ``--estimator fused``) feeds the observation, the supervisor and
the log with :class:`inspect_env.perception.fusion.NormalFusion` instead of the frame's own
estimate, as the
simulated env does: each frame is placed in the base frame at the camera pose of its capture
(the pose read after the frame, moved back by the measured twist over the frame's age) and the
fused surface is expressed for the pose read now.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from inspect_env.core.errors import ConfigError
from inspect_env.core.frames import make_T, pose_to_T, rotvec_to_matrix
from inspect_env.core.task import TASK
from inspect_env.envs.config import ESTIMATORS
from inspect_env.envs.observation import ObservationConfig, build_observation, observation_space
from inspect_env.perception.estimator import NormalEstimate
from inspect_env.perception.fusion import NormalFusion
from inspect_env.real.arm import ArmBackend, ArmReading
from inspect_env.real.camera import CameraBackend, DepthFrame
from inspect_env.real.operator_input import OperatorInput, ProgrammaticOperator
from inspect_env.real.supervisor import CycleInputs, Decision, Supervisor, twist_cam_to_base


def _vec(x: Any) -> list[float]:
    return [round(float(v), 6) for v in np.asarray(x, dtype=float).reshape(-1)]


class RealInspectEnv(gym.Env):
    """See the module docstring. ``dry_run``: supervise and log, never send."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        arm: ArmBackend,
        camera: CameraBackend,
        operator: OperatorInput | None = None,
        supervisor: Supervisor | None = None,
        include_depth: bool = False,
        dry_run: bool = False,
        estimator: str = "raw",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if estimator not in ESTIMATORS:
            raise ConfigError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
        self.arm, self.camera = arm, camera
        self._fusion = NormalFusion() if estimator == "fused" else None
        self._estimate: NormalEstimate | None = None
        self.operator = operator or ProgrammaticOperator()
        self.supervisor = supervisor or Supervisor()
        self.dry_run = dry_run
        self.clock = clock  # monotonic [s]; a replay (evaluation/replay.py) gives recorded time
        self.obs_cfg = ObservationConfig(include_depth=include_depth)
        self.observation_space = observation_space(self.obs_cfg)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
        self.ctrl_dt_s = 1.0 / camera.fps
        self._frame: DepthFrame | None = None
        self._reading: ArmReading | None = None
        self.read_s = 0.0  # when the arm was read for the last observation (monotonic) [s]
        self._prev_action = np.zeros(6)
        self._operator_cmd = np.zeros(6)
        self._stopped = True

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.supervisor.reset()
        self._prev_action = np.zeros(6)
        if self._fusion is not None:
            self._fusion.reset()
        return self.observe(), self.cycle_info()

    def observe(self, timeout_s: float = 1.0) -> dict[str, NDArray]:
        """Wait for the next frame (``FrameTimeout`` after ``timeout_s``), read the arm."""
        self._frame = self.camera.frame(timeout_s)
        self._reading = self.arm.read()
        read_at = self.read_s = self.clock()
        self._operator_cmd = self.operator.command()
        self._estimate = self._frame.estimate
        if self._fusion is not None:
            T_now = pose_to_T(self._reading.tcp_pose_base)
            age = max(read_at - self._frame.stamp_s, 0.0)
            v, w = np.asarray(self._reading.tcp_twist_base, dtype=float).reshape(2, 3)
            T_cap = make_T(rotvec_to_matrix(-w * age) @ T_now[:3, :3], T_now[:3, 3] - v * age)
            fused = self._fusion.update(self._frame.estimate, T_cap, self._frame.stamp_s)
            self._estimate = fused.in_camera(T_now, read_at)
        return self._last_obs()

    @property
    def frame(self) -> DepthFrame | None:
        """The frame of the last observation."""
        return self._frame

    @property
    def reading(self) -> ArmReading | None:
        """The arm state of the last observation (read right after its frame)."""
        return self._reading

    def cycle_info(self) -> dict[str, Any]:
        f, r, est = self._frame, self._reading, self._estimate
        if f is None or r is None or est is None:
            return {}
        return {
            "obs": {
                "stamp_s": round(r.stamp_s, 4),
                "tcp_pose_base": _vec(r.tcp_pose_base),
                "tcp_twist_base": _vec(r.tcp_twist_base),
                "valid": bool(est.valid),
                "reason": est.reason,
                "normal_cam": _vec(est.normal),
                "standoff_m": round(float(est.point[2]), 4) if est.valid else None,
                "operator_cmd": _vec(self._operator_cmd),
            },
            "truth": {}
            if f.truth is None
            else {"error_deg": f.truth.error_deg, "standoff_m": f.truth.standoff_m},
        }

    def inputs(self, reading: ArmReading, policy_s: float, policy_late: int = 0) -> CycleInputs:
        """The supervisor's inputs for the observation last returned and ``reading``."""
        f, est = self._frame, self._estimate
        valid = bool(est is not None and est.valid)
        return CycleInputs(
            t_s=self.clock(),
            dt_s=self.ctrl_dt_s,
            tcp_pose_base=reading.tcp_pose_base,
            operator_cmd_cam=self._operator_cmd,
            perception_valid=valid,
            standoff_m=float(est.point[2]) if valid and est is not None else float("nan"),
            policy_s=policy_s,
            policy_late=policy_late,
            frame_age_s=self.clock() - (f.stamp_s if f is not None else 0.0),
            link_ok=reading.link_ok,
            safety_normal=reading.safety_normal,
            program_running=reading.program_running,
            safety_mode=reading.safety_mode,
            link_detail=reading.link_detail,
            state_age_s=reading.data_age_s,
        )

    def apply(self, action: Any, policy_s: float = 0.0, policy_late: int = 0) -> dict[str, Any]:
        """Supervise and send ``action`` (or stop); the cycle's log record. ``policy_s``: how
        long the policy took [s]; ``policy_late``: late answers in a row (``CycleInputs``)."""
        a = np.asarray(action, dtype=float).reshape(-1)
        twist_cam = a * TASK.action_scale if a.shape == (6,) else np.full(6, np.nan)
        reading = self.arm.read()
        decision = self.supervisor.check(twist_cam, self.inputs(reading, policy_s, policy_late))
        sent = self._send(decision, reading)
        if a.shape == (6,) and np.all(np.isfinite(a)):
            self._prev_action = np.clip(a, -1.0, 1.0)
        return {
            "commanded_twist_cam": _vec(twist_cam)
            if np.all(np.isfinite(twist_cam))
            else [str(v) for v in twist_cam],
            "sent": sent,
            "safety": {
                "state": decision.state,
                "reasons": [r.value for r in decision.reasons],
                "message": decision.message,
                "safety_mode": reading.safety_mode,
                "link_ok": reading.link_ok,
                "policy_s": round(policy_s, 4),
            },
            "decision": decision,
        }

    def _send(self, d: Decision, reading: ArmReading) -> dict[str, Any]:
        if d.stop:
            return self.stop(d.message or "stop", reading)
        if self.dry_run:
            return {"kind": "none (dry run)", "would_send_twist_cam": _vec(d.twist_cam)}
        # No kick after it: the speedL itself feeds the RTDE watchdog (an update of the command
        # register), and a kick that reached the controller within the same 2 ms cycle as the
        # speedL overwrote its command before the control script read it: the speedL was lost
        # (found on the twin by `inspect-env calibrate servo`, docs/deploy.md). ``kick`` is for
        # a loop that has nothing to send.
        self.arm.speed_l_cam(d.twist_cam, reading.tcp_pose_base)
        self._stopped = False
        twist_base = twist_cam_to_base(d.twist_cam, reading.tcp_pose_base)
        return {
            "kind": "speedL",
            "twist_cam": _vec(d.twist_cam),
            "twist_base": _vec(twist_base),
            "t_s": round(time.monotonic(), 4),
        }

    def stop(self, reason: str, reading: ArmReading | None = None) -> dict[str, Any]:
        """speedStop unless the link is dead (then nothing can or may be sent)."""
        reading = reading or self.arm.read()
        t0 = time.monotonic()
        if self.dry_run:
            return {"kind": "none (dry run)", "stop_reason": reason}
        if not reading.link_ok:
            return {"kind": "none (link dead)", "stop_reason": reason}
        ok = self.arm.speed_stop()
        self._stopped = True
        return {
            "kind": "speedStop",
            "ok": ok,
            "stop_reason": reason,
            "t_s": round(t0, 4),
            "took_s": round(time.monotonic() - t0, 4),
        }

    def step(self, action: Any, policy_s: float = 0.0):
        record = self.apply(action, policy_s)
        decision: Decision = record["decision"]
        if decision.fatal:
            return self._last_obs(), 0.0, True, False, {**self.cycle_info(), **record}
        obs = self.observe()
        return obs, 0.0, False, False, {**self.cycle_info(), **record}

    def last_observation(self) -> dict[str, NDArray]:
        """The observation last returned (built again from the same frame and reading)."""
        return self._last_obs()

    def _last_obs(self) -> dict[str, NDArray]:
        f, r, est = self._frame, self._reading, self._estimate
        if f is None or r is None or est is None:
            raise RuntimeError("step() before reset()")
        depth = f.depth_m if self.obs_cfg.include_depth else None
        return build_observation(
            self.obs_cfg,
            est,
            r.tcp_pose_base,
            r.tcp_twist_base,
            self._operator_cmd,
            self._prev_action,
            depth,
        )

    def close(self) -> None:
        self.arm.close()
        self.camera.close()
        self.operator.close()
