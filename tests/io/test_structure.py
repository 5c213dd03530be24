"""Decoding by structure: iiwa_msgs layouts, lbr_fri_idl messages and an unknown wrapper, without a mapping.

The iiwa_msgs definitions are the ones in IFL-CAMP/iiwa_stack's history: `CartesianWrench` was
`geometry_msgs/WrenchStamped wrench` (2015) and became `Header header, geometry_msgs/Wrench wrench,
geometry_msgs/Wrench inaccuracy` (2019); `CartesianPose` held `geometry_msgs/PoseStamped pose` (2018) and then
`geometry_msgs/PoseStamped poseStamped` (2019). The lbr_fri_idl definitions are lbr-stack/lbr_fri_idl's.
Each recording is written here with the type defined only inside it, as a lab's own messages would be.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from spinefuse.io import OpenOptions, open_session
from spinefuse.io.ros import MessageDecoder, RawTopic, batch_offset, decode_vectors, role_specs
from spinefuse.io.structure import find_candidates, name_hint, words

REDUNDANCY = """
================================================================================
MSG: iiwa_msgs/RedundancyInformation
float64 e1
int32 status
int32 turn
"""
IIWA = {
    "wrench_2015": ("iiwa_msgs/msg/CartesianWrench", "geometry_msgs/WrenchStamped wrench\n"),
    "wrench_2019": (
        "iiwa_msgs/msg/CartesianWrench",
        "# Cartesian Wrench\nstd_msgs/Header header\n"
        "geometry_msgs/Wrench wrench\ngeometry_msgs/Wrench inaccuracy\n",
    ),
    "pose_2018": (
        "iiwa_msgs/msg/CartesianPose",
        "# Target Pose\ngeometry_msgs/PoseStamped pose\nRedundancyInformation redundancy\n" + REDUNDANCY,
    ),
    "pose_2019": (
        "iiwa_msgs/msg/CartesianPose",
        "geometry_msgs/PoseStamped poseStamped\nRedundancyInformation redundancy\n" + REDUNDANCY,
    ),
}
PROBE_STATE = """std_msgs/Header header
float64 force_x
float64 force_y
float64 force_z
float64[6] wrench_raw
ProbeReading reading
string mode
================================================================================
MSG: lab_msgs/ProbeReading
float64 pressure_kpa
geometry_msgs/PoseStamped commanded_pose
geometry_msgs/PoseStamped pose
geometry_msgs/WrenchStamped contact
"""
LBR_STATE = """float64 sample_time
int8 session_state
int8 connection_quality
int8 safety_state
int8 operation_mode
int8 drive_state
int8 client_command_mode
int8 overlay_type
int8 control_mode
uint32 time_stamp_sec
uint32 time_stamp_nano_sec
float64[7] measured_joint_position
float64[7] commanded_joint_position
float64[7] measured_torque
float64[7] commanded_torque
float64[7] external_torque
float64[7] ipo_joint_position
float64 tracking_performance
"""
LBR_WRENCH_COMMAND = "float64[7] joint_position\nfloat64[6] wrench\n"
LBR_COMMAND = "float64[7] joint_position\nfloat64[7] torque\nfloat64[6] wrench\n"

T0 = 1_700_000_000_000_000_000
N = 30
CONTAINERS = ("bag1", "mcap_cdr", "mcap_ros1", "bag2")


def _store(ros1: bool, defs: dict[str, str]) -> Any:
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    for name, text in defs.items():
        if ros1:
            text = text.replace("std_msgs/Header", "Header")
        store.register(get_types_from_msg(text, name))
    return store


def _write(container: str, path: Path, store: Any, messages: list[tuple[str, str, int, Any]]) -> Path:
    """Write (topic, msgtype, log time, message) to a ROS 1 bag, an MCAP (CDR or ROS 1) or a ROS 2 bag."""
    ros1 = container in ("bag1", "mcap_ros1")
    serialize = store.serialize_ros1 if ros1 else store.serialize_cdr
    if container == "bag1" or container == "bag2":
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import Writer as Writer2

        writer: Any = Writer1(path) if container == "bag1" else Writer2(path, version=9)
        with writer:
            conns: dict[str, Any] = {}
            for topic, msgtype, t, msg in messages:
                if topic not in conns:
                    conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
                writer.write(conns[topic], t, bytes(serialize(msg, msgtype)))
        return path
    from mcap.writer import Writer

    with path.open("wb") as f:
        mcap = Writer(f)
        mcap.start(profile="ros1" if ros1 else "ros2")
        channels: dict[str, int] = {}
        for topic, msgtype, t, msg in messages:
            if topic not in channels:
                text = store.generate_msgdef(msgtype, ros_version=1 if ros1 else 2)[0]
                sid = mcap.register_schema(msgtype, "ros1msg" if ros1 else "ros2msg", text.encode())
                channels[topic] = mcap.register_channel(topic, "ros1" if ros1 else "cdr", sid)
            mcap.add_message(channels[topic], log_time=t, data=bytes(serialize(msg, msgtype)), publish_time=t)
        mcap.finish()
    return path


def _suffix(container: str) -> str:
    return {"bag1": ".bag", "mcap_cdr": ".mcap", "mcap_ros1": ".mcap", "bag2": ""}[container]


class _Build:
    """Message constructors for one typestore (ROS 1 headers carry a seq)."""

    def __init__(self, store: Any, ros1: bool) -> None:
        self.types, self.ros1 = store.types, ros1

    def header(self, t_ns: int, frame_id: str) -> Any:
        sec, nsec = divmod(t_ns, 1_000_000_000)
        stamp = self.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
        if self.ros1:
            return self.types["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame_id)
        return self.types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def pose(self, position: Any, quat: Any) -> Any:
        t = self.types
        return t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=position[0], y=position[1], z=position[2]),
            orientation=t["geometry_msgs/msg/Quaternion"](x=quat[0], y=quat[1], z=quat[2], w=quat[3]),
        )

    def pose_stamped(self, t_ns: int, frame_id: str, position: Any, quat: Any) -> Any:
        return self.types["geometry_msgs/msg/PoseStamped"](
            header=self.header(t_ns, frame_id), pose=self.pose(position, quat)
        )

    def wrench(self, force: Any, torque: Any) -> Any:
        vec = self.types["geometry_msgs/msg/Vector3"]
        return self.types["geometry_msgs/msg/Wrench"](
            force=vec(x=force[0], y=force[1], z=force[2]), torque=vec(x=torque[0], y=torque[1], z=torque[2])
        )

    def wrench_stamped(self, t_ns: int, frame_id: str, force: Any, torque: Any) -> Any:
        return self.types["geometry_msgs/msg/WrenchStamped"](
            header=self.header(t_ns, frame_id), wrench=self.wrench(force, torque)
        )


@dataclass(frozen=True)
class Truth:
    """What was written: header stamps [ns], log-time offsets [ns], positions [m], forces and torques."""

    t_ns: np.ndarray
    pose_log_offset_ns: int
    wrench_log_offset_ns: int
    position_m: np.ndarray
    quat_xyzw: np.ndarray
    force_n: np.ndarray
    torque_nm: np.ndarray


def _truth() -> Truth:
    i = np.arange(N)
    angle = i / 40.0  # a slow rotation about z, so the orientation changes from sample to sample
    return Truth(
        t_ns=T0 + i.astype(np.int64) * 10_000_000,
        pose_log_offset_ns=3_000_000,
        wrench_log_offset_ns=1_000,
        position_m=np.c_[np.full(N, 0.5), np.linspace(0.0, 0.12, N), 0.2 + 0.001 * np.sin(i)],
        quat_xyzw=np.c_[np.zeros(N), np.zeros(N), np.sin(angle / 2), np.cos(angle / 2)],
        force_n=np.c_[0.1 * i, np.sin(i / 5.0), -10.0 - 0.05 * i],
        torque_nm=np.c_[0.01 * i, -0.02 * i, np.full(N, 0.003)],
    )


def _iiwa_messages(
    store: Any, ros1: bool, wrench_layout: str, pose_layout: str
) -> list[tuple[str, str, int, Any]]:
    truth, build, types = _truth(), _Build(store, ros1), store.types
    out = []
    for k in range(N):
        t = int(truth.t_ns[k])
        stamped = build.pose_stamped(t, "iiwa_link_0", truth.position_m[k], truth.quat_xyzw[k])
        red = types["iiwa_msgs/msg/RedundancyInformation"](e1=0.3, status=2, turn=10)
        field = "pose" if pose_layout == "pose_2018" else "poseStamped"
        pose = types["iiwa_msgs/msg/CartesianPose"](**{field: stamped, "redundancy": red})
        out.append(
            ("/iiwa/state/CartesianPose", "iiwa_msgs/msg/CartesianPose", t + truth.pose_log_offset_ns, pose)
        )
        if wrench_layout == "wrench_2015":
            inner = build.wrench_stamped(t, "iiwa_link_ee", truth.force_n[k], truth.torque_nm[k])
            wrench = types["iiwa_msgs/msg/CartesianWrench"](wrench=inner)
        else:
            wrench = types["iiwa_msgs/msg/CartesianWrench"](
                header=build.header(t, "iiwa_link_ee"),
                wrench=build.wrench(truth.force_n[k], truth.torque_nm[k]),
                inaccuracy=build.wrench([99.0, 98.0, 97.0], [9.0, 8.0, 7.0]),
            )
        out.append(
            (
                "/iiwa/state/CartesianWrench",
                "iiwa_msgs/msg/CartesianWrench",
                t + truth.wrench_log_offset_ns,
                wrench,
            )
        )
    return out


LAYOUTS = [("wrench_2015", "pose_2018"), ("wrench_2019", "pose_2019")]


@pytest.mark.parametrize("container", CONTAINERS)
@pytest.mark.parametrize(("wrench_layout", "pose_layout"), LAYOUTS)
def test_iiwa_layouts_read_without_a_mapping(
    tmp_path: Path, container: str, wrench_layout: str, pose_layout: str
) -> None:
    ros1 = container in ("bag1", "mcap_ros1")
    store = _store(ros1, dict([IIWA[wrench_layout], IIWA[pose_layout]]))
    messages = _iiwa_messages(store, ros1, wrench_layout, pose_layout)
    path = _write(container, tmp_path / f"iiwa{_suffix(container)}", store, messages)
    truth = _truth()
    for base in ("log", "header"):
        session = open_session(path, OpenOptions(time_base=base))
        roles = {r.role: r for r in session.roles}
        assert roles["pose"].topic == "/iiwa/state/CartesianPose"
        assert roles["wrench"].topic == "/iiwa/state/CartesianWrench"
        assert session.pose is not None and session.wrench is not None
        np.testing.assert_allclose(session.pose.position_m, truth.position_m, rtol=0, atol=1e-15)
        np.testing.assert_allclose(session.pose.orientation_xyzw, truth.quat_xyzw, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(session.wrench.force_n, truth.force_n)
        np.testing.assert_array_equal(session.wrench.torque_nm, truth.torque_nm)
        pose_offset = truth.pose_log_offset_ns if base == "log" else 0
        wrench_offset = truth.wrench_log_offset_ns if base == "log" else 0
        np.testing.assert_array_equal(session.pose.t_ns, truth.t_ns + pose_offset)
        np.testing.assert_array_equal(session.wrench.t_ns, truth.t_ns + wrench_offset)
        assert session.pose.frame_id == "iiwa_link_0"
        assert session.wrench.frame_id == "iiwa_link_ee"
        assert not [w for w in session.warnings if "header" in w]
    assert roles["wrench"].field_rule == ("name hint" if wrench_layout == "wrench_2019" else None)
    assert roles["pose"].field_rule is None
    pose_field = "pose.pose" if pose_layout == "pose_2018" else "poseStamped.pose"
    assert roles["pose"].field is not None and roles["pose"].field.startswith(pose_field + " ")
    if wrench_layout == "wrench_2015":
        assert roles["wrench"].field == "wrench.wrench (geometry_msgs/WrenchStamped wrench)"
        assert roles["wrench"].passed_over == ()
    else:
        assert roles["wrench"].field == "wrench (geometry_msgs/Wrench wrench)"
        assert roles["wrench"].passed_over == (
            "inaccuracy (geometry_msgs/Wrench): named like a command, target or error "
            "(the chosen one: neutral name)",
        )


def test_the_2019_iiwa_wrench_takes_the_message_header_and_skips_inaccuracy() -> None:
    store = _store(False, dict([IIWA["wrench_2019"]]))
    spec = role_specs("iiwa_msgs/msg/CartesianWrench", store)["wrench"]
    assert (spec.path, spec.header_path, spec.header_at_front) == ("wrench", "header", True)
    # `inaccuracy` (six float64) follows the wrench: the values end 48 bytes before the payload's end
    assert spec.value_doubles == 6 and spec.trailing == ((8, 8),) * 6
    assert batch_offset(spec, "cdr", 6) == 48 and batch_offset(spec, "ros1", 6) == 48
    early = role_specs("iiwa_msgs/msg/CartesianWrench", _store(False, dict([IIWA["wrench_2015"]])))["wrench"]
    assert (early.path, early.header_path, early.header_at_front, early.trailing) == (
        "wrench.wrench",
        "wrench.header",
        True,
        (),
    )
    pose = role_specs("iiwa_msgs/msg/CartesianPose", _store(False, dict([IIWA["pose_2019"]])))["pose"]
    assert pose.trailing == ((8, 8), (4, 4), (4, 4))  # RedundancyInformation: e1, status, turn
    assert batch_offset(pose, "cdr", 7) == 16


class _Counting(MessageDecoder):
    """A decoder that counts how many payloads it deserialises."""

    calls = 0

    def decode(self, payload: bytes | memoryview, msgtype: str) -> Any:
        self.calls += 1
        return super().decode(payload, msgtype)


BATCH_CALLS = 4
"""Deserialisations of the batch decode: the first message (frame id), then the first, middle and last
messages to check the batch against."""


def _decode_counted(store: Any, ros1: bool, msgtype: str, msgs: list[Any], role: str) -> tuple[Any, int]:
    serialize = store.serialize_ros1 if ros1 else store.serialize_cdr
    raw = RawTopic("/t", msgtype, "ros1" if ros1 else "cdr", list(range(len(msgs))))
    raw.payloads = [bytes(serialize(m, msgtype)) for m in msgs]
    decoder = _Counting(store, "ros1" if ros1 else "cdr")
    samples = decode_vectors(raw, decoder, role_specs(msgtype, store)[role])  # type: ignore[index]
    return samples, decoder.calls


@pytest.mark.parametrize("ros1", [False, True])
@pytest.mark.parametrize("layout", ["wrench_2015", "wrench_2019", "pose_2018", "pose_2019"])
def test_every_iiwa_layout_is_batch_decoded(ros1: bool, layout: str) -> None:
    wrench_layout = layout if layout.startswith("wrench") else "wrench_2019"
    pose_layout = layout if layout.startswith("pose") else "pose_2019"
    store = _store(ros1, dict([IIWA[wrench_layout], IIWA[pose_layout]]))
    kind = "Wrench" if layout.startswith("wrench") else "Pose"
    msgs = [m[3] for m in _iiwa_messages(store, ros1, wrench_layout, pose_layout) if kind in m[1]]
    samples, calls = _decode_counted(store, ros1, f"iiwa_msgs/msg/Cartesian{kind}", msgs, kind.lower())
    truth = _truth()
    expected = (
        np.c_[truth.force_n, truth.torque_nm]
        if kind == "Wrench"
        else np.c_[truth.position_m, truth.quat_xyzw]
    )
    np.testing.assert_array_equal(samples.values, expected)
    np.testing.assert_array_equal(samples.stamp_ns, truth.t_ns)
    assert calls == BATCH_CALLS


@pytest.mark.parametrize("ros1", [False, True])
def test_fixed_fields_after_the_values_are_skipped_with_cdr_alignment(ros1: bool) -> None:
    text = """std_msgs/Header header
