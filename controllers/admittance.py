"""The paper's admittance "virtual sphere" + PD surface-alignment law (Banerjee, Acton, Chen).

Frames and units: every vector is in the camera optical frame ``cam`` (x right, y down, z along
the optical axis), SI units. A twist is ``(v, w)`` [m/s, rad/s] about the camera origin B.

The law, per control step (paper III-B..E):

1. PD torque about the pivot A:  ``tau = k1 e + k2 e'`` (tilt components x, y only).
2. Saturation on the vector's norm:  ``tau <- tau * min(1, tau_max / |tau|)`` (direction kept).
3. Angular acceleration about A:  ``alpha = (tau - b w) / I_A``  (``I_A w' + b w = tau``).
4. Newton-Euler on the free sphere: ``F_net = m alpha x r_AB`` (``|F_net| = m alpha d``),
   ``tau_net = I_B alpha``; the admittance ``m v' = F_net``, ``I_B w' = tau_net`` gives
   ``w' = alpha`` and ``v' = alpha x r_AB``. ``r_AB`` is constant in ``cam``, so integrating both
   keeps ``v = w x r_AB`` exactly: the controller integrates ``w`` and derives ``v`` from it.
5. The camera orbits the pivot, A = (0, 0, d) on the optical axis: ``r_AB = B - A = (0, 0, -d)``,
   ``v = w x r_AB = (-d w_y, d w_x, 0)``, ``|v| = |w| d``.
6. A final limit on the camera's linear speed ``|v| <= v_max`` (see ``AdmittanceController``).

Gains (second-order design): ``k1 = I_A wn^2``, ``k2 = 2 zeta wn I_A - b`` give the closed loop
``s^2 + 2 zeta wn s + wn^2``; ``wn = s sqrt(tau_max / (I_A theta_max))`` keeps the initial torque
``k1 theta_max`` of an error ``theta_max`` below ``tau_max = c_d d v_max`` (the torque that holds
the terminal speed ``v_max`` against drag). Since ``|tau| <= tau_max``, the tilt rate can never
exceed ``tau_max / b = v_max / d``: the speed limit is met by the dynamics, the clamp is a backstop.

Integration: exact zero-order hold. Each channel is linear, ``x' = (u - x) / T`` with the input
``u`` held over the step, so ``x <- u + (x - u) exp(-dt / T)``. This is unconditionally stable, has
no step-size error in the sphere's own damping at 30 Hz (explicit Euler is off by ``dt / 2T``,
about 3 %), and keeps ``|w|`` a convex combination of bounded values (no speed overshoot).
The twist returned is the state at the end of the step, held by the arm over the step (velocity
first, then pose: semi-implicit), so the 30 Hz loop tracks the continuous one to 0.6 % of theta0.

Operator input (teleoperation) enters as extra force and torque on the same sphere; roll about
the optical axis and translation belong to the operator, tilt to this law (see the controller).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal, get_args

import numpy as np
from numpy.typing import ArrayLike, NDArray

from inspect_env.core.config import check_options, option
from inspect_env.core.errors import ActionError
from inspect_env.core.task import TASK

NegativeK2 = Literal["keep", "clamp"]
Vec3 = tuple[float, float, float]
NEGATIVE_K2_POLICIES: tuple[NegativeK2, ...] = get_args(NegativeK2)
_POSITIVE: dict[str, Any] = {"low": 0.0, "low_open": True}


@dataclass(frozen=True)
class AdmittanceConfig:
    """Parameters of the virtual sphere and the PD law (nominal values: paper IV-A).

    Attributes:
        m_kg: virtual sphere mass m [kg].
        mu: viscosity of the medium mu [Pa s].
        R_m: sphere radius R [m].
        d_m: distance d from the pivot A (on the surface, on the optical axis) to the camera B [m].
        v_max_mps: camera speed limit v_max [m/s]; sets ``tau_max = c_d d v_max``.
        theta_max_deg: largest error the gains are designed to meet unsaturated [deg].
        s: safety factor on the natural frequency, ``0 < s <= 1``.
        zeta: damping ratio of the closed loop (1 = critically damped).
        negative_k2: what to do when ``k2 = 2 zeta wn I_A - b < 0`` (the plant is already more
            damped than the design asks): ``"keep"`` the negative gain, so the poles stay exactly
            at the design (``-wn`` double for zeta = 1), or ``"clamp"`` it to 0 and accept an
            over-damped, slower loop whose D-term never removes damping.

    Defaults. ``theta_max_deg = 20`` and ``s = 0.75`` (wn = 0.957 rad/s): from 30 deg the 1-DOF
    loop stays within 1 deg after 5.5 s, at the paper's "about 6 s" once the real arm's lag is
    added, and unsaturated (``s^2 * 30 / 20 = 0.84 < 1``); from 40 deg it starts saturated
    (``s^2 * 40 / 20 = 1.125``), the paper's case (b). A smaller s (0.68 gives 6.0 s exactly) would
    leave 40 deg unsaturated: saturation from 40 deg at theta_max = 20 needs ``s > 1 / sqrt(2)``.
    ``negative_k2 = "keep"``: the paper designs for zeta = 1 and reports a monotone response; with
    the model rate ``e' = -w`` (``AdmittancePolicy``) the total damping ``b + k2 = 2 zeta wn I_A``
    stays positive. Clamping at theta_max = 90 deg more than doubles the time from 15 deg to
    1 deg (9.7 s -> 21.6 s). Use "clamp" with a measured (lagged, noisy) error rate, where the
    anti-damping of a negative k2 is unsafe. Sampling note: the discrete loop (zero-order hold,
    ideal execution) has real poles iff k2 > 0, to leading order (its discriminant is about
    ``dt^3 wn^2 (4 wn - 2 b / I_A)``); with k2 < 0 at 30 Hz the pair is complex with an
    equivalent zeta of 0.994, an overshoot of ~3e-11 deg from 15 deg after a minute.
    """

    m_kg: float = option(2.5, help="virtual sphere mass", units="kg", **_POSITIVE)
    mu: float = option(1.0, help="viscosity of the medium", units="Pa s", **_POSITIVE)
    R_m: float = option(0.65, help="virtual sphere radius", units="m", **_POSITIVE)
    d_m: float = option(TASK.standoff_m, help="pivot to camera distance", units="m", **_POSITIVE)
    v_max_mps: float = option(TASK.v_max_mps, help="camera speed limit", units="m/s", **_POSITIVE)
    theta_max_deg: float = option(
        20.0, help="largest error met unsaturated", units="deg", high=180.0, **_POSITIVE
    )
    s: float = option(0.75, help="safety factor on wn", high=1.0, **_POSITIVE)
    zeta: float = option(1.0, help="closed-loop damping ratio", **_POSITIVE)
    negative_k2: NegativeK2 = option(
        "keep", help="keep or clamp a negative k2", choices=NEGATIVE_K2_POLICIES
    )

    def __post_init__(self) -> None:
        check_options(self)


# --- derived quantities (pure functions; paper III-B..D) -------------------------------------


def sphere_inertia_I_B(m_kg: float, R_m: float) -> float:
    """``I_B = 2/5 m R^2`` [kg m^2], the sphere's inertia about its centre B."""
    return 0.4 * m_kg * R_m**2


