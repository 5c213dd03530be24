"""The MCAP writer: vectorised CDR payloads equal rosbags' own serialisation; writes are atomic."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from spinefuse.io.writer import SessionWriter, _typestore, encode_stamped


@pytest.mark.parametrize(
    "frame_id", ["", "a", "abc", "abcdefg", "abcdefgh", "ft_sensor", "base_link_with_long_name"]
)
@pytest.mark.parametrize("msgtype", ["geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/PoseStamped"])
def test_vectorised_payloads_equal_rosbags_serialisation(frame_id: str, msgtype: str) -> None:
    store = _typestore()
    types = store.types
    t = np.array([0, 1_700_000_000_123_456_789, 2_000_000_001], dtype=np.int64)
    n_values = 6 if msgtype.endswith("WrenchStamped") else 7
    values = np.random.default_rng(0).normal(size=(3, n_values))
    encoded = encode_stamped(t, values, frame_id)
    for i in range(3):
        sec, nsec = divmod(int(t[i]), 1_000_000_000)
        header = types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame_id
        )
        v = values[i]
        if n_values == 6:
            vec = types["geometry_msgs/msg/Vector3"]
            body = types["geometry_msgs/msg/Wrench"](
                force=vec(x=v[0], y=v[1], z=v[2]), torque=vec(x=v[3], y=v[4], z=v[5])
            )
            msg = types[msgtype](header=header, wrench=body)
        else:
            body = types["geometry_msgs/msg/Pose"](
                position=types["geometry_msgs/msg/Point"](x=v[0], y=v[1], z=v[2]),
                orientation=types["geometry_msgs/msg/Quaternion"](x=v[3], y=v[4], z=v[5], w=v[6]),
            )
            msg = types[msgtype](header=header, pose=body)
        assert encoded[i] == bytes(store.serialize_cdr(msg, msgtype))


def test_a_failed_write_leaves_no_file(tmp_path: Path) -> None:
    out = tmp_path / "s.mcap"
    with pytest.raises(RuntimeError), SessionWriter(out) as writer:
        writer.write_wrench([1, 2], np.zeros((2, 3)), np.zeros((2, 3)))
        raise RuntimeError("simulated failure half way")
    assert list(tmp_path.iterdir()) == []


def test_missing_folders_are_created_and_unwritable_places_refused(tmp_path: Path) -> None:
    from spinefuse.errors import RecordingError

    out = tmp_path / "new" / "deeper" / "s.mcap"
    with SessionWriter(out) as writer:
        writer.write_wrench([1], np.zeros((1, 3)), np.zeros((1, 3)))
    assert out.is_file()
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(RecordingError, match="cannot write here"):
        SessionWriter(blocker / "s.mcap")


def test_metadata_and_labels_set_before_close_are_written(tmp_path: Path) -> None:
    from spinefuse.io import open_session

    path = tmp_path / "s.mcap"
    n = 50
    t = 1_000_000_000 + np.arange(n, dtype=np.int64) * 10_000_000
    with SessionWriter(path, metadata={"schema_version": 1, "subject_id": "early"}) as w:
        w.write_pose(
            t, np.c_[np.zeros(n), np.linspace(0, 0.1, n), np.zeros(n)], np.tile([0, 0, 0, 1.0], (n, 1))
        )
        w.set_metadata({"schema_version": 1, "subject_id": "S2", "bmi": 25.5})
        w.set_labels({"schema_version": 1, "levels": [{"level": "L5", "start_mm": 10.0, "end_mm": 25.0}]})
    session = open_session(path)
    assert session.metadata["subject_id"] == "S2" and session.metadata["bmi"] == 25.5
    assert session.labels is not None
    assert [(s.level, s.start_mm, s.end_mm) for s in session.labels.levels] == [("L5", 10.0, 25.0)]
