"""A backend for a KUKA LBR driven by lbr_fri_ros2_stack (ROS 2): twist commands out, pose and F/T in.

Topics (all configurable in `Ros2Config`; defaults for the stack's `lbr` namespace):

* twist command, published: `/lbr/command/twist` (`geometry_msgs/msg/Twist`); lbr_ros2_control's
  `TwistController` subscribes to `command/twist` in the robot's namespace;
* probe pose, subscribed: `/lbr/state/pose` (`geometry_msgs/msg/PoseStamped`, the probe in the base frame);
  with `pose_topic=None` the pose is looked up in tf instead (`base_frame` → `tip_frame`, by default
  `lbr_link_0` → `lbr_link_ee`);
* wrench, subscribed: `/lbr/force_torque_broadcaster/wrench` (`geometry_msgs/msg/WrenchStamped`, the stack's
  estimated external wrench); for an external F/T sensor (the paper's Schunk FTD-Gamma) name its topic,
  e.g. `/ft_sensor/wrench`.

Twists are sent in the base frame: set the TwistController's `twist_in_tip_frame: false`, or set
`twist_in_tip_frame=True` here and the backend rotates them into the tip frame with the latest pose. The
controller's own `timeout` (0.2 s) zeroes a stale twist: a second line of defence behind the driver's
watchdog, which stays in charge. The contact force along the probe axis is
`contact_sign × force[contact_axis]` of the wrench (default −F_z: the sensor reports the force of the patient
on the probe, z into the patient).

Frames come from a `FrameGrabber` (`VideoCaptureGrabber`: OpenCV). `rclpy`, the message packages and tf2
are imported when the backend is created, so `spinefuse` imports without ROS; without them the constructor
raises a ConfigError that says so.
"""

from __future__ import annotations

import importlib
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from ..arrays import FloatArray
from ..config import Config
from ..errors import ConfigError
from ..log import logger
from .backend import BackendInfo, CapturedFrame, PoseSample, RobotState, Samples, WrenchSample
from .grabber import FrameGrabber


@dataclass(frozen=True)
class Ros2Config(Config):
    """Node, topics and frames of the ROS 2 backend (see the module docstring for the defaults)."""

    node_name: str = "spinefuse_capture"
    twist_topic: str = "/lbr/command/twist"
    twist_in_tip_frame: bool = False
    pose_topic: str | None = "/lbr/state/pose"
    base_frame: str = "lbr_link_0"
    tip_frame: str = "lbr_link_ee"
    wrench_topic: str = "/lbr/force_torque_broadcaster/wrench"
    contact_axis: int = 2
    contact_sign: float = -1.0
    qos_depth: int = 100
    startup_timeout_s: float = 5.0
    """How long to wait for the first pose and wrench before giving up."""
    robot_model: str = "KUKA LBR iiwa 7 R800"
    controller: str = "lbr_fri_ros2_stack TwistController, z admittance force control in spinefuse.robot"
    sensor_model: str = "lbr_fri_ros2_stack estimated external wrench"
    sensor_frame_id: str = "lbr_link_ee"
    probe: dict[str, Any] = field(
        default_factory=lambda: {"type": "linear", "orientation": "transverse", "depth_mm": 40.0}
    )


def _require(module: str) -> Any:
    try:
        return importlib.import_module(module)
    except ImportError:
        raise ConfigError(
            f"the ros2 backend needs the ROS 2 Python module {module!r}, which cannot be imported: source a "
            "ROS 2 installation (e.g. `source /opt/ros/humble/setup.bash`) with lbr_fri_ros2_stack, or use "
            "the sim backend"
        ) from None


