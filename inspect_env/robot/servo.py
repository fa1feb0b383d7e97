"""A speedL-like Cartesian velocity servo for the simulated UR5e.

Semantics follow UR's ``speedl(xd, a, t)`` as ur_rtde exposes it: ``xd`` is the TCP twist
``(v, w)`` [m/s, rad/s] in the BASE frame about the active TCP (``setTcp``; the camera optical
frame by default); the servo ramps its commanded twist toward ``xd`` with acceleration ``a``
[m/s^2 for v, rad/s^2 for w] and keeps executing it until a new command or ``speed_stop``.

Each 2 ms physics step (call :meth:`SpeedLServo.update` between ``mj_step1`` and ``mj_step2``):
1. ramp the executed twist toward the target within the acceleration limit;
2. damped least squares on the MuJoCo Jacobian of the TCP point:
   ``qd = J^T (J J^T + lambda^2 I)^-1 xd``, with ``lambda`` growing as the smallest singular
   value falls below ``dls_epsilon`` (Chiaverini's damping, no blow-up at a singularity);
3. like MoveIt Servo, scale the whole command down linearly as the Jacobian's condition number
   rises from ``cond_slowdown`` to ``cond_stop`` while it is rising (so the arm can always back
   out of a singularity);
4. scale uniformly (the direction is kept) so no joint exceeds the joint speed limit and no
   joint moving toward a limit goes faster than ``distance / joint_margin_rad`` allows
   (it slows and stops before the limit);
5. write the joint velocities to the integrator actuators (the UR joint servo model).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from inspect_env.core import constants as C
from inspect_env.core.config import require
from inspect_env.core.errors import ActionError
from inspect_env.core.frames import make_T
from inspect_env.core.vectors import finite_vector, ramp_toward
from inspect_env.robot.model import RobotIndex, point_jacobian_base, site_T_world
from inspect_env.robot.native import STATE_SIZE, NativeServoLoop
from inspect_env.robot.native import available as native_available

F = NDArray[np.float64]


@dataclass(frozen=True)
class ServoConfig:
    """Limits and tuning of the simulated speedL servo (SI units)."""

    acceleration: float = 1.0  # default a of speed_l [m/s^2, and rad/s^2 for rotation]
    joint_speed_limit_radps: float = C.JOINT_SPEED_LIMIT_RADPS
    joint_margin_rad: float = 0.15  # start slowing this far from a joint limit
    # Joint acceleration bound on the joint-speed command (the UR limits joint accelerations
    # too); it also keeps the joint servo from overshooting the speed limit on a step command.
    joint_accel_limit_radps2: float = 10.0
    dls_epsilon: float = 0.04  # smallest singular value below which damping starts
    dls_lambda_max: float = 0.05  # damping at a singular configuration
    cond_slowdown: float = 40.0  # condition number where the slow-down starts
    cond_stop: float = 150.0  # condition number where motion toward singularity stops
    latency_s: float = 0.0  # delay of commands before they take effect (randomised in env)
    velocity_gain: float = 1.0  # executed / commanded twist (tracking gain, randomised in env)
    # First-order lag of the executed twist [s] (0: none): what ``inspect-env calibrate servo``
    # fits beside latency and gain. Above 0 the servo runs in Python (the C loop has no lag).
    time_constant_s: float = 0.0
    # The Jacobian, its SVD and the scale factors are refreshed every ``ik_period_steps`` physics
    # steps (1 = every 2 ms, as the UR controller); in between, the cached damped pseudo-inverse
    # maps the (still ramping) twist to joint speeds. 4 steps = 8 ms moves the camera < 1 mm at
    # the speeds of this task and keeps the Python servo cheap (see ``inspect-env bench env``).
    ik_period_steps: int = 4

    def __post_init__(self) -> None:
        require(self.acceleration > 0, f"acceleration must be > 0, got {self.acceleration}")
        require(self.joint_speed_limit_radps > 0, "joint_speed_limit_radps must be > 0")
        require(self.joint_margin_rad > 0, "joint_margin_rad must be > 0")
        require(self.joint_accel_limit_radps2 > 0, "joint_accel_limit_radps2 must be > 0")
        require(0 < self.cond_slowdown < self.cond_stop, "need 0 < cond_slowdown < cond_stop")
        require(self.latency_s >= 0, f"latency_s must be >= 0, got {self.latency_s}")
        require(
            0 <= self.time_constant_s <= 1,
            f"time_constant_s must be in [0, 1] s, got {self.time_constant_s}",
        )
        require(
            0 < self.velocity_gain <= 2,
            f"velocity_gain must be in (0, 2], got {self.velocity_gain}",
        )
        require(
            self.ik_period_steps >= 1, f"ik_period_steps must be >= 1, got {self.ik_period_steps}"
        )


class SpeedLServo:
    """speedL in simulation: base-frame TCP twists in, joint velocity commands out."""

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        idx: RobotIndex,
        config: ServoConfig | None = None,
    ) -> None:
        self.model, self.data, self.idx = model, data, idx
        self.config = config or ServoConfig()
        self._dt = float(model.opt.timestep)
        lo = model.jnt_range[[model.dof_jntid[a] for a in idx.dof_adr]]
        self._q_lo, self._q_hi = lo[:, 0].copy(), lo[:, 1].copy()
        self._ctrl_ids = np.concatenate([idx.actuator_ids, idx.velocity_actuator_ids])
        self._jacp = np.zeros((3, model.nv))  # mj_jac buffers, reused every refresh
        self._jacr = np.zeros((3, model.nv))
        self._native: NativeServoLoop | None = None
        self._native_params: tuple[Any, F, F] | None = None  # (config, TCP offset, dparams)
        if native_available():
            self._native = NativeServoLoop(model, data, idx, self._ctrl_ids)
        self.T_flange_tcp = make_T(np.eye(3), C.P_FLANGE_CAM_M)
        self.reset()

    def reset(self) -> None:
        """Forget all commands: target and executed twists zero, no motion."""
        self._target = np.zeros(6)
        self._accel = self.config.acceleration
        self._executed = np.zeros(6)
        self._queue: deque[tuple[float, F, float]] = deque()
        self._time = 0.0
        self._cond_prev = 0.0
        self._settled = True
        self._cycle = 0
        self._inverse = np.zeros((6, 6))
        self.last_scale = 1.0
        self.last_cond = 0.0
        self.last_qd = np.zeros(6)
        self._qd_goal = np.zeros(6)
        self._lagged = np.zeros(6)

    def set_tcp(self, T_flange_tcp: ArrayLike) -> None:
        """Set the active TCP as a pose in the flange (tool0) frame, like UR's ``setTcp``."""
        self.T_flange_tcp = np.asarray(T_flange_tcp, dtype=float).copy()

    def speed_l(self, twist_base: ArrayLike, acceleration: float | None = None) -> None:
        """Command a base-frame TCP twist; a bad one raises and the arm halts (no last command)."""
        try:
            tw = finite_vector(twist_base, 6, "speedL twist")
            acc = self.config.acceleration if acceleration is None else float(acceleration)
            if not (np.isfinite(acc) and acc > 0):
                raise ActionError(f"speedL acceleration must be finite and > 0, got {acceleration}")
        except ActionError:
            self.halt()
            raise
        self._queue.append((self._time + self.config.latency_s, tw, acc))

    def speed_stop(self, deceleration: float | None = None) -> None:
        """Decelerate to rest (UR ``stopl``/``speedStop``)."""
        self.speed_l(np.zeros(6), deceleration)

    def halt(self) -> None:
        """Stop at once: zero target and executed twist, pending commands dropped."""
        self._queue.clear()
        self._target = np.zeros(6)
        self._executed = np.zeros(6)
        self._settled = True
        self.last_qd = np.zeros(6)
        self._qd_goal = np.zeros(6)
        self._lagged = np.zeros(6)
        self.data.ctrl[self._ctrl_ids] = 0.0

    @property
    def executed_twist_base(self) -> F:
        """The twist the servo executes now (after ramping), base frame."""
        return self._executed.copy()

    def tcp_T_world(self) -> F:
        """World pose of the active TCP from the current kinematics."""
        return site_T_world(self.data, self.idx.site_flange) @ self.T_flange_tcp

    def update(self) -> None:
        """One 2 ms servo cycle; call after ``mj_step1`` and before ``mj_step2``."""
        self._time += self._dt
        changed = False
        while self._queue and self._queue[0][0] <= self._time + 1e-12:
            _, self._target, self._accel = self._queue.popleft()
            self._settled = False
        if not self._settled:
            step = self._accel * self._dt
            self._executed[:3] = ramp_toward(self._executed[:3], self._target[:3], step)
            self._executed[3:] = ramp_toward(self._executed[3:], self._target[3:], step)
            self._settled = not bool((self._executed != self._target).any())
            changed = True
        if self._cycle % self.config.ik_period_steps == 0:
            self._refresh_inverse()
            changed = True
        self._cycle += 1
        tau = self.config.time_constant_s
        if tau > 0:  # first-order lag: exact discretisation over one step
            target = self._executed * self.config.velocity_gain
            if (self._lagged != target).any():
                self._lagged += (target - self._lagged) * (1.0 - np.exp(-self._dt / tau))
                if np.max(np.abs(target - self._lagged)) < 1e-12:
                    self._lagged = target.copy()
                changed = True
        if changed:  # a settled twist between Jacobian refreshes keeps the same joint speeds
            twist = self._lagged if tau > 0 else self._executed * self.config.velocity_gain
            qd = self._inverse @ twist if np.any(twist) else np.zeros(6)
            self._qd_goal = qd * self._limit_scale(qd)
        if (self.last_qd != self._qd_goal).any():
            dqd = self.config.joint_accel_limit_radps2 * self._dt
            self.last_qd = self.last_qd + np.minimum(
                np.maximum(self._qd_goal - self.last_qd, -dqd), dqd
            )
            self.data.ctrl[self._ctrl_ids] = np.concatenate([self.last_qd, self.last_qd])

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()  # the C loop holds raw addresses: rebuilt on unpickling
        state["_native"], state["_native_params"] = self._native is not None, None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        wanted, self._native = bool(self._native), None
        if wanted and native_available():
            self._native = NativeServoLoop(self.model, self.data, self.idx, self._ctrl_ids)

    @property
    def native(self) -> bool:
        """True if :meth:`run` uses the C loop (``inspect_env.robot.native``)."""
        return self._native is not None and self.config.time_constant_s == 0

    def run(self, n_steps: int) -> bool:
        """Run ``n_steps`` physics steps with this servo in the C loop (``mj_step1``, the cycle
        of :meth:`update`, ``mj_step2``); False, and nothing done, if it is not available."""
        loop = self._native
        if loop is None or not self.native:
            return False
        dparams, queue = self.native_begin()
        self.native_end(loop.run(dparams, self.config.ik_period_steps, queue, n_steps))
        return True

    def native_begin(self) -> tuple[F, F | None]:
        """Write this servo's state into its C loop's state; returns the call's ``dparams`` and
        command queue (rows ``(due, twist[6], accel)``, or None). Needs :attr:`native`."""
        st = self._native.state  # type: ignore[union-attr]
        head = (self._time, self._cycle, self._settled, self._accel, self._cond_prev)
        st[:STATE_SIZE] = np.concatenate(
            (
                head,
                (self.last_scale, self.last_cond),
                self._target,
                self._executed,
                self.last_qd,
                self._qd_goal,
                self._inverse.ravel(),
            )
        )
        queue = None
        if self._queue:
            queue = np.array([(t, *tw, a) for t, tw, a in self._queue], dtype=np.float64)
        return self._dparams(), queue

    def native_end(self, used: int) -> None:
        """Read the state back after the C loop ran, ``used`` queued commands consumed."""
        for _ in range(used):
            self._queue.popleft()
        out = self._native.state.copy()  # type: ignore[union-attr]  # attributes view this copy
        self._time, cycle, settled, self._accel, self._cond_prev = out[:5].tolist()
        self._cycle, self._settled = int(cycle), bool(settled)
        self.last_scale, self.last_cond = float(out[5]), float(out[6])
        self._target, self._executed = out[7:13], out[13:19]
        self.last_qd, self._qd_goal = out[19:25], out[25:31]
        self._inverse = out[31:STATE_SIZE].reshape(6, 6)

    def _dparams(self) -> F:
        """The C loop's parameter vector (layout in ``_native.c``), rebuilt when the config or
        the TCP changes."""
        cached, p_tcp = self._native_params, self.T_flange_tcp[:3, 3]
        if cached is not None and cached[0] is self.config and (cached[1] == p_tcp).all():
            return cached[2]
        c = self.config
        dp = np.array(
            [
                self._dt,
                c.joint_speed_limit_radps,
                c.joint_margin_rad,
                c.joint_accel_limit_radps2,
                c.dls_epsilon,
                c.dls_lambda_max,
                c.cond_slowdown,
                c.cond_stop,
                c.velocity_gain,
                *self.T_flange_tcp[:3, 3],
                *self._q_lo,
                *self._q_hi,
            ]
        )
        self._native_params = (c, p_tcp.copy(), dp)
        return dp

    def quiet_steps(self, limit: int) -> int:
        """How many of the next ``limit`` cycles :meth:`update` would leave the joint command
        as it is (no command due, twist settled, joint speeds at their goal, no Jacobian
        refresh): those cycles can run as one ``mj_step(nstep)`` (see :meth:`skip`)."""
        if not self._settled or not np.array_equal(self.last_qd, self._qd_goal):
            return 0
        if self.config.time_constant_s > 0:
            return 0
        period = self.config.ik_period_steps
        n = min(limit, (-self._cycle) % period)  # cycles before the next refresh
        if self._queue:
            t, due = self._time, self._queue[0][0]
            for k in range(n):  # same float accumulation as update()
                t += self._dt
                if due <= t + 1e-12:
                    return k
        return n

    def skip(self, n: int) -> None:
        """Account for ``n`` quiet cycles (``n <= quiet_steps(...)``) stepped without update."""
        for _ in range(n):
            self._time += self._dt
        self._cycle += n

    def _refresh_inverse(self) -> None:
        """Damped pseudo-inverse of the TCP Jacobian, pre-multiplied by the singularity scale."""
        R = self.data.xmat[self.idx.body_tool].reshape(3, 3)
        p_world = self.data.xpos[self.idx.body_tool] + R @ self.T_flange_tcp[:3, 3]
        J = point_jacobian_base(self.model, self.data, self.idx, p_world, self._jacp, self._jacr)
        U, s, Vt = np.linalg.svd(J)
        cfg = self.config
        lam2 = 0.0
        if s[-1] < cfg.dls_epsilon:
            lam2 = cfg.dls_lambda_max**2 * (1.0 - (s[-1] / cfg.dls_epsilon) ** 2)
        cond = s[0] / max(s[-1], 1e-12)
        scale = 1.0
        if cond > cfg.cond_slowdown and cond >= self._cond_prev:
            ramp = (cfg.cond_stop - cond) / (cfg.cond_stop - cfg.cond_slowdown)
            scale = float(min(max(ramp, 0.0), 1.0))
        self._cond_prev, self.last_cond, self.last_scale = cond, cond, scale
        self._inverse = (Vt.T * (scale * s / (s**2 + lam2))) @ U.T

    def _limit_scale(self, qd: F) -> float:
        """Uniform factor keeping joint speeds and approach to joint limits within bounds."""
        if not qd.any():
            return 1.0
        q = self.data.qpos[self.idx.qpos_adr]
        vmax = self.config.joint_speed_limit_radps
        # Look ahead over one refresh period: qd is held that long without a new check.
        horizon = vmax * self._dt * self.config.ik_period_steps
        room = np.where(qd > 0, self._q_hi - q, q - self._q_lo) - horizon
        allowed = np.minimum(np.maximum(room * (vmax / self.config.joint_margin_rad), 0.0), vmax)
        speed = np.abs(qd)
        return float(min(1.0, np.min(allowed / np.maximum(speed, 1e-12))))
