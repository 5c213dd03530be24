"""Every real recording opens as a Session or is refused with a RecordingError naming it.

Topic types and counts must equal what MANIFEST.json (made with rosbags) lists, and every topic must
yield as many messages as its container declares.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from spinefuse.errors import RecordingError
from spinefuse.io import Session, open_session
from spinefuse.io.ros import normalize_msgtype

from ..conftest import EXTERNAL

RECORDINGS = EXTERNAL / "recordings"
MANIFEST: dict[str, dict[str, object]] = (
    json.loads((RECORDINGS / "MANIFEST.json").read_text()) if (RECORDINGS / "MANIFEST.json").is_file() else {}
)
BAG_FOLDERS = sorted(str(p.parent.relative_to(RECORDINGS)) for p in RECORDINGS.rglob("metadata.yaml"))
# Folders rosbags refuses as a whole: the serialization format named in metadata.yaml is not a real one.
REFUSED_FOLDERS = {"ros2_rosbag2/rosbag2_tests/resources/mcap/wrong_rmw_test": "wrong_format"}


SPINE_US = EXTERNAL / "spine-us"
SPINE_US_FILES = (
    sorted(p.name for p in SPINE_US.glob("*") if p.name != "SHA256SUMS") if SPINE_US.is_dir() else []
)


def assert_session_contract(session: Session) -> None:
    """What every reader promises, whatever the format."""
    json.dumps(session.summary())
    assert session.time_base in ("log", "header")
    assert [r.role for r in sorted(session.roles, key=lambda r: r.role)] == sorted(
        ["pose", "wrench", "frames", "probability"]
    )
    by_role = {s.role: s for s in session.streams if s.role is not None}
    for track, n_cols in ((session.pose, 3), (session.wrench, 3)):
        if track is None:
            continue
        assert track.t_ns.dtype == np.int64
        assert np.all(np.diff(track.t_ns) > 0), "tracks are strictly increasing in time"
        values = track.position_m if n_cols == 3 and hasattr(track, "position_m") else track.force_n
        assert values.shape == (len(track), 3) and values.dtype == np.float64
    if session.pose is not None:
        norms = np.linalg.norm(session.pose.orientation_xyzw, axis=1)
        np.testing.assert_allclose(norms[np.isfinite(norms)], 1.0, atol=1e-3)
    if session.frames is not None and len(session.frames):
        assert np.all(np.diff(session.frames.t_ns) > 0)
        first = session.frames[0]
        assert first.image.shape == session.frames.shape
        assert by_role["frames"].count >= len(session.frames)
    for role, stream in by_role.items():
        assert stream.role == role and stream.count >= 1


@pytest.mark.parametrize("name", SPINE_US_FILES)
def test_spine_us_file_opens_or_is_refused_clearly(external: Path, name: str) -> None:
    path = SPINE_US / name
    if path.suffix in (".csv", ".mha"):
        session = open_session(path)
        assert_session_contract(session)
        assert session.pose is not None and len(session.pose) > 20
        return
    with pytest.raises(RecordingError) as info:
        open_session(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("name", sorted(MANIFEST))
def test_manifest_file_opens_or_is_refused_clearly(external: Path, name: str) -> None:
    entry = MANIFEST[name]
    path = RECORDINGS / name
    if "topics" not in entry:
        try:
            session = open_session(path)
        except RecordingError as exc:
            assert str(path) in str(exc)
            return
        # rosbags could not read it, our own MCAP reader can: whatever it read must be consistent
        assert all(s.declared_count in (None, s.count) for s in session.streams)
        return
    session = open_session(path)
    assert_session_contract(session)
    found = {s.topic: s for s in session.streams}
    topics = entry["topics"]
    assert isinstance(topics, dict)
    for topic, expected in topics.items():
        assert topic in found, f"{topic} missing from {name}"
        assert normalize_msgtype(found[topic].msgtype) == normalize_msgtype(expected["msgtype"])
        assert found[topic].count == expected["count"]
    assert set(found) == set(topics)


@pytest.mark.parametrize("folder", BAG_FOLDERS)
def test_bag_folder_reads_every_declared_message(external: Path, folder: str) -> None:
    path = RECORDINGS / folder
    if folder in REFUSED_FOLDERS:
        with pytest.raises(RecordingError, match=REFUSED_FOLDERS[folder]) as info:
            open_session(path)
        assert str(path) in str(info.value)
        return
    session = open_session(path)
    assert session.format == "rosbag2"
    for stream in session.streams:
        assert stream.count == stream.declared_count, stream.topic


def test_every_recording_file_is_covered(external: Path) -> None:
    """Nothing in the recordings folder escapes the conformance test above."""
    files = {
        str(p.relative_to(RECORDINGS))
        for p in RECORDINGS.rglob("*")
        if p.is_file() and p.suffix in (".bag", ".mcap", ".db3")
    }
    assert files <= set(MANIFEST), sorted(files - set(MANIFEST))


def test_real_force_sensor_bag_has_a_wrench_at_50_hz_in_header_time(external: Path) -> None:
    from spinefuse.io import OpenOptions

    session = open_session(RECORDINGS / "tiago/force_sensor.bag", OpenOptions(time_base="header"))
    assert session.wrench is not None
    assert len(session.wrench) == 576
    assert session.wrench.frame_id == "wrist_right_ft_link"
    stream = session.stream("wrench")
    assert stream is not None and stream.rate_hz is not None
    assert 49.0 < stream.rate_hz < 51.0
    assert stream.gaps == ()
    assert session.pose is None
    assert "WrenchStamped" in next(r.reason for r in session.roles if r.role == "pose")


def test_real_pose_bag_picks_groundtruth_deterministically(external: Path) -> None:
    session = open_session(RECORDINGS / "evo/ROS_example.bag")
    choice = next(r for r in session.roles if r.role == "pose")
    assert choice.topic == "groundtruth"  # most messages among three PoseStamped topics
    assert set(choice.candidates) == {"ORB-SLAM", "S-PTAM"}
    assert session.pose is not None and len(session.pose) == 12765


def test_real_tf_pose_follows_a_named_child_frame(external: Path) -> None:
    from spinefuse.io import OpenOptions

    session = open_session(RECORDINGS / "evo/nav2_turtlebot.mcap")
    choice = next(r for r in session.roles if r.role == "pose")
    assert choice.topic == "/tf" and "child frame" in choice.reason
    assert session.pose is not None
    default_child = session.pose.child_frame_id
    other = open_session(RECORDINGS / "evo/nav2_turtlebot.mcap", OpenOptions(tf_child_frame="odom"))
    assert other.pose is not None and other.pose.child_frame_id == "odom"
    assert default_child != "" and len(other.pose) > 0


def test_real_raw_image_decodes(external: Path) -> None:
    session = open_session(RECORDINGS / "qoi_image_transport/raw.bag")
    assert session.frames is not None and len(session.frames) == 1
    image = session.frames[0].image
    assert image.shape == (480, 640, 3)
    assert image.std() > 1.0
