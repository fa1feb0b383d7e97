"""A ROS 2 arm backend for labs that run MoveIt Servo: ``MoveItServoArm``.

Hybrid, on purpose: commands go through MoveIt Servo, state comes from the UR controller.

- Commands: one ``geometry_msgs/TwistStamped`` per bridge cycle on ``twist_topic`` (default
  ``/servo_node/delta_twist_cmds``), ``header.frame_id`` = the camera's frame in the robot
  model / TF (``frame_id``, default ``camera_depth_optical_frame``, which must be our ``cam``
  frame: D405 depth optical, x right, y down, z forward) and ``header.stamp`` from the node
  clock at publish time (Servo drops commands older than its incoming timeout, 0.1 s).
  Servo turns a twist in any frame it can transform into its planning frame, so nothing is
  converted here except the reference point: with ``apply_twist_commands_about_ee_frame``
  (Servo's default) Servo rotates the twist only and applies it about its end-effector / IK
  tip, not about the frame_id's origin. Our twist is about the camera origin, so its linear
  part is moved to the tip: ``v_tip = v_cam + w x p_cam_tip`` (``p_cam_tip_m``: the tip in
  the camera frame [m]; default tool0, the tip of UR's ``ur_manipulator`` group; zeros if
  Servo's tip is the camera frame).
- At connect the command type is set to TWIST (``moveit_msgs/srv/ServoCommandType``,
  ``TWIST = 1``, service ``command_type_service``) with a timeout; an absent service or a
  refused switch raises ``BridgeError`` (MoveIt 2 before Iron, e.g. Humble, has no such
  service: ``switch_command_type=False`` skips it there).
- Stop: zero twists for ``stop_zero_s``, then nothing (Servo halts after its own timeout).
  ``kick`` does nothing: Servo's incoming timeout is the watchdog, a silent bridge is stopped.
- State: ``rtde_receive.RTDEReceiveInterface`` (receive only: the UR controller takes further
  RTDE clients beside ur_robot_driver). Safety mode, program state (runtime state PLAYING, the
  External Control program) and a live link come from the controller itself, not through the
  ROS graph, and the pose is in the same ``base`` frame as ``RtdeArm``'s (not ROS
  ``base_link``, which is turned by pi about z). ur_robot_driver owns the control interface,
  so the active TCP cannot be set here: the camera pose and twist are derived from the active
  TCP's (``active_tcp_flange``: the pendant's TCP offset, default the flange); connect checks
  it against forward kinematics of ``q``.
Servo also slows or stops the arm near singularities, joint limits and collisions: the
measured ``tcp_twist_base`` then falls short of the command (both are logged by the bridge).
rclpy is imported lazily; where it is missing, ``require_ros2`` raises ``BridgeError``.
"""

from __future__ import annotations

import importlib
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from inspect_env.core.config import require
from inspect_env.core.constants import P_FLANGE_CAM_M
from inspect_env.core.errors import BridgeError
from inspect_env.core.frames import T_to_pose, invert_T, pose_to_T, shift_twist
from inspect_env.real.arm import (
    ArmBackend,
    ArmReading,
    F,
    RtdeLinkMonitor,
    _with_deadline,
    bounded,
    import_ur_rtde,
)
from inspect_env.robot.kinematics import fk_flange

ROS2_MISSING = (
    "ROS 2 (rclpy) is not importable: source your ROS 2 setup (e.g. /opt/ros/humble/setup.bash) "
    "in this shell; the ur_rtde path (--robot HOST) needs no ROS"
)
ROS2_MODULES = ("rclpy", "geometry_msgs.msg", "moveit_msgs.srv")
RUNTIME_PLAYING = 2  # RTDE runtime_state: a program (ur_robot_driver's External Control) runs
SERVO_TWIST = 1  # moveit_msgs/srv/ServoCommandType.TWIST


def ros2_available() -> tuple[bool, str]:
    """``(True, "")`` if rclpy and the messages this backend needs import, else why not."""
    for name in ROS2_MODULES:
        try:
            importlib.import_module(name)
        except ImportError as exc:
            return False, f"{ROS2_MISSING} ({name}: {exc})"
    return True, ""


def require_ros2() -> None:
    """Raise ``BridgeError`` with the clear message of ``ros2_available`` when ROS 2 is absent."""
    ok, why = ros2_available()
    if not ok:
        raise BridgeError(why)


