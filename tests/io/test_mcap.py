"""MCAP round trips: what `SessionWriter` writes, the MCAP reader gives back exactly.

Every fixture is written into `tmp_path` with `SessionWriter`; the expected values are the arrays that were
written, never what the reader computes.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from spinefuse.errors import RoleError
from spinefuse.io import OpenOptions, Session, open_session
from spinefuse.io.writer import FRAMES_TOPIC, POSE_TOPIC, PROBABILITY_TOPIC, WRENCH_TOPIC, SessionWriter

EXAMPLES = Path(__file__).resolve().parents[2] / "data_schema" / "examples"
T0 = 1_715_675_526_000_000_123  # an odd nanosecond, so rounding to µs or ms anywhere shows up
OFFSET_NS = 5_000_000  # receive time = header stamp + 5 ms in the time-base test
N_POSE, N_WRENCH, N_FRAMES = 60, 90, 12
FRAME_SHAPE = (24, 32)

I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Written:
    """What a fixture wrote: header stamps, values and frames, in writing order."""

    path: Path
    t_pose: I64
    position: F64
    orientation: F64
    t_wrench: I64
    force: F64
    torque: F64
    t_frames: I64
    frames: list[npt.NDArray[Any]]
    t_prob: I64
    prob: F64
    metadata: dict[str, Any]
    labels: dict[str, Any]


def example(name: str) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads((EXAMPLES / name).read_text())
    return doc


def unit_quaternions(rng: np.random.Generator, n: int) -> F64:
    q = rng.normal(size=(n, 4))
    out: F64 = q / np.linalg.norm(q, axis=1, keepdims=True)
    return out


def write_session(
    path: Path,
    *,
    compression: str = "none",
    mono16: bool = False,
    log_offset_ns: int = 0,
    chunk_size: int = 4 << 20,
    seed: int = 7,
) -> Written:
    """Pose at ~100 Hz, wrench at ~150 Hz, frames at 30 fps, probability per frame, metadata and labels.

    Stamps carry a few ns of jitter so that they are not round numbers; `log_offset_ns` shifts the receive
    (log) times of pose, wrench and frames away from their header stamps.
    """
    rng = np.random.default_rng(seed)
    t_pose = T0 + np.arange(N_POSE, dtype=np.int64) * 10_000_000 + rng.integers(0, 1000, N_POSE)
    position = np.c_[
        0.45 + rng.normal(0, 1e-4, N_POSE), np.linspace(0.0, 0.12, N_POSE), 0.21 + rng.normal(0, 1e-4, N_POSE)
    ]
    orientation = unit_quaternions(rng, N_POSE)
    t_wrench = T0 + np.arange(N_WRENCH, dtype=np.int64) * 6_666_667 + rng.integers(0, 1000, N_WRENCH)
    force = rng.normal(0.0, 2.0, (N_WRENCH, 3)) + np.array([0.0, 0.0, -15.0])
    torque = rng.normal(0.0, 0.05, (N_WRENCH, 3))
    t_frames = T0 + np.round(np.arange(N_FRAMES) * 1e9 / 30).astype(np.int64)
    if mono16:
        frames = [rng.integers(0, 65536, FRAME_SHAPE, dtype=np.uint16) for _ in range(N_FRAMES)]
    else:
        frames = [rng.integers(0, 256, FRAME_SHAPE, dtype=np.uint8) for _ in range(N_FRAMES)]
    prob = rng.uniform(0.0, 1.0, N_FRAMES)
    metadata, labels = example("session.metadata.json"), example("session.labels.json")
    with SessionWriter(
        path, metadata=metadata, labels=labels, compression=compression, chunk_size=chunk_size
    ) as w:
        w.write_pose(t_pose, position, orientation, log_t_ns=t_pose + log_offset_ns)
        w.write_wrench(t_wrench, force, torque, log_t_ns=t_wrench + log_offset_ns)
        for t, image in zip(t_frames, frames, strict=True):
            w.write_frame(int(t), image, log_t_ns=int(t) + log_offset_ns)
        w.write_probability(t_frames, prob)
    return Written(
        path,
        t_pose,
        position,
        orientation,
        t_wrench,
        force,
        torque,
        t_frames,
        frames,
        t_frames,
        prob,
        metadata,
        labels,
    )


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> Written:
    return write_session(tmp_path_factory.mktemp("mcap") / "scan.mcap")


@pytest.fixture(scope="module")
def session(written: Written) -> Session:
    return open_session(written.path)


def test_opens_as_mcap_without_warnings(session: Session) -> None:
    assert session.format == "mcap"
    assert session.time_base == "log"
    assert session.warnings == []
    assert [r.topic for r in session.roles] == [POSE_TOPIC, WRENCH_TOPIC, FRAMES_TOPIC, PROBABILITY_TOPIC]


def test_pose_round_trip(session: Session, written: Written) -> None:
    pose = session.pose
    assert pose is not None and len(pose) == N_POSE
    assert pose.t_ns.dtype == np.int64
    np.testing.assert_array_equal(pose.t_ns, written.t_pose)
    np.testing.assert_array_equal(pose.position_m, written.position)
    # the reader renormalises every quaternion, which may move a unit one by an ulp
    np.testing.assert_allclose(pose.orientation_xyzw, written.orientation, rtol=0, atol=1e-15)
    assert (pose.topic, pose.frame_id) == (POSE_TOPIC, "base")
    assert session.warnings == []  # unit quaternions: no 'not unit quaternions' warning


def test_wrench_round_trip(session: Session, written: Written) -> None:
    wrench = session.wrench
    assert wrench is not None and len(wrench) == N_WRENCH
    np.testing.assert_array_equal(wrench.t_ns, written.t_wrench)
    np.testing.assert_array_equal(wrench.force_n, written.force)
    np.testing.assert_array_equal(wrench.torque_nm, written.torque)
    assert (wrench.topic, wrench.frame_id) == (WRENCH_TOPIC, "ft_sensor")
    assert bool(wrench.finite.all())


def test_frames_round_trip(session: Session, written: Written) -> None:
    frames = session.frames
    assert frames is not None and len(frames) == N_FRAMES
    assert frames.shape == FRAME_SHAPE
    np.testing.assert_array_equal(frames.t_ns, written.t_frames)
    first, last = frames[0], frames[-1]
    assert first.t_ns == int(written.t_frames[0]) and last.t_ns == int(written.t_frames[-1])
    assert first.image.dtype == np.uint8 and first.image.shape == FRAME_SHAPE
    np.testing.assert_array_equal(first.image, written.frames[0])
    np.testing.assert_array_equal(last.image, written.frames[-1])
    info = session.stream("frames")
    assert info is not None and info.frame_shape == FRAME_SHAPE and info.count == N_FRAMES


def test_mono16_frames_round_trip(tmp_path: Path) -> None:
    w = write_session(tmp_path / "mono16.mcap", mono16=True)
    frames = open_session(w.path).frames
    assert frames is not None and len(frames) == N_FRAMES
    for i in (0, 5, N_FRAMES - 1):
        image = frames[i].image
        assert image.dtype == np.uint16
        np.testing.assert_array_equal(image, w.frames[i])
    assert int(frames[0].image.max()) > 255  # really 16 bit, not mono8 widened


def test_probability_round_trip(session: Session, written: Written) -> None:
    prob = session.probability
    assert prob is not None and prob.name == "probability" and prob.topic == PROBABILITY_TOPIC
    np.testing.assert_array_equal(prob.t_ns, written.t_prob)
    # std_msgs/Float32 on the wire: exactly the float32 rounding of what was written
    np.testing.assert_array_equal(prob.values, written.prob.astype(np.float32).astype(np.float64))


def test_metadata_and_labels_round_trip(session: Session, written: Written) -> None:
    assert session.metadata == written.metadata
    labels = session.labels
    assert labels is not None
    assert labels.source == f"{written.path}#labels.json"
    assert [s.level for s in labels.levels] == ["L5", "L4", "L3", "L2", "L1"]
    doc = labels.to_dict()
    assert doc["levels"] == written.labels["levels"] and doc["facets"] == []


def test_random_access_equals_streamed_iteration(session: Session, written: Written) -> None:
    frames = session.frames
    assert frames is not None
    streamed = list(frames)
    assert len(streamed) == N_FRAMES
    for i in reversed(range(N_FRAMES)):  # backwards, so no sequential cache can hide a wrong offset
        picked = frames[i]
        assert picked.t_ns == streamed[i].t_ns == int(written.t_frames[i])
        np.testing.assert_array_equal(picked.image, streamed[i].image)
        np.testing.assert_array_equal(picked.image, written.frames[i])


def test_slice_is_a_lazy_view(session: Session, written: Written) -> None:
    frames = session.frames
    assert frames is not None
    view = frames[3:7]
    assert len(view) == 4 and view.shape == FRAME_SHAPE
    np.testing.assert_array_equal(view.t_ns, written.t_frames[3:7])
    np.testing.assert_array_equal(view[0].image, written.frames[3])
    np.testing.assert_array_equal(view[-1].image, written.frames[6])
    assert [f.t_ns for f in view] == [int(t) for t in written.t_frames[3:7]]
    inner = view[1:3]
    assert len(inner) == 2
    np.testing.assert_array_equal(inner[0].image, written.frames[4])
    assert len(frames[10:40]) == 2 and len(frames[8:2]) == 0
    with pytest.raises(IndexError, match="frame index 4 out of range for 4 frames"):
        view[4]
    with pytest.raises(ValueError, match="contiguous slices only"):
        frames[::2]


def test_iter_batches(session: Session, written: Written) -> None:
    frames = session.frames
    assert frames is not None
    batches = list(frames.iter_batches(5))
    assert [len(b) for b in batches] == [5, 5, 2]
    flat = [f for b in batches for f in b]
    assert [f.t_ns for f in flat] == [int(t) for t in written.t_frames]
    for f, image in zip(flat, written.frames, strict=True):
        np.testing.assert_array_equal(f.image, image)
    assert [len(b) for b in frames[2:9].iter_batches(3)] == [3, 3, 1]


@pytest.fixture(scope="module")
def offset_recording(tmp_path_factory: pytest.TempPathFactory) -> Written:
    return write_session(tmp_path_factory.mktemp("offset") / "offset.mcap", log_offset_ns=OFFSET_NS)


def test_log_time_base_uses_receive_times(offset_recording: Written) -> None:
    w = offset_recording
    s = open_session(w.path, OpenOptions(time_base="log"))
    assert s.time_base == "log"
    assert s.pose is not None and s.wrench is not None and s.frames is not None
    np.testing.assert_array_equal(s.pose.t_ns, w.t_pose + OFFSET_NS)
    np.testing.assert_array_equal(s.wrench.t_ns, w.t_wrench + OFFSET_NS)
    np.testing.assert_array_equal(s.frames.t_ns, w.t_frames + OFFSET_NS)
    assert s.frames[0].t_ns == int(w.t_frames[0]) + OFFSET_NS
    # the probability stream (log time = its stamp) is the only one not shifted: it starts the session
    assert s.start_ns == int(w.t_prob[0]) == T0
    assert s.end_ns == int(w.t_wrench[-1]) + OFFSET_NS
    assert s.warnings == []


def test_header_time_base_uses_stamps(offset_recording: Written) -> None:
    w = offset_recording
    s = open_session(w.path, OpenOptions(time_base="header"))
    assert s.time_base == "header"
    assert s.pose is not None and s.wrench is not None and s.frames is not None and s.probability is not None
    np.testing.assert_array_equal(s.pose.t_ns, w.t_pose)
    np.testing.assert_array_equal(s.wrench.t_ns, w.t_wrench)
    np.testing.assert_array_equal(s.frames.t_ns, w.t_frames)
    np.testing.assert_array_equal(s.frames[-1].image, w.frames[-1])
    # Float32 has no header: that topic falls back to its log time, and says so
    np.testing.assert_array_equal(s.probability.t_ns, w.t_prob)
    fallback = f"{PROBABILITY_TOPIC}: header stamps missing or zero; using log time for this topic"
    assert s.warnings == [fallback]


def test_summary_round_trips_through_json(session: Session, written: Written) -> None:
    summary = session.summary()
    text = json.dumps(summary, allow_nan=False)
    assert json.loads(text) == summary
    assert summary["format"] == "mcap" and summary["source"] == str(written.path)
    assert summary["frames"]["count"] == N_FRAMES and summary["frames"]["shape"] == list(FRAME_SHAPE)
    assert summary["start_ns"] == T0 == int(written.t_frames[0])
    assert summary["end_ns"] == max(
        int(written.t_pose[-1]), int(written.t_wrench[-1]), int(written.t_frames[-1])
    )
    streams = {s["topic"]: s for s in summary["streams"]}
    assert streams[WRENCH_TOPIC]["count"] == N_WRENCH and streams[WRENCH_TOPIC]["role"] == "wrench"
    assert streams[FRAMES_TOPIC]["frame_shape"] == list(FRAME_SHAPE)
    roles = [r["topic"] for r in summary["roles"]]
    assert roles == [POSE_TOPIC, WRENCH_TOPIC, FRAMES_TOPIC, PROBABILITY_TOPIC]
    assert summary["metadata"]["session_id"] == written.metadata["session_id"]


@pytest.mark.parametrize("mono16", [False, True], ids=["mono8", "mono16"])
def test_summary_names_the_pixel_encoding(tmp_path: Path, mono16: bool) -> None:
    w = write_session(tmp_path / "enc.mcap", mono16=mono16)
    summary = open_session(w.path).summary()
    assert summary["frames"]["encoding"] == ("mono16" if mono16 else "mono8")


def chunk_compressions(path: Path) -> set[str]:
    """Compression names of the chunk records in the data section (walks the record framing itself)."""
    data = path.read_bytes()
    pos, names = 8, set()
    while pos + 9 <= len(data):
        op, length = data[pos], int.from_bytes(data[pos + 1 : pos + 9], "little")
        if op == 0x06:
            body = pos + 9
            n = int.from_bytes(data[body + 28 : body + 32], "little")
            names.add(data[body + 32 : body + 32 + n].decode())
        if op in (0x0F, 0x02):  # DataEnd, Footer
            break
        pos += 9 + length
    return names


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_compressed_chunks_read_identically(
    tmp_path: Path, written: Written, session: Session, compression: str
) -> None:
    w = write_session(tmp_path / f"{compression}.mcap", compression=compression, chunk_size=4096)
    assert chunk_compressions(w.path) == {compression}  # several chunks, all really compressed
    s = open_session(w.path)
    assert s.warnings == []
    assert s.pose is not None and session.pose is not None
    assert s.wrench is not None and session.wrench is not None
    assert s.probability is not None and session.probability is not None
    np.testing.assert_array_equal(s.pose.t_ns, session.pose.t_ns)
    np.testing.assert_array_equal(s.pose.position_m, session.pose.position_m)
    np.testing.assert_array_equal(s.pose.orientation_xyzw, session.pose.orientation_xyzw)  # same reader
    np.testing.assert_array_equal(s.wrench.force_n, session.wrench.force_n)
    np.testing.assert_array_equal(s.wrench.torque_nm, session.wrench.torque_nm)
    np.testing.assert_array_equal(s.probability.values, session.probability.values)
    assert s.metadata == session.metadata
    assert s.frames is not None
    for i, frame in enumerate(s.frames):
        np.testing.assert_array_equal(frame.image, written.frames[i])
    for i in (N_FRAMES - 1, 0, 6):  # random access into compressed chunks, out of order
        np.testing.assert_array_equal(s.frames[i].image, written.frames[i])


def test_uncompressed_default_has_plain_chunks(written: Written) -> None:
    assert chunk_compressions(written.path) == {""}


def test_declared_counts_equal_read_counts(session: Session) -> None:
    counts = {s.topic: (s.declared_count, s.count) for s in session.streams}
    assert counts == {
        POSE_TOPIC: (N_POSE, N_POSE),
        WRENCH_TOPIC: (N_WRENCH, N_WRENCH),
        FRAMES_TOPIC: (N_FRAMES, N_FRAMES),
        PROBABILITY_TOPIC: (N_FRAMES, N_FRAMES),
    }
    for info in session.streams:
        assert info.duplicates == info.out_of_order == info.nonfinite == 0
        assert info.gaps == ()
    pose = session.stream("pose")
    assert pose is not None and pose.rate_hz == pytest.approx(100.0, rel=1e-3)


# ------------------------------------------------------------------------------------------------------ roles


@pytest.fixture(scope="module")
def two_wrenches(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two WrenchStamped topics: the default name with fewer messages, /other with more and other values."""
    path = tmp_path_factory.mktemp("roles") / "two.mcap"
    t = T0 + np.arange(40, dtype=np.int64) * 10_000_000
    with SessionWriter(path) as w:
        position = np.c_[np.zeros(40), np.linspace(0, 0.1, 40), np.zeros(40)]
        w.write_pose(t, position, np.tile([0, 0, 0, 1.0], (40, 1)))
        w.write_wrench(t[:20], np.full((20, 3), 1.0), np.zeros((20, 3)))
        w.write_wrench(t, np.full((40, 3), 2.0), np.zeros((40, 3)), topic="/other")
    return path