def pivot_inertia_I_A(m_kg: float, R_m: float, d_m: float) -> float:
    """``I_A = I_B + m d^2`` [kg m^2], inertia about the pivot A (parallel-axis theorem)."""
    return sphere_inertia_I_B(m_kg, R_m) + m_kg * d_m**2


def stokes_drag_c_d(mu: float, R_m: float) -> float:
    """``c_d = 6 pi mu R`` [N s/m], Stokes translational drag coefficient."""
    return 6.0 * math.pi * mu * R_m


def pivot_damping_b(mu: float, R_m: float, d_m: float) -> float:
    """``b = c_d d^2`` [N m s], drag of the orbiting sphere seen as a torque about A."""
    return stokes_drag_c_d(mu, R_m) * d_m**2


def spin_drag_gamma(mu: float, R_m: float) -> float:
    """``gamma = 2.4 pi mu R^3`` [N m s], the paper's modified Stokes rotational drag.

    With it ``I_B / gamma = m / c_d`` identically: spin (the operator's roll) and translation
    respond with one time constant, the paper's 1:1 spin-orbit condition.
    """
    return 2.4 * math.pi * mu * R_m**3


def torque_limit_tau_max(mu: float, R_m: float, d_m: float, v_max_mps: float) -> float:
    """``tau_max = c_d d v_max`` [N m]: at terminal speed v_max drag balances this torque."""
    return stokes_drag_c_d(mu, R_m) * d_m * v_max_mps