@dataclass(frozen=True)
class MoveItServoConfig:
    """Settings of ``MoveItServoArm`` (SI units; frames and topics as in the module docstring)."""

    twist_topic: str = "/servo_node/delta_twist_cmds"
    command_type_service: str = "/servo_node/switch_command_type"
    switch_command_type: bool = True  # False for MoveIt 2 Humble's servo (no such service)
    frame_id: str = "camera_depth_optical_frame"  # the camera's frame in TF / the robot model
    p_cam_tip_m: tuple[float, ...] = tuple(float(v) for v in -P_FLANGE_CAM_M)  # tool0 [m]
    node_name: str = "inspect_env_servo_bridge"
    service_timeout_s: float = 3.0  # wait for the service, then for its answer
    stop_zero_s: float = 0.15  # zero twists this long on stop (> Servo's 0.1 s timeout)
    stop_period_s: float = 0.01  # the zero twists' period
    connect_timeout_s: float = 5.0
    disconnect_timeout_s: float = 2.0
    link_stale_s: float = 0.1  # the RTDE timestamp must advance within this
    active_tcp_flange: tuple[float, ...] = (0.0,) * 6  # pendant's active TCP [m, rad]
    tcp_check_m: float = 0.01  # connect: |FK(q) flange - flange from the TCP pose| limit
    dry_run: bool = False  # no node publishes, nothing is sent

    def __post_init__(self) -> None:
        for name in ("twist_topic", "command_type_service", "frame_id", "node_name"):
            require(bool(getattr(self, name)), f"{name} must not be empty")
        for name in (
            "service_timeout_s",
            "stop_zero_s",
            "stop_period_s",
            "connect_timeout_s",
            "disconnect_timeout_s",
            "link_stale_s",
            "tcp_check_m",
        ):
            require(getattr(self, name) > 0, f"{name} must be > 0")
        require(len(self.p_cam_tip_m) == 3, "p_cam_tip_m needs 3 numbers [m]")
        require(len(self.active_tcp_flange) == 6, "active_tcp_flange needs 6 numbers [m, rad]")


def T_flange_cam() -> F:
    """The camera in the flange (tool0): axes of tool0, origin ``P_FLANGE_CAM_M``."""
    T = np.eye(4)
    T[:3, 3] = P_FLANGE_CAM_M
    return T


def cam_state_from_tcp(
    tcp_pose_base: ArrayLike, tcp_twist_base: ArrayLike, T_flange_tcp: ArrayLike
) -> tuple[F, F]:
    """Camera pose and twist in base from the active TCP's ([m, rad], [m/s, rad/s])."""
    T_base_cam = pose_to_T(tcp_pose_base) @ invert_T(T_flange_tcp) @ T_flange_cam()
    r_tcp_cam_base = T_base_cam[:3, 3] - np.asarray(tcp_pose_base, dtype=float)[:3]
    return T_to_pose(T_base_cam), shift_twist(tcp_twist_base, r_tcp_cam_base)


def twist_about_tip(twist_cam: ArrayLike, p_cam_tip_m: ArrayLike) -> F:
    """A camera-frame twist about the camera origin, moved to Servo's tip (camera axes)."""
    tw = np.asarray(twist_cam, dtype=float).reshape(6)
    if not np.all(np.isfinite(tw)):
        raise BridgeError(f"twist_cam must be 6 finite numbers, got {tw.tolist()}")
    return shift_twist(tw, p_cam_tip_m)


def _default_receive(host: str, timeout_s: float) -> Any:
    """ur_rtde's receive interface, after a socket check of port 30004 with a timeout."""
    (rtde_receive,) = import_ur_rtde("rtde_receive")
    try:
        socket.create_connection((host, 30004), timeout=timeout_s).close()
    except OSError as exc:
        raise BridgeError(
            f"cannot reach RTDE on {host}:30004 ({exc}): check the address and the network"
        ) from exc
    return rtde_receive.RTDEReceiveInterface(host)