def test_default_wrench_choice_is_deterministic_and_reported(two_wrenches: Path) -> None:
    for _ in range(2):
        s = open_session(two_wrenches)
        choice = next(r for r in s.roles if r.role == "wrench")
        assert choice.topic == WRENCH_TOPIC
        assert choice.candidates == ("/other",)
        assert choice.reason == "type geometry_msgs/msg/WrenchStamped, a default topic name"
        assert s.wrench is not None and len(s.wrench) == 20
        np.testing.assert_array_equal(s.wrench.force_n, 1.0)
        assert {i.topic: i.role for i in s.streams}["/other"] is None


def test_role_override_picks_the_other_topic(two_wrenches: Path) -> None:
    s = open_session(two_wrenches, OpenOptions(wrench_topic="/other"))
    choice = next(r for r in s.roles if r.role == "wrench")
    assert (choice.topic, choice.candidates, choice.reason) == ("/other", (), "requested")
    assert s.wrench is not None and s.wrench.topic == "/other" and len(s.wrench) == 40
    np.testing.assert_array_equal(s.wrench.force_n, 2.0)
    roles = {i.topic: i.role for i in s.streams}
    assert roles == {POSE_TOPIC: "pose", WRENCH_TOPIC: None, "/other": "wrench"}


def test_role_override_naming_a_missing_topic_lists_topics(two_wrenches: Path) -> None:
    with pytest.raises(RoleError) as err:
        open_session(two_wrenches, OpenOptions(wrench_topic="/missing"))
    message = str(err.value)
    head = f"{two_wrenches}: wrench topic '/missing' is not in the recording; topics found: "
    assert message.startswith(head)
    assert f"{WRENCH_TOPIC} (geometry_msgs/msg/WrenchStamped)" in message
    assert "/other (geometry_msgs/msg/WrenchStamped)" in message
    assert f"{POSE_TOPIC} (geometry_msgs/msg/PoseStamped)" in message


