"""Message encodings and custom types: ros1 and JSON MCAP, ROS 1 bags and ROS 2 bags with embedded types.

The custom types (iiwa_stack's current CartesianPose/CartesianWrench, and an unknown type holding a Wrench)
are defined only inside the recordings, as a lab's own messages would be. The older iiwa layouts, lbr_fri_idl
and nested wrappers are in test_structure.py.
"""

from __future__ import annotations

import base64
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from spinefuse.io import OpenOptions, open_session

IIWA_POSE = """geometry_msgs/PoseStamped poseStamped
RedundancyInformation redundancy
================================================================================
MSG: iiwa_msgs/RedundancyInformation
float64 e1
int32 status
int32 turn
"""
IIWA_WRENCH = """std_msgs/Header header
geometry_msgs/Wrench wrench
geometry_msgs/Wrench inaccuracy
"""
PROBE_STATE = """std_msgs/Header header
string mode
geometry_msgs/Wrench contact
"""
T0 = 1_700_000_000_000_000_000
N = 40


def _ros2_store() -> Any:
    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(IIWA_POSE, "iiwa_msgs/msg/CartesianPose"))
    store.register(get_types_from_msg(IIWA_WRENCH, "iiwa_msgs/msg/CartesianWrench"))
    store.register(get_types_from_msg(PROBE_STATE, "lab_msgs/msg/ProbeState"))
    return store


def _ros1_store() -> Any:
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(
        get_types_from_msg(IIWA_POSE.replace("std_msgs/Header", "Header"), "iiwa_msgs/msg/CartesianPose")
    )
    store.register(
        get_types_from_msg(IIWA_WRENCH.replace("std_msgs/Header", "Header"), "iiwa_msgs/msg/CartesianWrench")
    )
    return store


def _expected() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = T0 + np.arange(N, dtype=np.int64) * 10_000_000
    y = np.linspace(0.0, 0.1, N)
    force = np.c_[np.zeros(N), np.sin(np.arange(N) / 5.0), np.full(N, -12.0)]
    return t, y, force


def _messages(store: Any, ros1: bool) -> list[tuple[str, str, int, Any]]:
    """(topic, msgtype, log time, message) for an iiwa pose and wrench stream."""
    types = store.types
    t, y, force = _expected()
    out = []
    for i in range(N):
        sec, nsec = divmod(int(t[i]), 1_000_000_000)
        if ros1:
            header = types["std_msgs/msg/Header"](
                seq=i,
                stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                frame_id="iiwa_link_0",
            )
        else:
            header = types["std_msgs/msg/Header"](
                stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id="iiwa_link_0"
            )
        point = types["geometry_msgs/msg/Point"](x=0.5, y=float(y[i]), z=0.2)
        quat = types["geometry_msgs/msg/Quaternion"](x=0.0, y=1.0, z=0.0, w=0.0)
        stamped = types["geometry_msgs/msg/PoseStamped"](
            header=header, pose=types["geometry_msgs/msg/Pose"](position=point, orientation=quat)
        )
        red = types["iiwa_msgs/msg/RedundancyInformation"](status=2, turn=10, e1=0.1)
        out.append(
            (
                "/iiwa/state/CartesianPose",
                "iiwa_msgs/msg/CartesianPose",
                int(t[i]),
                types["iiwa_msgs/msg/CartesianPose"](poseStamped=stamped, redundancy=red),
            )
        )
        vec = types["geometry_msgs/msg/Vector3"]
        wrench = types["geometry_msgs/msg/Wrench"](
            force=vec(x=force[i, 0], y=force[i, 1], z=force[i, 2]), torque=vec(x=0.0, y=0.0, z=0.0)
        )
        q = types["geometry_msgs/msg/Wrench"](
            force=vec(x=0.5, y=0.5, z=0.5), torque=vec(x=0.01, y=0.01, z=0.01)
        )
        out.append(
            (
                "/iiwa/state/CartesianWrench",
                "iiwa_msgs/msg/CartesianWrench",
                int(t[i]) + 1000,
                types["iiwa_msgs/msg/CartesianWrench"](header=header, wrench=wrench, inaccuracy=q),
            )
        )
    return out