def _stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class Ros2Backend:
    """A `RobotBackend` over ROS 2 topics of lbr_fri_ros2_stack (see the module docstring)."""

    def __init__(self, config: Ros2Config | None = None, *, grabber: FrameGrabber | None = None) -> None:
        self.config = cfg = config or Ros2Config()
        if cfg.contact_axis not in (0, 1, 2) or cfg.contact_sign not in (-1.0, 1.0):
            raise ConfigError("contact_axis must be 0, 1 or 2 and contact_sign -1 or +1")
        self._rclpy = _require("rclpy")
        self._rclpy_time = _require("rclpy.time")
        geometry = _require("geometry_msgs.msg")
        self._twist_type = geometry.Twist
        self._owns_context = False
        if not self._rclpy.ok():
            self._rclpy.init()
            self._owns_context = True
        self._node = self._rclpy.create_node(cfg.node_name)
        self._publisher = self._node.create_publisher(geometry.Twist, cfg.twist_topic, 10)
        self._poses: list[PoseSample] = []
        self._wrenches: list[WrenchSample] = []
        self._last_pose: PoseSample | None = None
        self._prev_pose: PoseSample | None = None
        self._last_wrench: WrenchSample | None = None
        self._tf_buffer: Any = None
        self._tf_misses = 0
        self._tf_miss_reason: str | None = None
        if cfg.pose_topic is not None:
            self._node.create_subscription(geometry.PoseStamped, cfg.pose_topic, self._on_pose, cfg.qos_depth)
        else:
            tf2_ros = _require("tf2_ros")
            self._tf_buffer = tf2_ros.Buffer()
            self._tf_listener = tf2_ros.TransformListener(self._tf_buffer, self._node)
        self._node.create_subscription(
            geometry.WrenchStamped, cfg.wrench_topic, self._on_wrench, cfg.qos_depth
        )
        self._grabber = grabber
        deadline = time.monotonic() + cfg.startup_timeout_s
        while (self._last_pose is None or self._last_wrench is None) and time.monotonic() < deadline:
            self.wait(0.05)
        if self._last_pose is None or self._last_wrench is None:
            missing = " and ".join(
                name
                for name, got in (
                    (
                        f"pose ({cfg.pose_topic or f'tf {cfg.base_frame} -> {cfg.tip_frame}'})",
                        self._last_pose,
                    ),
                    (f"wrench ({cfg.wrench_topic})", self._last_wrench),
                )
                if got is None
            )
            self.close()
            raise ConfigError(
                f"no {missing} within {cfg.startup_timeout_s:g} s: is lbr_fri_ros2_stack running, with the "
                "topic names given?"
            )

    # ------------------------------------------------------------------ callbacks
    def _now(self) -> int:
        return int(self._node.get_clock().now().nanoseconds)

    def _add_pose(self, t_ns: int, position: Any, orientation: Any) -> None:
        sample = PoseSample(
            t_ns,
            self._now(),
            (float(position.x), float(position.y), float(position.z)),
            (float(orientation.x), float(orientation.y), float(orientation.z), float(orientation.w)),
        )
        self._prev_pose, self._last_pose = self._last_pose, sample
        self._poses.append(sample)

    def _on_pose(self, msg: Any) -> None:
        self._add_pose(_stamp_ns(msg.header.stamp), msg.pose.position, msg.pose.orientation)

    def _on_wrench(self, msg: Any) -> None:
        f, tau = msg.wrench.force, msg.wrench.torque
        sample = WrenchSample(
            _stamp_ns(msg.header.stamp),
            self._now(),
            (float(f.x), float(f.y), float(f.z)),
            (float(tau.x), float(tau.y), float(tau.z)),
        )
        self._last_wrench = sample
        self._wrenches.append(sample)

    def _poll_tf(self) -> None:
        if self._tf_buffer is None:
            return
        cfg = self.config
        try:
            tf = self._tf_buffer.lookup_transform(cfg.base_frame, cfg.tip_frame, self._rclpy_time.Time())
        except Exception as exc:  # tf2 raises several lookup exception types (not yet available, no path)
            self._tf_misses += 1
            why = f"{type(exc).__name__}: {exc}"
            if why != self._tf_miss_reason:  # each new reason once, not at every poll
                self._tf_miss_reason = why
                logger.log(
                    logging.INFO if self._last_pose is None else logging.WARNING,  # startup vs lost mid-scan
                    "ros2 backend: no pose from tf %s -> %s (%s); poll skipped, the lookup retried",
                    cfg.base_frame,
                    cfg.tip_frame,
                    why,
                )
            return
        if self._tf_misses:
            logger.info(
                "ros2 backend: tf %s -> %s available after %d skipped poll(s)",
                cfg.base_frame,
                cfg.tip_frame,
                self._tf_misses,
            )
            self._tf_misses, self._tf_miss_reason = 0, None
        t_ns = _stamp_ns(tf.header.stamp)
        if self._last_pose is None or t_ns > self._last_pose.t_ns:
            self._add_pose(t_ns, tf.transform.translation, tf.transform.rotation)

    def attach_grabber(self, grabber: FrameGrabber) -> None:
        """Use `grabber` for the frames (closing the previous one, if any)."""
        if self._grabber is not None:
            self._grabber.close()
        self._grabber = grabber

    # ------------------------------------------------------------------ RobotBackend
    @property
    def info(self) -> BackendInfo:
        cfg = self.config
        return BackendInfo(
            name="ros2",
            robot_model=cfg.robot_model,
            controller=cfg.controller,
            sensor_model=cfg.sensor_model,
            base_frame_id=cfg.base_frame,
            sensor_frame_id=cfg.sensor_frame_id,
            probe=dict(cfg.probe),
            simulated=False,
        )

    def now_ns(self) -> int:
        return self._now()

    def state(self) -> RobotState:
        pose, wrench = self._last_pose, self._last_wrench
        if pose is None or wrench is None:
            raise ConfigError("no pose or wrench received yet from lbr_fri_ros2_stack")
        velocity = np.zeros(3)
        prev = self._prev_pose
        if prev is not None and pose.t_ns > prev.t_ns:
            velocity = (np.asarray(pose.position_m) - np.asarray(prev.position_m)) / (
                (pose.t_ns - prev.t_ns) / 1e9
            )
        force = np.asarray(wrench.force_n, dtype=np.float64)
        return RobotState(
            t_ns=max(pose.t_ns, wrench.t_ns),
            position_m=np.asarray(pose.position_m, dtype=np.float64),
            orientation_xyzw=np.asarray(pose.orientation_xyzw, dtype=np.float64),
            force_n=force,
            torque_nm=np.asarray(wrench.torque_nm, dtype=np.float64),
            velocity_m_s=velocity,
            contact_force_n=float(self.config.contact_sign * force[self.config.contact_axis]),
        )

    def samples(self) -> Samples:
        out = Samples(self._poses, self._wrenches)
        self._poses, self._wrenches = [], []
        return out

    def frames(self) -> Sequence[CapturedFrame]:
        return self._grabber.poll() if self._grabber is not None else []

    def command_twist(self, linear_m_s: FloatArray, angular_rad_s: FloatArray) -> None:
        v = np.asarray(linear_m_s, dtype=np.float64).reshape(3)
        w = np.asarray(angular_rad_s, dtype=np.float64).reshape(3)
        if self.config.twist_in_tip_frame and self._last_pose is not None:
            to_tip = Rotation.from_quat(self._last_pose.orientation_xyzw).inv()
            v, w = to_tip.apply(v), to_tip.apply(w)
        self._publish(v, w)

    def _publish(self, v: FloatArray, w: FloatArray) -> None:
        msg = self._twist_type()
        msg.linear.x, msg.linear.y, msg.linear.z = (float(c) for c in v)
        msg.angular.x, msg.angular.y, msg.angular.z = (float(c) for c in w)
        self._publisher.publish(msg)

    def stop(self) -> None:
        for _ in range(3):  # a zero twist, repeated in case one is lost
            self._publish(np.zeros(3), np.zeros(3))

    def wait(self, duration_s: float) -> None:
        deadline = time.monotonic() + max(0.0, float(duration_s))
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            self._rclpy.spin_once(self._node, timeout_sec=min(remaining, 0.005))
            self._poll_tf()

    def close(self) -> None:
        try:
            self.stop()
        finally:
            if self._grabber is not None:
                self._grabber.close()
            self._node.destroy_node()
            if self._owns_context:
                self._rclpy.shutdown()