geometry_msgs/Wrench wrench
float32[3] gains
Tail tail
================================================================================
MSG: lab_msgs/Tail
int16 code
float64 scale
"""
    store = _store(ros1, {"lab_msgs/msg/Gains": text})
    spec = role_specs("lab_msgs/msg/Gains", store)["wrench"]
    # CDR from the wrench's end: 3 × float32 → 12, int16 → 14, float64 aligned to 8 → 16 + 8 = 24
    assert batch_offset(spec, "cdr", 6) == 24 and batch_offset(spec, "ros1", 6) == 12 + 2 + 8
    build, truth, types = _Build(store, ros1), _truth(), store.types
    msgs = [
        types["lab_msgs/msg/Gains"](
            header=build.header(int(truth.t_ns[k]), "ft"),
            wrench=build.wrench(truth.force_n[k], truth.torque_nm[k]),
            gains=np.array([1.0, 2.0, 3.0], dtype=np.float32),
            tail=types["lab_msgs/msg/Tail"](code=-3, scale=1e6 + k),
        )
        for k in range(N)
    ]
    samples, calls = _decode_counted(store, ros1, "lab_msgs/msg/Gains", msgs, "wrench")
    np.testing.assert_array_equal(samples.values, np.c_[truth.force_n, truth.torque_nm])
    np.testing.assert_array_equal(samples.stamp_ns, truth.t_ns)
    assert calls == BATCH_CALLS


@pytest.mark.parametrize("ros1", [False, True])
def test_odd_and_variable_tails_and_a_late_header_are_walked_in_batch(ros1: bool) -> None:
    flagged = "std_msgs/Header header\ngeometry_msgs/Wrench wrench\nuint8 flag\n"
    late = (
        "string name\nint8[] codes\nfloat64[] weights\nstd_msgs/Header header\ngeometry_msgs/Wrench wrench\n"
        "string note\nbool ok\n"
    )
    store = _store(
        ros1,
        {"lab_msgs/msg/Flagged": flagged, "lab_msgs/msg/Late": late, "lab_msgs/msg/ProbeState": PROBE_STATE},
    )
    build, truth, types = _Build(store, ros1), _truth(), store.types
    expected = np.c_[truth.force_n, truth.torque_nm]
    msgs = [
        types["lab_msgs/msg/Flagged"](
            header=build.header(int(truth.t_ns[k]), "ft"),
            wrench=build.wrench(truth.force_n[k], truth.torque_nm[k]),
            flag=k % 2,
        )
        for k in range(N)
    ]
    # one trailing byte: CDR may pad after it, so the fixed tail is not used; the walk is
    samples, calls = _decode_counted(store, ros1, "lab_msgs/msg/Flagged", msgs, "wrench")
    np.testing.assert_array_equal(samples.values, expected)
    np.testing.assert_array_equal(samples.stamp_ns, truth.t_ns)
    assert calls == BATCH_CALLS
    # a string after the wrench (ProbeState's `mode`) and nested headers
    probe = [m[3] for m in _probe_messages(store, ros1)]
    samples, calls = _decode_counted(store, ros1, "lab_msgs/msg/ProbeState", probe, "wrench")
    np.testing.assert_array_equal(samples.values, expected)
    np.testing.assert_array_equal(samples.stamp_ns, truth.t_ns + 2_000_000)
    assert calls == BATCH_CALLS
    # the header after a string and sequences of varying lengths
    msgs = [
        types["lab_msgs/msg/Late"](
            name="probe" * (k % 4),
            codes=np.arange(k % 5, dtype=np.int8),
            weights=np.linspace(0.0, 1.0, k % 2),  # none in every other: CDR aligns only present elements
            header=build.header(int(truth.t_ns[k]), "ft"),
            wrench=build.wrench(truth.force_n[k], truth.torque_nm[k]),
            note="n" * (k % 5),
            ok=bool(k % 2),
        )
        for k in range(N)
    ]
    samples, calls = _decode_counted(store, ros1, "lab_msgs/msg/Late", msgs, "wrench")
    np.testing.assert_array_equal(samples.values, expected)
    np.testing.assert_array_equal(samples.stamp_ns, truth.t_ns)
    assert calls == BATCH_CALLS


@pytest.mark.parametrize("ros1", [False, True])
def test_a_sequence_of_messages_after_the_values_is_decoded_message_by_message(ros1: bool) -> None:
    text = "std_msgs/Header header\ngeometry_msgs/Wrench wrench\ngeometry_msgs/Point[] path\n"
    store = _store(ros1, {"lab_msgs/msg/WithPath": text})
    build, truth, types = _Build(store, ros1), _truth(), store.types
    point = types["geometry_msgs/msg/Point"]
    msgs = [
        types["lab_msgs/msg/WithPath"](
            header=build.header(int(truth.t_ns[k]), "ft"),
            wrench=build.wrench(truth.force_n[k], truth.torque_nm[k]),
            path=[point(x=1.0, y=2.0, z=float(j)) for j in range(k % 3)],
        )
        for k in range(N)
    ]
    samples, calls = _decode_counted(store, ros1, "lab_msgs/msg/WithPath", msgs, "wrench")
    np.testing.assert_array_equal(samples.values, np.c_[truth.force_n, truth.torque_nm])
    np.testing.assert_array_equal(samples.stamp_ns, truth.t_ns)
    assert calls == N + 1


def test_batch_decode_copes_with_variable_length_fields_between_header_and_values() -> None:
    text = "std_msgs/Header header\nstring note\nuint8[] blob\ngeometry_msgs/Wrench wrench\n"
    store = _store(False, {"lab_msgs/msg/Noted": text})
    build, truth = _Build(store, False), _truth()
    msgs = [
        store.types["lab_msgs/msg/Noted"](
            header=build.header(int(truth.t_ns[k]), "ft" * (k % 3 + 1)),
            note="x" * (k % 7),
            blob=np.arange(k % 5, dtype=np.uint8),
            wrench=build.wrench(truth.force_n[k], truth.torque_nm[k]),
        )
        for k in range(N)
    ]
    assert len({len(bytes(store.serialize_cdr(m, "lab_msgs/msg/Noted"))) for m in msgs}) > 1
    samples, calls = _decode_counted(store, False, "lab_msgs/msg/Noted", msgs, "wrench")
    np.testing.assert_array_equal(samples.values, np.c_[truth.force_n, truth.torque_nm])
    np.testing.assert_array_equal(samples.stamp_ns, truth.t_ns)
    assert calls == BATCH_CALLS and samples.frame_id == "ft"


def _probe_messages(store: Any, ros1: bool) -> list[tuple[str, str, int, Any]]:
    truth, build, types = _truth(), _Build(store, ros1), store.types
    out = []
    for k in range(N):
        t = int(truth.t_ns[k])
        reading = types["lab_msgs/msg/ProbeReading"](
            pressure_kpa=101.0 + k,
            commanded_pose=build.pose_stamped(t - 7_000_000, "base", [9.0, 9.0, 9.0], [0.0, 0.0, 0.0, 1.0]),
            pose=build.pose_stamped(t, "base", truth.position_m[k], truth.quat_xyzw[k]),
            contact=build.wrench_stamped(t + 2_000_000, "probe_ft", truth.force_n[k], truth.torque_nm[k]),
        )
        msg = types["lab_msgs/msg/ProbeState"](
            header=build.header(t - 5_000_000, "lab"),
            force_x=1000.0 + k,
            force_y=2000.0,
            force_z=3000.0,
            wrench_raw=np.full(6, 55.0),
            reading=reading,
            mode="scan",
        )
        out.append(("/lab/probe_state", "lab_msgs/msg/ProbeState", t + 4_000_000, msg))
    return out


@pytest.mark.parametrize("container", CONTAINERS)
def test_unknown_wrapper_fills_pose_and_wrench_from_one_topic(tmp_path: Path, container: str) -> None:
    ros1 = container in ("bag1", "mcap_ros1")
    store = _store(ros1, {"lab_msgs/msg/ProbeState": PROBE_STATE})
    path = _write(container, tmp_path / f"lab{_suffix(container)}", store, _probe_messages(store, ros1))
    truth = _truth()
    header = open_session(path, OpenOptions(time_base="header"))
    assert header.pose is not None and header.wrench is not None
    np.testing.assert_allclose(header.pose.position_m, truth.position_m, rtol=0, atol=1e-15)
    np.testing.assert_allclose(header.pose.orientation_xyzw, truth.quat_xyzw, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(header.wrench.force_n, truth.force_n)
    np.testing.assert_array_equal(header.wrench.torque_nm, truth.torque_nm)
    # each value is timed by its own header, not by the wrapper's
    np.testing.assert_array_equal(header.pose.t_ns, truth.t_ns)
    np.testing.assert_array_equal(header.wrench.t_ns, truth.t_ns + 2_000_000)
    assert header.wrench.frame_id == "probe_ft" and header.pose.frame_id == "base"
    log = open_session(path)
    assert log.pose is not None
    np.testing.assert_array_equal(log.pose.t_ns, truth.t_ns + 4_000_000)
    summary = log.summary()
    roles = {r["role"]: r for r in summary["roles"]}
    assert roles["pose"]["topic"] == roles["wrench"]["topic"] == "/lab/probe_state"
    assert roles["pose"]["field"] == "reading.pose.pose (geometry_msgs/PoseStamped reading.pose)"
    assert roles["pose"]["passed_over"] == [
        "reading.commanded_pose (geometry_msgs/PoseStamped): named like a command, target or error "
        "(the chosen one: neutral name)"
    ]
    assert roles["wrench"]["field"] == "reading.contact.wrench (geometry_msgs/WrenchStamped reading.contact)"
    assert roles["wrench"]["passed_over"] == []
    stream = next(s for s in summary["streams"] if s["topic"] == "/lab/probe_state")
    assert stream["role"] == "pose" and stream["roles"] == ["pose", "wrench"]
    assert log.stream("wrench") is not None and log.stream("wrench").topic == "/lab/probe_state"


def test_rule_prefers_measured_then_shallow_then_first_in_definition() -> None:
    text = """geometry_msgs/WrenchStamped target_wrench