class MoveItServoArm(ArmBackend):
    """Commands through MoveIt Servo, state from RTDE receive (see the module docstring).

    ``receive_factory(host, timeout_s)`` builds the RTDE receive interface (tests: a fake).
    """

    def __init__(
        self,
        host: str,
        config: MoveItServoConfig | None = None,
        receive_factory: Callable[[str, float], Any] = _default_receive,
    ) -> None:
        require_ros2()
        self.host, self.config = host, config or MoveItServoConfig()
        self._receive_factory = receive_factory
        self._r: Any = None
        self._rclpy: Any = None
        self._node: Any = None
        self._pub: Any = None
        self._msg_type: Any = None
        self._owns_context = False
        self._closed = False
        self.link = RtdeLinkMonitor(self.config.link_stale_s)
        self._T_flange_tcp = pose_to_T(self.config.active_tcp_flange)

    def connect(self) -> MoveItServoArm:
        """RTDE receive, the TCP check, then (unless dry run) the node, publisher and TWIST."""
        cfg = self.config
        self._r = _with_deadline(
            lambda: self._receive_factory(self.host, cfg.connect_timeout_s),
            cfg.connect_timeout_s,
            f"RTDE receive to {self.host}",
        )
        self.link.start(self._r)
        self._check_tcp()
        self._start_node()
        return self

    def _check_tcp(self) -> None:
        """Refuse when the pendant's active TCP is not ``active_tcp_flange`` (FK of ``q``)."""
        T_base_flange = pose_to_T(self._r.getActualTCPPose()) @ invert_T(self._T_flange_tcp)
        err_m = float(np.linalg.norm(T_base_flange[:3, 3] - fk_flange(self._r.getActualQ())[:3, 3]))
        if err_m > self.config.tcp_check_m:
            raise BridgeError(
                f"the robot's active TCP is {err_m:.3f} m from active_tcp_flange = "
                f"{list(self.config.active_tcp_flange)}: set the TCP on the pendant or the config"
            )

    def _start_node(self) -> None:
        import rclpy
        from geometry_msgs.msg import TwistStamped

        self._rclpy = rclpy
        if not rclpy.ok():
            rclpy.init()
            self._owns_context = True
        self._node = rclpy.create_node(self.config.node_name)
        if self.config.dry_run:
            return
        self._msg_type = TwistStamped
        self._pub = self._node.create_publisher(TwistStamped, self.config.twist_topic, 10)
        if self.config.switch_command_type:
            self._switch_to_twist()

    def _switch_to_twist(self) -> None:
        """Call ``command_type_service`` with TWIST; ``BridgeError`` if absent or refused."""
        from moveit_msgs.srv import ServoCommandType

        cfg, node = self.config, self._node
        client = node.create_client(ServoCommandType, cfg.command_type_service)
        if not client.wait_for_service(timeout_sec=cfg.service_timeout_s):
            raise BridgeError(
                f"MoveIt Servo's {cfg.command_type_service} (moveit_msgs/srv/ServoCommandType) "
                f"is not available after {cfg.service_timeout_s} s: start servo_node (MoveIt 2 "
                "Iron or newer), or set switch_command_type=False for a servo without it (Humble)"
            )
        request = ServoCommandType.Request()
        request.command_type = SERVO_TWIST
        future = client.call_async(request)
        self._rclpy.spin_until_future_complete(node, future, timeout_sec=cfg.service_timeout_s)
        result = future.result() if future.done() else None
        if result is None or not result.success:
            raise BridgeError(
                f"MoveIt Servo refused the switch to TWIST on {cfg.command_type_service} "
                f"({'no answer' if result is None else 'success = False'})"
            )

    def publish_twist_cam(self, twist_cam: ArrayLike) -> None:
        """One TwistStamped: ``twist_cam`` [m/s, rad/s] moved to Servo's tip, a fresh stamp."""
        if self._pub is None or self.dead_reason:
            return
        tw = twist_about_tip(twist_cam, self.config.p_cam_tip_m)
        msg = self._msg_type()
        msg.header.frame_id = self.config.frame_id
        msg.header.stamp = self._node.get_clock().now().to_msg()
        lin, ang = msg.twist.linear, msg.twist.angular
        lin.x, lin.y, lin.z, ang.x, ang.y, ang.z = (float(v) for v in tw)
        self._pub.publish(msg)

    @property
    def dead_reason(self) -> str:
        """Why the link is dead ("" while it lives)."""
        return self.link.dead_reason

    def _link_ok(self) -> bool:
        rclpy = self._rclpy
        return self.link.ok(
            (lambda: rclpy is None or rclpy.ok(), "the ROS 2 context was shut down"),
            (self._r.isConnected, "RTDE isConnected() is False"),
        )

    def read(self) -> ArmReading:
        r = self._r
        ok = self._link_ok()
        pose_base, twist_base = cam_state_from_tcp(
            r.getActualTCPPose(), r.getActualTCPSpeed(), self._T_flange_tcp
        )
        return ArmReading(
            stamp_s=float(r.getTimestamp()),
            tcp_pose_base=pose_base,
            tcp_twist_base=twist_base,
            q=np.array(r.getActualQ(), dtype=float),
            safety_mode=int(r.getSafetyMode()),
            link_ok=ok,
            program_running=ok and int(r.getRuntimeState()) == RUNTIME_PLAYING,
            link_detail=self.dead_reason,
            data_age_s=self.link.data_age_s,
        )

    def speed_l_cam(self, twist_cam: ArrayLike, tcp_pose_base: ArrayLike) -> None:
        # Servo resolves the camera frame itself: tcp_pose_base is not needed to convert.
        self.publish_twist_cam(twist_cam)

    @property
    def watchdog_period_s(self) -> float:
        return 0.1  # MoveIt Servo's default incoming_command_timeout [s]

    def kick(self) -> None:
        """Nothing to do: Servo's incoming timeout halts the arm if the bridge goes quiet."""

    def speed_stop(self) -> bool:
        if self._pub is None or not self._link_ok():
            return False
        n = max(1, round(self.config.stop_zero_s / self.config.stop_period_s))
        for _ in range(n):
            self.publish_twist_cam(np.zeros(6))
            time.sleep(self.config.stop_period_s)
        return True

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._pub is not None and self._r is not None:
            self.speed_stop()
        if self._node is not None:
            self._node.destroy_node()
        if self._owns_context:
            self._rclpy.shutdown()
        self._pub = self._node = None
        if self._r is not None:
            try:  # ur_rtde's disconnect closes the socket, then sleeps 0.5 s
                bounded(self._r.disconnect, self.config.disconnect_timeout_s, "receive disconnect")
            except (BridgeError, RuntimeError) as exc:
                self.link.kill(str(exc))


def make_moveit_arm(host: str, dry_run: bool = False) -> MoveItServoArm:
    """The ``--servo moveit`` arm for ``build_bridge``, unconnected; ``BridgeError`` if no ROS."""
    return MoveItServoArm(host, MoveItServoConfig(dry_run=dry_run))
