"""Capture-time robot driver: scan protocol, safety limits, backends (simulated, ROS 2), recorder.

Only used when recording new sessions; nothing on the analysis road imports it. The ROS 2 backend
(`Ros2Backend`: rclpy) and the frame grabber (`VideoCaptureGrabber`: OpenCV) import their third-party
modules only when constructed, so this package imports without either.
"""

from __future__ import annotations

from .backend import (
    BackendInfo,
    CapturedFrame,
    PoseSample,
    RobotBackend,
    RobotState,
    Samples,
    TruthSource,
    WrenchSample,
)
from .capture import LineResult, capture_metadata, run_capture, sweep_at
from .driver import RobotDriver
from .grabber import FrameGrabber, VideoCaptureGrabber
from .protocol import CaptureProtocol
from .recorder import Recorder
from .ros2_backend import Ros2Backend, Ros2Config
from .safety import SafetyLimits, SafetyMonitor
from .sim_backend import ForceSpike, SimBackend, SimBackendConfig

__all__ = [
    "BackendInfo",
    "CaptureProtocol",
    "CapturedFrame",
    "ForceSpike",
    "FrameGrabber",
    "LineResult",
    "PoseSample",
    "Recorder",
    "RobotBackend",
    "RobotDriver",
    "RobotState",
    "Ros2Backend",
    "Ros2Config",
    "SafetyLimits",
    "SafetyMonitor",
    "Samples",
    "SimBackend",
    "SimBackendConfig",
    "TruthSource",
    "VideoCaptureGrabber",
    "WrenchSample",
    "capture_metadata",
    "run_capture",
    "sweep_at",
]
