"""Backends without their optional dependencies: a clear ConfigError, and the package still imports."""

from __future__ import annotations

import sys

import pytest

from spinefuse.errors import ConfigError
from spinefuse.robot import RobotBackend, SimBackend


def test_the_ros2_backend_without_rclpy_is_a_config_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "rclpy", None)  # as if ROS 2 were not installed (it is not, here)
    from spinefuse.robot.ros2_backend import Ros2Backend, Ros2Config

    with pytest.raises(ConfigError) as info:
        Ros2Backend(Ros2Config(twist_topic="/lbr/command/twist"))
    message = str(info.value)
    assert "rclpy" in message and "ROS 2" in message and "sim backend" in message


def test_the_frame_grabber_without_opencv_is_a_config_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "cv2", None)
    from spinefuse.robot.grabber import VideoCaptureGrabber

    with pytest.raises(ConfigError, match=r"needs OpenCV.*pip install opencv-python-headless"):
        VideoCaptureGrabber(0)


def test_the_sim_backend_is_a_robot_backend() -> None:
    sim = SimBackend.for_bmi(22.0, seed=1)
    assert isinstance(sim, RobotBackend)
    assert sim.info.simulated and sim.info.subject is not None and sim.info.subject["bmi"] == 22.0