def test_role_override_of_the_wrong_type_is_refused(two_wrenches: Path) -> None:
    with pytest.raises(
        RoleError,
        match=r"frames topic '/other' is of type geometry_msgs/msg/WrenchStamped, "
        r"which cannot be frames",
    ):
        open_session(two_wrenches, OpenOptions(frames_topic="/other"))


def test_a_recording_that_defines_its_types_does_not_load_the_standard_ones(tmp_path: Path) -> None:
    from spinefuse.io.mcap import _Scan
    from spinefuse.io.ros import defines_all, new_typestore

    standard = new_typestore("cdr")
    assert defines_all(standard, "sensor_msgs/msg/Image") and defines_all(standard, "tf2_msgs/msg/TFMessage")
    assert not defines_all(new_typestore("ros1"), "sensor_msgs/msg/Image")
    path = tmp_path / "scan.mcap"
    path.write_bytes(b"")
    with path.open("rb") as f:
        scan = _Scan(path, f, 0)
        image = standard.generate_msgdef("sensor_msgs/msg/Image", ros_version=2)[0]
        scan.schemas[1] = ("sensor_msgs/msg/Image", "ros2msg", image.encode())
        scan.add_channel(1, 1, "/us", "cdr")
        assert not scan.standard_types and defines_all(scan._store("cdr"), "sensor_msgs/msg/Image")
        # a schema without its definition text: the standard types join the store
        scan.schemas[2] = ("geometry_msgs/msg/PoseStamped", "ros2msg", b"")
        scan.add_channel(2, 2, "/pose", "cdr")
        assert scan.standard_types and defines_all(scan._store("cdr"), "geometry_msgs/msg/PoseStamped")
        assert scan.channels[2].raw is not None and scan.channels[2].raw.error is None