Inner inner
geometry_msgs/WrenchStamped second
geometry_msgs/WrenchStamped first_at_top
geometry_msgs/PoseStamped desiredPose
Inner measured
================================================================================
MSG: lab_msgs/Inner
geometry_msgs/PoseStamped pose
geometry_msgs/WrenchStamped wrench
"""
    store = _store(False, {"lab_msgs/msg/Many": text})
    specs = role_specs("lab_msgs/msg/Many", store)
    # pose: `measured.pose` carries a measurement word, so it beats the shallower `inner.pose` and
    # the command-named `desiredPose`
    assert specs["pose"].path == "measured.pose.pose"
    assert [p.split(" ")[0] for p in specs["pose"].passed_over] == ["inner.pose", "desiredPose"]
    assert "deeper" not in specs["pose"].passed_over[0]
    # wrench: `measured.wrench` wins by its name; then depth puts `second` before `inner.wrench`, then
    # definition order puts `second` before `first_at_top`
    assert specs["wrench"].path == "measured.wrench.wrench"
    order = [p.split(" ")[0] for p in specs["wrench"].passed_over]
    assert order == ["second", "first_at_top", "inner.wrench", "target_wrench"]
    assert "later in the definition" not in specs["wrench"].passed_over[0]


def test_rule_between_neutral_names_is_depth_then_definition_order() -> None:
    text = """Inner inner