def _check_iiwa(session: Any) -> None:
    t, y, force = _expected()
    roles = {r.role: r.topic for r in session.roles}
    assert roles["pose"] == "/iiwa/state/CartesianPose"
    assert roles["wrench"] == "/iiwa/state/CartesianWrench"
    assert len(session.pose) == N and len(session.wrench) == N
    np.testing.assert_allclose(session.pose.position_m[:, 1], y)
    np.testing.assert_allclose(session.pose.orientation_xyzw[0], [0.0, 1.0, 0.0, 0.0])
    np.testing.assert_allclose(session.wrench.force_n, force)
    np.testing.assert_array_equal(session.wrench.t_ns, t + 1000)
    assert session.wrench.frame_id == "iiwa_link_0"
    assert session.pose.frame_id == "iiwa_link_0"


def _mcap(
    path: Path,
    profile: str,
    schema_encoding: str,
    message_encoding: str,
    items: list[tuple[str, str, bytes, str]],
    times: list[int],
) -> None:
    from mcap.writer import Writer

    with path.open("wb") as f:
        writer = Writer(f)
        writer.start(profile=profile)
        channels: dict[str, int] = {}
        for (topic, msgtype, payload, schema_text), t in zip(items, times, strict=True):
            if topic not in channels:
                sid = writer.register_schema(msgtype, schema_encoding, schema_text.encode())
                channels[topic] = writer.register_channel(topic, message_encoding, sid)
            writer.add_message(channels[topic], log_time=t, data=payload, publish_time=t)
        writer.finish()


def _iiwa_mcap(path: Path, *, ros1: bool) -> Path:
    """An MCAP of the custom iiwa messages, ROS 1 encoded (`ros1`) or CDR (ROS 2), with their definitions."""
    store = _ros1_store() if ros1 else _ros2_store()
    msgs = _messages(store, ros1=ros1)
    defs = {
        name: store.generate_msgdef(name, ros_version=1 if ros1 else 2)[0]
        for name in ("iiwa_msgs/msg/CartesianPose", "iiwa_msgs/msg/CartesianWrench")
    }
    serialize = store.serialize_ros1 if ros1 else store.serialize_cdr
    items = [
        (topic, msgtype, bytes(serialize(msg, msgtype)), defs[msgtype]) for topic, msgtype, _, msg in msgs
    ]
    profile, schema_encoding, message_encoding = (
        ("ros1", "ros1msg", "ros1") if ros1 else ("ros2", "ros2msg", "cdr")
    )
    _mcap(path, profile, schema_encoding, message_encoding, items, [t for _, _, t, _ in msgs])
    return path


def test_ros1_encoded_mcap_with_custom_iiwa_types(tmp_path: Path) -> None:
    _check_iiwa(open_session(_iiwa_mcap(tmp_path / "ros1.mcap", ros1=True)))


def test_ros2_mcap_with_custom_iiwa_types(tmp_path: Path) -> None:
    _check_iiwa(open_session(_iiwa_mcap(tmp_path / "ros2.mcap", ros1=False)))


def test_ros1_bag_with_custom_types(tmp_path: Path) -> None:
    from rosbags.rosbag1 import Writer

    store = _ros1_store()
    path = tmp_path / "iiwa.bag"
    with Writer(path) as writer:
        conns: dict[str, Any] = {}
        for topic, msgtype, t, msg in _messages(store, ros1=True):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(conns[topic], t, store.serialize_ros1(msg, msgtype))
    session = open_session(path)
    assert session.format == "rosbag1"
    _check_iiwa(session)


def test_ros2_sqlite_bag_with_custom_types_and_header_time(tmp_path: Path) -> None:
    from rosbags.rosbag2 import Writer

    store = _ros2_store()
    path = tmp_path / "bag"
    with Writer(path, version=9) as writer:
        conns: dict[str, Any] = {}
        for topic, msgtype, t, msg in _messages(store, ros1=False):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(conns[topic], t + 5_000_000, store.serialize_cdr(msg, msgtype))
    session = open_session(path, OpenOptions(time_base="header"))
    assert session.format == "rosbag2" and session.time_base == "header"
    t, _, _ = _expected()
    np.testing.assert_array_equal(session.pose.t_ns, t)  # header stamps, not the +5 ms log times
    log = open_session(path)
    np.testing.assert_array_equal(log.pose.t_ns, t + 5_000_000)