def natural_frequency_wn(tau_max_nm: float, I_A: float, theta_max_rad: float, s: float) -> float:
    """``wn = s sqrt(tau_max / (I_A theta_max))`` [rad/s]: ``k1 theta_max <= s^2 tau_max``."""
    return s * math.sqrt(tau_max_nm / (I_A * theta_max_rad))


def gain_k1(I_A: float, wn: float) -> float:
    """``k1 = I_A wn^2`` [N m/rad]."""
    return I_A * wn**2


def gain_k2(I_A: float, wn: float, zeta: float, b: float, negative_k2: str = "keep") -> float:
    """``k2 = 2 zeta wn I_A - b`` [N m s/rad]; a negative value is kept or clamped to 0."""
    k2 = 2.0 * zeta * wn * I_A - b
    return max(k2, 0.0) if negative_k2 == "clamp" else k2


def scenario_controller(scenario: Any) -> AdmittanceConfig:
    """The controller of an evaluation scenario: its ``controller`` fields on the defaults."""
    return AdmittanceConfig(**dict(scenario.controller))


def derived(config: AdmittanceConfig) -> dict[str, float | str]:
    """Every parameter and derived constant, JSON-friendly (the eval harness logs this dict).

    Keys: m, mu, R, d, v_max, theta_max_deg, s, zeta, negative_k2, I_B, I_A, c_d, b, gamma,
    tau_max, wn, k1, k2, omega_max (= tau_max / b = v_max / d, the terminal tilt rate [rad/s]),
    T_tilt (= I_A / b [s]), T_op (= m / c_d = I_B / gamma [s], operator channels).
    """
    c = config
    I_B = sphere_inertia_I_B(c.m_kg, c.R_m)
    I_A = pivot_inertia_I_A(c.m_kg, c.R_m, c.d_m)
    c_d = stokes_drag_c_d(c.mu, c.R_m)
    b = pivot_damping_b(c.mu, c.R_m, c.d_m)
    tau_max = torque_limit_tau_max(c.mu, c.R_m, c.d_m, c.v_max_mps)
    wn = natural_frequency_wn(tau_max, I_A, math.radians(c.theta_max_deg), c.s)
    return {
        "m": c.m_kg, "mu": c.mu, "R": c.R_m, "d": c.d_m, "v_max": c.v_max_mps,
        "theta_max_deg": c.theta_max_deg, "s": c.s, "zeta": c.zeta, "negative_k2": c.negative_k2,
        "I_B": I_B, "I_A": I_A, "c_d": c_d, "b": b, "gamma": spin_drag_gamma(c.mu, c.R_m),
        "tau_max": tau_max, "wn": wn, "k1": gain_k1(I_A, wn),
        "k2": gain_k2(I_A, wn, c.zeta, b, c.negative_k2),
        "omega_max": tau_max / b, "T_tilt": I_A / b, "T_op": c.m_kg / c_d,
    }  # fmt: skip