geometry_msgs/WrenchStamped b
geometry_msgs/WrenchStamped a
================================================================================
MSG: lab_msgs/Inner
geometry_msgs/WrenchStamped wrench
"""
    specs = role_specs("lab_msgs/msg/Ranked", _store(False, {"lab_msgs/msg/Ranked": text}))
    assert specs["wrench"].path == "b.wrench"
    assert specs["wrench"].passed_over == (
        "a (geometry_msgs/WrenchStamped): later in the definition",
        "inner.wrench (geometry_msgs/WrenchStamped): deeper (2 fields against 1)",
    )


def test_words_and_name_hints() -> None:
    assert words("cmd_pose.targetWrench") == ["cmd", "pose", "target", "wrench"]
    assert words("poseStamped") == ["pose", "stamped"]
    assert words("TCPPose") == ["tcp", "pose"]
    assert [name_hint(p) for p in ("measured_pose", "pose", "commandedPose", "state.goal")] == [0, 1, 2, 2]
    assert name_hint("preferred_frame") == 1  # 'ref' inside a word is not the word 'ref'


def test_arrays_and_decoy_floats_are_not_candidates() -> None:
    text = (
        "geometry_msgs/PoseStamped[] poses\nfloat64[6] wrench\nfloat64 force_x\n"
        "geometry_msgs/Wrench[2] pair\n"
    )
    store = _store(False, {"lab_msgs/msg/Arrays": text})
    assert find_candidates("lab_msgs/msg/Arrays", store.fielddefs) == []
    assert role_specs("lab_msgs/msg/Arrays", store) == {}


def _lbr_messages(store: Any) -> list[tuple[str, str, int, Any]]:
    truth, build, types = _truth(), _Build(store, False), store.types
    out = []
    for k in range(N):
        t = int(truth.t_ns[k])
        joints = np.linspace(-1.0, 1.0, 7) + 0.01 * k
        sec, nsec = divmod(t, 1_000_000_000)
        state = types["lbr_fri_idl/msg/LBRState"](
            sample_time=0.005, session_state=4, connection_quality=3, safety_state=0, operation_mode=2,
            drive_state=1, client_command_mode=1, overlay_type=1, control_mode=2, time_stamp_sec=sec,
            time_stamp_nano_sec=nsec, measured_joint_position=joints, commanded_joint_position=joints,
            measured_torque=np.full(7, 2.0), commanded_torque=np.full(7, 2.0),
            external_torque=np.full(7, 0.5), ipo_joint_position=joints, tracking_performance=1.0,
        )  # fmt: skip
        command = types["lbr_fri_idl/msg/LBRWrenchCommand"](joint_position=joints, wrench=np.full(6, 7.0))
        out += [
            ("/lbr/state", "lbr_fri_idl/msg/LBRState", t, state),
            ("/lbr/command/wrench", "lbr_fri_idl/msg/LBRWrenchCommand", t, command),
            (
                "/lbr/state/pose",
                "geometry_msgs/msg/Pose",
                t,
                build.pose(truth.position_m[k], truth.quat_xyzw[k]),
            ),
            (
                "/lbr/force_torque_broadcaster/wrench",
                "geometry_msgs/msg/WrenchStamped",
                t + 500,
                build.wrench_stamped(t, "lbr_link_ee", truth.force_n[k], truth.torque_nm[k]),
            ),
        ]
    return out


@pytest.mark.parametrize("container", ["mcap_cdr", "bag2"])
def test_lbr_fri_messages_carry_no_cartesian_pose_or_wrench(tmp_path: Path, container: str) -> None:
    """lbr_fri_idl's LBRState holds joint-space arrays only and LBRWrenchCommand a commanded float64[6]:
    neither is a pose or a wrench. The stack's Cartesian force comes from the force-torque broadcaster
    (WrenchStamped) and the pose from /tf or a geometry_msgs/Pose topic, which are read."""
    store = _store(
        False,
        {
            "lbr_fri_idl/msg/LBRState": LBR_STATE,
            "lbr_fri_idl/msg/LBRWrenchCommand": LBR_WRENCH_COMMAND,
            "lbr_fri_idl/msg/LBRCommand": LBR_COMMAND,
        },
    )
    for name in ("LBRState", "LBRWrenchCommand", "LBRCommand"):
        assert role_specs(f"lbr_fri_idl/msg/{name}", store) == {}
    path = _write(container, tmp_path / f"lbr{_suffix(container)}", store, _lbr_messages(store))
    truth = _truth()
    session = open_session(path)
    roles = {r.role: r.topic for r in session.roles}
    assert roles["pose"] == "/lbr/state/pose" and roles["wrench"] == "/lbr/force_torque_broadcaster/wrench"
    assert session.pose is not None and session.wrench is not None
    np.testing.assert_allclose(session.pose.position_m, truth.position_m, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(session.pose.t_ns, truth.t_ns)
    np.testing.assert_array_equal(session.wrench.force_n, truth.force_n)
    streams = {s.topic: s for s in session.streams}
    assert streams["/lbr/state"].role is None and streams["/lbr/state"].fields == {}
    assert streams["/lbr/command/wrench"].role is None
    # a bare Pose has no header: the header time base falls back to log time for it, and says so
    header = open_session(path, OpenOptions(time_base="header"))
    assert header.pose is not None and header.wrench is not None
    np.testing.assert_array_equal(header.pose.t_ns, truth.t_ns)
    np.testing.assert_array_equal(header.wrench.t_ns, truth.t_ns)
    assert any(w.startswith("/lbr/state/pose: header stamps missing") for w in header.warnings)


@pytest.mark.parametrize("container", ["mcap_cdr", "bag1"])
def test_image_inside_an_unknown_wrapper_is_a_frames_stream(tmp_path: Path, container: str) -> None:
    ros1 = container == "bag1"
    text = "float32 gain_db\nsensor_msgs/Image image\n"
    store = _store(ros1, {"lab_msgs/msg/UsFrame": text})
    build = _Build(store, ros1)
    messages = []
    for k in range(4):
        pixels = (np.arange(12, dtype=np.uint8).reshape(3, 4) + 10 * k).astype(np.uint8)
        image = store.types["sensor_msgs/msg/Image"](
            header=build.header(T0 + k * 50_000_000, "probe"), height=3, width=4, encoding="mono8",
            is_bigendian=0, step=4, data=pixels.reshape(-1),
        )  # fmt: skip
        frame = store.types["lab_msgs/msg/UsFrame"](gain_db=30.0, image=image)
        messages.append(("/us/frame", "lab_msgs/msg/UsFrame", T0 + k * 50_000_000 + 7, frame))
    path = _write(container, tmp_path / f"us{_suffix(container)}", store, messages)
    session = open_session(path)
    assert session.frames is not None and len(session.frames) == 4
    np.testing.assert_array_equal(session.frames[2].image, np.arange(12, dtype=np.uint8).reshape(3, 4) + 20)
    np.testing.assert_array_equal(session.frames.t_ns, T0 + np.arange(4) * 50_000_000 + 7)
    choice = next(r for r in session.roles if r.role == "frames")
    assert choice.field == "image (sensor_msgs/Image image)"
    # the image's header does not lead the payload: header time falls back to log time, and says so
    header = open_session(path, OpenOptions(time_base="header"))
    assert header.frames is not None
    np.testing.assert_array_equal(header.frames.t_ns, T0 + np.arange(4) * 50_000_000 + 7)
    assert any(w.startswith("/us/frame: header stamps missing") for w in header.warnings)


def test_a_requested_field_replaces_the_rule(tmp_path: Path) -> None:
    store = _store(False, {"lab_msgs/msg/ProbeState": PROBE_STATE})
    path = _write("mcap_cdr", tmp_path / "lab.mcap", store, _probe_messages(store, False))
    mapping = tmp_path / "mapping.json"
    mapping.write_text('{"time_base": "header", "fields": {"pose": "reading.commanded_pose"}}')
    from spinefuse.io.options import load_mapping

    session = open_session(path, load_mapping(mapping))
    assert session.pose is not None and session.wrench is not None
    np.testing.assert_array_equal(session.pose.position_m, np.full((N, 3), 9.0))
    np.testing.assert_array_equal(session.pose.t_ns, _truth().t_ns - 7_000_000)
    np.testing.assert_array_equal(session.wrench.force_n, _truth().force_n)  # the wrench keeps its rule
    choice = next(r for r in session.roles if r.role == "pose")
    assert choice.field == "reading.commanded_pose.pose (geometry_msgs/PoseStamped reading.commanded_pose)"
    assert choice.passed_over == ("reading.pose (geometry_msgs/PoseStamped): not the requested field",)
    assert choice.reason.endswith("field 'reading.commanded_pose' as requested")
    assert choice.field_rule == "requested"


def test_a_requested_field_that_no_candidate_has_lists_the_fields(tmp_path: Path) -> None:
    from spinefuse.errors import RoleError

    store = _store(False, {"lab_msgs/msg/ProbeState": PROBE_STATE})
    path = _write("mcap_cdr", tmp_path / "lab.mcap", store, _probe_messages(store, False))
    with pytest.raises(RoleError) as info:
        open_session(path, OpenOptions(fields={"pose": "reading.target"}))
    message = str(info.value)
    assert str(path) in message
    assert "no pose candidate has a field 'reading.target'" in message
    assert "/lab/probe_state: reading.pose, reading.commanded_pose" in message


def test_validate_warns_when_only_depth_or_order_chose_the_field(tmp_path: Path) -> None:
    from spinefuse.io.validate import validate_recording

    two = "std_msgs/Header header\ngeometry_msgs/Wrench left\ngeometry_msgs/Wrench right\n"
    store = _store(False, {"lab_msgs/msg/TwoSensors": two, "lab_msgs/msg/ProbeState": PROBE_STATE})
    build, truth, types = _Build(store, False), _truth(), store.types
    messages = [
        (
            "/lab/ft",
            "lab_msgs/msg/TwoSensors",
            int(truth.t_ns[k]),
            types["lab_msgs/msg/TwoSensors"](
                header=build.header(int(truth.t_ns[k]), "ft"),
                left=build.wrench(truth.force_n[k], truth.torque_nm[k]),
                right=build.wrench([0.0, 0.0, 1.0], [0.0, 0.0, 0.0]),
            ),
        )
        for k in range(N)
    ]
    messages += _probe_messages(store, False)
    path = _write("mcap_cdr", tmp_path / "two.mcap", store, messages)
    report = validate_recording(path, OpenOptions(wrench_topic="/lab/ft"))
    assert report.session is not None and report.session.wrench is not None
    np.testing.assert_array_equal(report.session.wrench.force_n, truth.force_n)  # `left`: first defined
    warnings = [p.message for p in report.problems if p.where == "wrench" and p.severity == "warning"]
    assert warnings == [
        "/lab/ft holds 2 wrench fields and their names do not say which is measured: read left "
        "(geometry_msgs/Wrench left) by definition order, passed over right (geometry_msgs/Wrench): later "
        "in the definition; name the right one with `fields` in a mapping file"
    ]
    # the pose of the same recording was chosen by name (commanded_pose passed over): no warning
    assert not [p for p in report.problems if p.where == "pose"]