def test_unknown_type_holding_a_wrench_is_found_generically(tmp_path: Path) -> None:
    store = _ros2_store()
    types = store.types
    text = store.generate_msgdef("lab_msgs/msg/ProbeState", ros_version=2)[0]
    items, times = [], []
    for i in range(10):
        vec = types["geometry_msgs/msg/Vector3"]
        msg = types["lab_msgs/msg/ProbeState"](
            header=types["std_msgs/msg/Header"](
                stamp=types["builtin_interfaces/msg/Time"](sec=i, nanosec=0), frame_id="ft"
            ),
            mode="scan",
            contact=types["geometry_msgs/msg/Wrench"](
                force=vec(x=0.0, y=float(i), z=-10.0), torque=vec(x=0.0, y=0.0, z=0.0)
            ),
        )
        items.append(
            (
                "/probe/state",
                "lab_msgs/msg/ProbeState",
                bytes(store.serialize_cdr(msg, "lab_msgs/msg/ProbeState")),
                text,
            )
        )
        times.append(i * 1_000_000_000)
    path = tmp_path / "lab.mcap"
    _mcap(path, "ros2", "ros2msg", "cdr", items, times)
    session = open_session(path)
    assert session.wrench is not None
    np.testing.assert_allclose(session.wrench.force_n[:, 1], np.arange(10.0))
    assert next(r for r in session.roles if r.role == "wrench").topic == "/probe/state"


def test_json_encoded_mcap(tmp_path: Path) -> None:
    items, times = [], []
    for i in range(5):
        header = {"stamp": {"sec": 100 + i, "nanosec": 0}, "frame_id": "base"}
        pose = {
            "header": header,
            "pose": {
                "position": {"x": 0.0, "y": 0.01 * i, "z": 0.3},
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
            },
        }
        wrench = {
            "header": header,
            "wrench": {
                "force": {"x": 0.0, "y": 0.5 * i, "z": -10.0},
                "torque": {"x": 0.0, "y": 0.0, "z": 0.0},
            },
        }
        pixels = bytes(range(i, i + 6))
        image = {
            "header": header,
            "height": 2,
            "width": 3,
            "encoding": "mono8",
            "is_bigendian": 0,
            "step": 3,
            "data": base64.b64encode(pixels).decode(),
        }
        for topic, msgtype, doc in (
            ("/pose", "geometry_msgs/msg/PoseStamped", pose),
            ("/wrench", "geometry_msgs/msg/WrenchStamped", wrench),
            ("/image", "sensor_msgs/msg/Image", image),
        ):
            items.append((topic, msgtype, json.dumps(doc).encode(), "{}"))
            times.append(i * 1_000_000_000)
    path = tmp_path / "json.mcap"
    _mcap(path, "", "jsonschema", "json", items, times)
    session = open_session(path, OpenOptions(time_base="header"))
    np.testing.assert_allclose(session.pose.position_m[:, 1], 0.01 * np.arange(5))
    np.testing.assert_allclose(session.wrench.force_n[:, 1], 0.5 * np.arange(5))
    np.testing.assert_array_equal(session.wrench.t_ns, (100 + np.arange(5)) * 1_000_000_000)
    assert session.frames is not None and len(session.frames) == 5
    np.testing.assert_array_equal(session.frames[4].image, np.arange(4, 10, dtype=np.uint8).reshape(2, 3))


@pytest.mark.parametrize("encoding, dtype, channels", [("mono16", np.uint16, 1), ("bgr8", np.uint8, 3)])
def test_raw_image_encodings(encoding: str, dtype: type, channels: int) -> None:
    from types import SimpleNamespace

    from spinefuse.io.ros import image_from_message

    pixels = np.arange(2 * 3 * channels, dtype=dtype).reshape((2, 3, channels) if channels > 1 else (2, 3))
    step = 3 * channels * np.dtype(dtype).itemsize + 2  # padded rows
    rows = np.zeros((2, step), dtype=np.uint8)
    rows[:, : step - 2] = pixels.astype(np.dtype(dtype).newbyteorder(">")).view(np.uint8).reshape(2, -1)
    msg = SimpleNamespace(
        height=2, width=3, encoding=encoding, is_bigendian=1, step=step, data=rows.reshape(-1)
    )
    image = image_from_message(msg, "sensor_msgs/msg/Image")
    expected = pixels[..., ::-1] if encoding == "bgr8" else pixels
    np.testing.assert_array_equal(image, expected)
    assert image.dtype == dtype