def closed_loop_poles(config: AdmittanceConfig) -> NDArray[np.complex128]:
    """Roots of ``I_A s^2 + (b + k2) s + k1`` [1/s]: ``-wn`` (double) for zeta = 1 and "keep"."""
    p = derived(config)
    I_A, b, k1, k2 = (float(p[k]) for k in ("I_A", "b", "k1", "k2"))
    return np.roots([1.0, (b + k2) / I_A, k1 / I_A]).astype(np.complex128)


# --- the stateful controller --------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ControllerOutput:
    """One control step's result, camera frame, SI units.

    Attributes:
        twist_cam: (6,) commanded camera twist ``(v, w)`` [m/s, rad/s] about the camera origin.
        torque_cam: (3,) applied (saturated) alignment torque about the pivot [N m] (z = 0).
        torque_norm_nm: its norm [N m] (``<= tau_max``).
        saturated: the PD torque's norm exceeded ``tau_max`` and was scaled down.
        alpha_cam: (3,) angular acceleration of the sphere at the start of the step [rad/s^2]:
            x, y ``(tau - b w) / I_A`` (alignment), z ``gamma (w_cmd - w_z) / I_B`` (operator).
        speed_scale: factor (<= 1) the v_max limit applied to the whole twist (1 = inactive).
    """

    twist_cam: NDArray[np.float64]
    torque_cam: NDArray[np.float64]
    torque_norm_nm: float
    saturated: bool
    alpha_cam: NDArray[np.float64]
    speed_scale: float


def _floats(x: ArrayLike, n: int, name: str) -> list[float]:
    """``x`` as ``n`` finite Python floats, or ``ActionError`` naming ``name``."""
    try:
        if isinstance(x, np.ndarray):
            vals = x.tolist()
        else:
            vals = [float(c) for c in x]  # type: ignore[union-attr, arg-type]
    except (TypeError, ValueError) as exc:
        raise ActionError(f"{name} must be a sequence of {n} numbers: {exc}") from None
    if len(vals) != n or not all(isinstance(v, float | int) for v in vals):
        raise ActionError(f"{name} must have shape ({n},), got {np.shape(x)}")
    if not all(map(math.isfinite, vals)):
        raise ActionError(f"{name} must be finite, got {vals}")
    return vals


def _check_dt(dt_s: float) -> float:
    ok = isinstance(dt_s, int | float | np.floating) and not isinstance(dt_s, bool)
    if not ok or not math.isfinite(dt_s) or dt_s <= 0.0:
        raise ActionError(f"dt_s must be a finite number of seconds > 0, got {dt_s!r}")
    return float(dt_s)


