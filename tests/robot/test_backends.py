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


def test_ros2_tf_poll_says_what_it_skipped_and_why(caplog: pytest.LogCaptureFixture) -> None:
    from types import SimpleNamespace

    from spinefuse.robot.ros2_backend import Ros2Backend, Ros2Config

    class TfLookupError(Exception):  # stands in for tf2's LookupException
        pass

    answers: list[object] = [TfLookupError("frame lbr_link_ee does not exist")] * 3
    stamp = SimpleNamespace(sec=1, nanosec=5)
    xyz = SimpleNamespace(x=0.1, y=0.2, z=0.3)
    quat = SimpleNamespace(x=0.0, y=0.0, z=0.0, w=1.0)
    good = SimpleNamespace(
        header=SimpleNamespace(stamp=stamp), transform=SimpleNamespace(translation=xyz, rotation=quat)
    )
    answers.append(good)
    answers.append(RuntimeError("extrapolation into the future"))

    class Buffer:
        def lookup_transform(self, base: str, tip: str, when: object) -> object:
            answer = answers.pop(0)
            if isinstance(answer, Exception):
                raise answer
            return answer

    backend = Ros2Backend.__new__(Ros2Backend)  # the callbacks alone: no ROS 2 here
    backend.config = Ros2Config(base_frame="lbr_link_0", tip_frame="lbr_link_ee")
    backend._tf_buffer = Buffer()
    backend._rclpy_time = SimpleNamespace(Time=lambda: 0)
    backend._tf_misses, backend._tf_miss_reason = 0, None
    backend._poses, backend._last_pose, backend._prev_pose = [], None, None
    backend._now = lambda: 0  # type: ignore[method-assign]
    with caplog.at_level("INFO", logger="spinefuse"):
        for _ in range(5):
            backend._poll_tf()
    messages = [(r.levelname, r.getMessage()) for r in caplog.records]
    assert messages == [
        (
            "INFO",
            "ros2 backend: no pose from tf lbr_link_0 -> lbr_link_ee (TfLookupError: frame lbr_link_ee does "
            "not exist); poll skipped, the lookup retried",
        ),
        ("INFO", "ros2 backend: tf lbr_link_0 -> lbr_link_ee available after 3 skipped poll(s)"),
        (
            "WARNING",
            "ros2 backend: no pose from tf lbr_link_0 -> lbr_link_ee (RuntimeError: extrapolation into the "
            "future); poll skipped, the lookup retried",
        ),
    ]
    assert len(backend._poses) == 1 and backend._poses[0].t_ns == 1_000_000_005