class AdmittanceController:
    """The virtual-sphere admittance controller: stateful, one ``step`` per control period.

    State (camera frame): the sphere's angular velocity ``w`` [rad/s] (tilt x, y from the
    alignment law, roll z from the operator) and the operator part of its linear velocity
    ``v_op`` [m/s]. ``reset()`` zeroes both (the sphere at rest).

    Operator input: a camera-frame twist command ``u = (v_cmd, w_cmd)`` [m/s, rad/s] enters as
    extra force and torque on the same sphere, so operator motion and alignment form one
    compliant stream (the paper's "single compliant motion stream"):

    - ``F_op = c_d v_cmd`` on all three axes: x, y move along the surface, z (the optical axis)
      sets the stand-off (focus); ``m v_op' = F_op - c_d v_op`` settles at ``v_op = v_cmd``.
    - ``tau_op = gamma w_cmd_z`` for the roll about the optical axis; ``I_B w_z' = tau_op -
      gamma w_z`` settles at ``w_z = w_cmd_z``. Both have the time constant ``m / c_d =
      I_B / gamma`` (0.204 s nominal): the operator feels one first-order lag on every axis.
    - ``w_cmd_x``, ``w_cmd_y`` are ignored: tilt belongs to the alignment law (an operator torque
      on it would only hold a steady error ``tau_op / k1``).

    Output: ``v = v_op + w x r_AB``, ``w``. Roll adds nothing to ``v`` (``z x r_AB = 0``). If
    ``|v| > v_max`` (only possible with operator translation), the whole twist is scaled by
    ``v_max / |v|``: the screw axis, and so the pivot the camera orbits, is unchanged and only
    the pace slows. The sphere's state is not clipped (it is bounded by its own dynamics).

    Roll transport: the tilt rate is the orbit about the pivot (the surface frame), which does
    not spin with the camera, while the error, measured in the camera frame, turns by ``-phi``
    when the camera rolls by ``phi``. After each step the tilt state is turned by ``-phi =
    -w_z dt`` about z as well, so (e, w_tilt) stay one world-fixed pair and the PD law, which is
    invariant under rotations about z, sees no operator roll at all (without it the loop would
    spiral and slow down: a Coriolis coupling at the roll rate).
    """

    def __init__(self, config: AdmittanceConfig | None = None) -> None:
        self.config = config if config is not None else AdmittanceConfig()
        p = derived(self.config)
        self._I_A, self._I_B = float(p["I_A"]), float(p["I_B"])
        self._b, self._c_d, self._gamma = float(p["b"]), float(p["c_d"]), float(p["gamma"])
        self._k1, self._k2, self._tau_max = float(p["k1"]), float(p["k2"]), float(p["tau_max"])
        self._m, self._d, self._v_max = self.config.m_kg, self.config.d_m, self.config.v_max_mps
        self._dt = math.nan
        self._decay = (0.0, 0.0, 0.0)
        self.reset()

    def reset(self) -> None:
        """Put the sphere at rest: zero angular and operator linear velocity, no last command."""
        self._w: Vec3 = (0.0, 0.0, 0.0)
        self._v_op: Vec3 = (0.0, 0.0, 0.0)
        self._last_w_out: Vec3 = (0.0, 0.0, 0.0)

    @property
    def omega_cam(self) -> NDArray[np.float64]:
        """The sphere's angular velocity ``w`` [rad/s], camera frame (a copy)."""
        return np.array(self._w)

    @omega_cam.setter
    def omega_cam(self, w: ArrayLike) -> None:
        """Set the sphere's angular velocity [rad/s], camera frame: the law resumed from a
        motion another policy made (the DAgger teacher, ``training.dagger``)."""
        x, y, z = (float(v) for v in np.asarray(w, dtype=float).reshape(3))
        self._w = (x, y, z)

    @property
    def v_op_cam(self) -> NDArray[np.float64]:
        """The operator part of the sphere's linear velocity ``v_op`` [m/s], camera frame."""
        return np.array(self._v_op)

    def model_error_rate_cam(self) -> NDArray[np.float64]:
        """Error rate under ideal execution, ``e' = -w_tilt`` of the last command [rad/s].

        The error is the rotation that brings ``z_cam`` onto ``-n``; turning the camera at the
        commanded tilt rate reduces it at that rate (exact when ``w`` is parallel to ``e``).
        """
        wx, wy, _ = self._last_w_out
        return np.array([-wx, -wy, 0.0])

    def _decays(self, dt: float) -> tuple[float, float, float]:
        """``exp(-dt / T)`` of the tilt, operator-linear and roll channels (cached per dt)."""
        if dt != self._dt:
            self._decay = (
                math.exp(-dt * self._b / self._I_A),
                math.exp(-dt * self._c_d / self._m),
                math.exp(-dt * self._gamma / self._I_B),
            )
            self._dt = dt
        return self._decay

    def _tilt_torque(self, e: list[float], r: list[float]) -> tuple[float, float, float, bool]:
        """PD torque on the tilt axes, saturated on its norm: ``(tau_x, tau_y, |tau|, sat)``."""
        tx = self._k1 * e[0] + self._k2 * r[0]
        ty = self._k1 * e[1] + self._k2 * r[1]
        norm = math.hypot(tx, ty)
        if norm <= self._tau_max:
            return tx, ty, norm, False
        f = self._tau_max / norm
        return tx * f, ty * f, self._tau_max, True

    def step(
        self,
        error_cam: ArrayLike,
        error_rate_cam: ArrayLike,
        operator_cmd: ArrayLike,
        dt_s: float,
    ) -> ControllerOutput:
        """Advance the sphere by ``dt_s`` and return the camera twist to hold over that step.

        Args:
            error_cam: (3,) orientation error rotation vector e [rad] (``frames.alignment_error``);
                its z part is ignored (roll is not an error). Pass zeros to apply no alignment
                torque (the tilt then coasts down with time constant ``I_A / b``).
            error_rate_cam: (3,) ``e'`` [rad/s]; ``model_error_rate_cam()`` under ideal execution.
            operator_cmd: (6,) operator twist command ``(v, w)`` [m/s, rad/s], camera frame.
            dt_s: control period [s], > 0.

        Raises ``ActionError`` (naming the argument) on a wrong shape, NaN/Inf or ``dt_s <= 0``;
        the state is only changed once every input has been checked.
        """
        e = _floats(error_cam, 3, "error_cam")
        r = _floats(error_rate_cam, 3, "error_rate_cam")
        u = _floats(operator_cmd, 6, "operator_cmd")
        dt = _check_dt(dt_s)
        tx, ty, tau_norm, saturated = self._tilt_torque(e, r)
        b, (wx, wy, wz) = self._b, self._w
        alpha = (
            (tx - b * wx) / self._I_A,
            (ty - b * wy) / self._I_A,
            self._gamma * (u[5] - wz) / self._I_B,
        )
        w, v_op = self._integrate(tx, ty, u, dt)
        twist, k = self._limit_speed(w, v_op)
        self._commit(w, v_op, k, twist[5] * dt)
        return ControllerOutput(
            twist_cam=np.array(twist),
            torque_cam=np.array((tx, ty, 0.0)),
            torque_norm_nm=tau_norm,
            saturated=saturated,
            alpha_cam=np.array(alpha),
            speed_scale=k,
        )

    def _integrate(self, tx: float, ty: float, u: list[float], dt: float) -> tuple[Vec3, Vec3]:
        """Exact zero-order-hold step of ``I_A w' + b w = tau`` (tilt), ``I_B w_z' + gamma w_z =
        gamma u_z`` (roll) and ``m v' + c_d v = c_d v_cmd`` (operator translation)."""
        a_tilt, a_lin, a_roll = self._decays(dt)
        b, (wx, wy, wz), (ox, oy, oz) = self._b, self._w, self._v_op
        w = (
            tx / b + (wx - tx / b) * a_tilt,
            ty / b + (wy - ty / b) * a_tilt,
            u[5] + (wz - u[5]) * a_roll,
        )
        v_op = (u[0] + (ox - u[0]) * a_lin, u[1] + (oy - u[1]) * a_lin, u[2] + (oz - u[2]) * a_lin)
        return w, v_op

    def _limit_speed(self, w: Vec3, v_op: Vec3) -> tuple[tuple[float, ...], float]:
        """Twist ``(v_op + w x (0, 0, -d), w)``, scaled as a whole so that ``|v| <= v_max``."""
        vx, vy, vz = v_op[0] - self._d * w[1], v_op[1] + self._d * w[0], v_op[2]
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        k = self._v_max / speed if speed > self._v_max else 1.0
        return (k * vx, k * vy, k * vz, k * w[0], k * w[1], k * w[2]), k

    def _commit(self, w: Vec3, v_op: Vec3, k: float, roll_rad: float) -> None:
        """Store the new state. The tilt rate is the orbit about the pivot, which does not spin
        with the camera: carry it into the camera frame after this step's roll (by ``-roll``
        about z), as the error is, so that operator roll leaves the alignment loop unchanged."""
        c, sn = math.cos(roll_rad), math.sin(roll_rad)
        wx, wy = c * w[0] + sn * w[1], c * w[1] - sn * w[0]
        self._w, self._v_op = (wx, wy, w[2]), v_op
        self._last_w_out = (k * wx, k * wy, k * w[2])
