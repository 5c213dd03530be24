"""Bad input: damaged, empty, absurd and inconsistent recordings are salvaged or refused, never crash.

The contract (spinefuse/errors.py): `open_session` returns a `Session` (with a warning saying what was lost)
or raises a `RecordingError` whose message starts with the path; no other exception type escapes. Fixtures
are written into `tmp_path` with `SessionWriter` (or, for messages it refuses to write, with the `mcap`
writer and the rosbags typestore), then damaged by patching bytes at offsets found by walking the MCAP
record framing here, independently of the reader under test.
"""

from __future__ import annotations

import re
import shutil
import tracemalloc
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
import pytest

from spinefuse.errors import DecodeError, RecordingError
from spinefuse.io import Gap, OpenOptions, Session, open_session
from spinefuse.io.validate import ValidationReport, validate_recording
from spinefuse.io.writer import FRAMES_TOPIC, POSE_TOPIC, WRENCH_TOPIC, SessionWriter

RECORDINGS = Path(__file__).resolve().parents[2] / ".." / "shared" / "external" / "recordings"
T0 = 1_715_675_526_000_000_000
ABSURD = 2**62
MB = 1 << 20
DAMAGED = re.compile(r"damaged MCAP: (?P<why>.+); recovered (?P<n>\d+) messages")

OP_HEADER, OP_FOOTER, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_DATA_END = 1, 2, 4, 5, 6, 15


# ---------------------------------------------------------------------------------------------------- helpers


class Record(NamedTuple):
    """One MCAP record: where it starts, its opcode and declared body length, and its chunk (or -1)."""

    offset: int
    op: int
    length: int
    chunk: int

    @property
    def end(self) -> int:
        return self.offset + 9 + self.length


def _inner_records(data: bytes, start: int, end: int, chunk: int) -> list[Record]:
    out, pos = [], start
    while pos + 9 <= end:
        rec = Record(pos, data[pos], int.from_bytes(data[pos + 1 : pos + 9], "little"), chunk)
        out.append(rec)
        pos = rec.end
    return out


def walk(data: bytes) -> list[Record]:
    """Every top-level record up to the footer, with the records inside uncompressed chunks after their chunk.

    Offsets of records inside a chunk are file offsets (uncompressed chunks are stored verbatim).
    """
    out, pos, chunks = [], 8, 0
    while pos + 9 <= len(data):
        rec = Record(pos, data[pos], int.from_bytes(data[pos + 1 : pos + 9], "little"), -1)
        out.append(rec)
        if rec.op == OP_CHUNK:
            body = pos + 9
            name_len = int.from_bytes(data[body + 28 : body + 32], "little")
            compression = data[body + 32 : body + 32 + name_len]
            records_len = int.from_bytes(data[body + 32 + name_len : body + 40 + name_len], "little")
            records_at = body + 40 + name_len
            if compression == b"":
                out += _inner_records(data, records_at, records_at + records_len, chunks)
            chunks += 1
        if rec.op == OP_FOOTER:
            break
        pos = rec.end
    return out


def chunk_message_counts(data: bytes) -> list[int]:
    """Messages per chunk, in file order; compressed chunks are inflated with zstandard / lz4 here."""
    counts = []
    for rec in walk(data):
        if rec.op != OP_CHUNK:
            continue
        body = rec.offset + 9
        name_len = int.from_bytes(data[body + 28 : body + 32], "little")
        compression = data[body + 32 : body + 32 + name_len].decode()
        records_len = int.from_bytes(data[body + 32 + name_len : body + 40 + name_len], "little")
        raw = data[body + 40 + name_len : body + 40 + name_len + records_len]
        if compression == "zstd":
            import zstandard

            raw = zstandard.ZstdDecompressor().decompress(raw, max_output_size=64 * MB)
        elif compression == "lz4":
            import lz4.frame

            raw = lz4.frame.decompress(raw)
        counts.append(sum(r.op == OP_MESSAGE for r in _inner_records(raw, 0, len(raw), 0)))
    return counts


def messages(data: bytes) -> list[Record]:
    return [r for r in walk(data) if r.op == OP_MESSAGE]


def complete_before(data: bytes, cut: int) -> int:
    """Messages whose record ends at or before byte `cut`."""
    return sum(1 for r in messages(data) if r.end <= cut)


@dataclass(frozen=True)
class Scan:
    """What `write_scan` wrote, in writing order."""

    path: Path
    t_pose: npt.NDArray[np.int64]
    position: npt.NDArray[np.float64]
    t_wrench: npt.NDArray[np.int64]
    force: npt.NDArray[np.float64]
    t_frames: npt.NDArray[np.int64]
    frames: list[npt.NDArray[np.uint8]]
    topics: list[str]  # topic of every message, in file order

    @property
    def total(self) -> int:
        return len(self.topics)


def frame_image(i: int) -> npt.NDArray[np.uint8]:
    return ((np.arange(16 * 20).reshape(16, 20) + 7 * i) % 251).astype(np.uint8)


def write_scan(
    path: Path,
    *,
    n_frames: int = 8,
    compression: str = "none",
    chunk_size: int = 1500,
    labels: dict[str, Any] | None = None,
) -> Scan:
    """A recording as a recorder writes it: per frame, 4 poses and 6 wrenches, then the frame (30 fps).

    The probe moves 1 mm per pose sample along y; Fz = -10 N - 0.1 N per sample. Small chunks, so that the
    data section has several.
    """
    t_pose = T0 + np.arange(4 * n_frames, dtype=np.int64) * 8_333_333
    position = np.c_[np.full(len(t_pose), 0.4), np.arange(len(t_pose)) * 1e-3, np.full(len(t_pose), 0.2)]
    t_wrench = T0 + np.arange(6 * n_frames, dtype=np.int64) * 5_555_555
    force = np.c_[np.zeros(len(t_wrench)), np.zeros(len(t_wrench)), -10.0 - 0.1 * np.arange(len(t_wrench))]
    t_frames = T0 + np.arange(n_frames, dtype=np.int64) * 33_333_333 + 30_000_000
    frames = [frame_image(i) for i in range(n_frames)]
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (4, 1))
    topics: list[str] = []
    with SessionWriter(path, compression=compression, chunk_size=chunk_size, labels=labels) as w:
        for i in range(n_frames):
            p, f = slice(4 * i, 4 * i + 4), slice(6 * i, 6 * i + 6)
            w.write_pose(t_pose[p], position[p], quat)
            w.write_wrench(t_wrench[f], force[f], np.zeros((6, 3)))
            w.write_frame(int(t_frames[i]), frames[i])
            topics += [POSE_TOPIC] * 4 + [WRENCH_TOPIC] * 6 + [FRAMES_TOPIC]
    return Scan(path, t_pose, position, t_wrench, force, t_frames, frames, topics)


def open_or_refuse(path: Path, options: OpenOptions | None = None) -> Session | None:
    """Open under the contract: a Session, or None after a RecordingError that names the file.

    Any other exception propagates and fails the test.
    """
    try:
        return open_session(path, options)
    except RecordingError as exc:
        assert str(exc).startswith(f"{path}: "), str(exc)
        return None


def recovered(session: Session) -> int:
    """N of the 'damaged MCAP: …; recovered N messages' warning (fails when there is none)."""
    found = [m for w in session.warnings if (m := DAMAGED.fullmatch(w))]
    assert len(found) == 1, session.warnings
    return int(found[0]["n"])


def assert_salvage_is_a_prefix(session: Session, scan: Scan) -> None:
    """What a salvaged session holds is what was written first, value for value, and nothing else."""
    if session.pose is not None:
        n = len(session.pose)
        np.testing.assert_array_equal(session.pose.t_ns, scan.t_pose[:n])
        np.testing.assert_array_equal(session.pose.position_m, scan.position[:n])
    if session.wrench is not None:
        n = len(session.wrench)
        np.testing.assert_array_equal(session.wrench.force_n, scan.force[:n])
    if session.frames is not None:
        np.testing.assert_array_equal(session.frames.t_ns, scan.t_frames[: len(session.frames)])
        for i, frame in enumerate(session.frames):
            np.testing.assert_array_equal(frame.image, scan.frames[i])


def counts_by_topic(topics: list[str]) -> dict[str, int]:
    return {t: topics.count(t) for t in (POSE_TOPIC, WRENCH_TOPIC, FRAMES_TOPIC)}


def cut(src: Path, at: int, dst: Path) -> Path:
    dst.write_bytes(src.read_bytes()[:at])
    return dst


def patched(src: Path, at: int, value: bytes, dst: Path) -> Path:
    data = bytearray(src.read_bytes())
    data[at : at + len(value)] = value
    dst.write_bytes(bytes(data))
    return dst


def problems(report: ValidationReport, severity: str) -> list[tuple[str, str]]:
    return [(p.where, p.message) for p in report.problems if p.severity == severity]


@pytest.fixture(scope="module")
def scan(tmp_path_factory: pytest.TempPathFactory) -> Scan:
    written = write_scan(tmp_path_factory.mktemp("scan") / "scan.mcap")
    data = written.path.read_bytes()
    assert len(chunk_message_counts(data)) >= 6  # the damage tests below need several chunks
    assert len(messages(data)) == written.total  # the walker sees every message the writer wrote
    return written


# ------------------------------------------------------------------------------------------------- truncation


def test_cut_just_after_the_header(scan: Scan, tmp_path: Path) -> None:
    header = walk(scan.path.read_bytes())[0]
    assert header.op == OP_HEADER
    path = cut(scan.path, header.end, tmp_path / "cut.mcap")
    with pytest.raises(RecordingError) as err:
        open_session(path)
    assert str(err.value) == (
        f"{path}: damaged MCAP with nothing recoverable: the file ends without a footer "
        "(recording was cut short)"
    )


def test_cut_inside_the_header(scan: Scan, tmp_path: Path) -> None:
    header = walk(scan.path.read_bytes())[0]
    path = cut(scan.path, header.offset + 12, tmp_path / "cut.mcap")
    with pytest.raises(RecordingError) as err:
        open_session(path)
    assert str(err.value) == (
        f"{path}: damaged MCAP with nothing recoverable: record at byte 8 (opcode 0x01) "
        f"declares {header.length} bytes but only 3 remain"
    )


def test_cut_at_a_chunk_boundary_recovers_every_complete_message(scan: Scan, tmp_path: Path) -> None:
    data = scan.path.read_bytes()
    third_chunk = [r for r in walk(data) if r.op == OP_CHUNK][2]
    expected = sum(chunk_message_counts(data)[:3])
    assert expected == complete_before(data, third_chunk.end) > 0
    path = cut(scan.path, third_chunk.end, tmp_path / "cut.mcap")
    session = open_or_refuse(path)
    assert session is not None
    assert recovered(session) == expected
    assert session.warnings[0] == (
        f"damaged MCAP: the file ends without a footer (recording was cut short); "
        f"recovered {expected} messages"
    )
    counts = {i.topic: i.count for i in session.streams}
    assert counts == counts_by_topic(scan.topics[:expected])
    assert all(i.declared_count is None for i in session.streams)  # the summary went with the cut
    assert_salvage_is_a_prefix(session, scan)


def _cut_inside_a_chunk(data: bytes, where: str) -> int:
    """A cut inside a chunk with complete messages of that chunk before it ('data') or inside the payload
    of a frame message preceded by complete messages of its chunk ('frame')."""
    records = walk(data)
    for rec in messages(data):
        earlier = [r for r in records if r.op == OP_MESSAGE and r.chunk == rec.chunk and r.end <= rec.offset]
        if rec.chunk < 1 or len(earlier) < 2:
            continue
        if where == "data":
            return rec.offset + 5  # inside the next message's record header
        is_frame = rec.length > 16 * 20  # only frame payloads are this long
        if is_frame:
            return rec.offset + 9 + rec.length // 2
    raise AssertionError(f"no place to cut for {where!r}")


@pytest.mark.parametrize("where", ["data", "frame"], ids=["inside-data-section", "inside-frame-record"])
def test_cut_inside_a_chunk_recovers_its_complete_messages(scan: Scan, tmp_path: Path, where: str) -> None:
    data = scan.path.read_bytes()
    at = _cut_inside_a_chunk(data, where)
    expected = complete_before(data, at)
    path = cut(scan.path, at, tmp_path / "cut.mcap")
    session = open_or_refuse(path)
    if session is None:  # allowed, but only when nothing was recoverable
        assert expected == 0
        return
    assert recovered(session) == expected
    # a topic whose channel record lies beyond the cut cannot be known, so compare the topics with messages
    found = {i.topic: i.count for i in session.streams if i.count}
    assert found == {t: n for t, n in counts_by_topic(scan.topics[:expected]).items() if n}
    assert_salvage_is_a_prefix(session, scan)


def test_cuts_anywhere_give_a_salvage_or_a_recording_error(scan: Scan, tmp_path: Path) -> None:
    data = scan.path.read_bytes()
    data_end = next(r for r in walk(data) if r.op == OP_DATA_END).end
    salvaged = refused = 0
    for at in sorted({int(a) for a in np.linspace(9, data_end, 45, endpoint=False)}):
        path = cut(scan.path, at, tmp_path / f"cut{at}.mcap")
        session = open_or_refuse(path)
        if session is None:
            refused += 1
            continue
        salvaged += 1
        n = recovered(session)
        assert n <= complete_before(data, at), at  # never more than was complete
        assert sum(i.count for i in session.streams) == n
        assert_salvage_is_a_prefix(session, scan)
        path.unlink()
    assert salvaged > 0 and refused > 0


def test_cut_in_the_summary_keeps_every_message(scan: Scan, tmp_path: Path) -> None:
    data = scan.path.read_bytes()
    data_end = next(r for r in walk(data) if r.op == OP_DATA_END)
    path = cut(scan.path, data_end.end + 40, tmp_path / "cut.mcap")
    session = open_or_refuse(path)
    assert session is not None
    assert {i.topic: i.count for i in session.streams} == counts_by_topic(scan.topics)
    assert_salvage_is_a_prefix(session, scan)


# ------------------------------------------------------------------------------------------------------ empty


@pytest.mark.parametrize("suffix", [".mcap", ".bag", ".csv", ".mha"])
def test_empty_file_is_refused(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"scan{suffix}"
    path.write_bytes(b"")
    with pytest.raises(RecordingError) as err:
        open_session(path)
    assert str(err.value) == f"{path}: the file is empty (0 bytes)"
    assert err.value.path == path


def test_zero_message_mcap_opens_with_no_roles(tmp_path: Path) -> None:
    path = tmp_path / "nothing.mcap"
    with SessionWriter(path):
        pass
    session = open_session(path)
    assert session.format == "mcap" and session.streams == () and session.warnings == []
    assert [(r.role, r.topic) for r in session.roles] == [
        ("pose", None),
        ("wrench", None),
        ("frames", None),
        ("probability", None),
    ]
    assert (session.pose, session.wrench, session.frames, session.probability) == (None, None, None, None)
    assert session.duration_s == 0.0
    report = validate_recording(path)
    assert not report.ok
    errors = problems(report, "error")
    assert [where for where, _ in errors] == ["metadata", "pose", "wrench", "frames"]
    assert errors[0][1] == "no session metadata (expected an MCAP metadata record 'spinefuse.session')"
    assert errors[1][1].startswith("no pose stream: looked for geometry_msgs/msg/PoseStamped")
    assert errors[1][1].endswith("; found no topics")
    assert errors[3][1].startswith("neither ultrasound frames nor a probability stream: ")


# --------------------------------------------------------------------------------------------- absurd lengths


def _open_traced(path: Path) -> tuple[Session | None, int]:
    tracemalloc.start()
    try:
        session = open_or_refuse(path)
        if session is not None and session.frames is not None:
            for _ in session.frames:
                pass
        return session, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_absurd_length_of_a_message_inside_a_chunk(scan: Scan, tmp_path: Path) -> None:
    data = scan.path.read_bytes()
    all_messages = messages(data)
    victim = [r for r in all_messages if r.chunk == 1][2]  # after two complete messages of its chunk
    index = all_messages.index(victim)
    assert victim.length < 200  # a pose or wrench, not a frame
    path = patched(scan.path, victim.offset + 1, ABSURD.to_bytes(8, "little"), tmp_path / "absurd.mcap")
    session, peak = _open_traced(path)
    assert peak < 50 * MB
    assert session is not None
    assert recovered(session) == index  # every message before it, its own chunk's included
    chunk = [r for r in walk(data) if r.op == OP_CHUNK][1]
    assert session.warnings[0] == (
        f"damaged MCAP: record at byte {chunk.offset} (opcode 0x06) is corrupt: "
        f"chunk record at {victim.offset} declares {ABSURD} bytes past the chunk end; "
        f"recovered {index} messages"
    )
    declared = {i.topic: (i.declared_count, i.count) for i in session.streams}
    written = counts_by_topic(scan.topics)
    before = counts_by_topic(scan.topics[:index])
    assert declared == {t: (written[t], before[t]) for t in written}
    assert_salvage_is_a_prefix(session, scan)


def test_absurd_length_of_a_top_level_record(scan: Scan, tmp_path: Path) -> None:
    data = scan.path.read_bytes()
    third_chunk = [r for r in walk(data) if r.op == OP_CHUNK][2]
    # the chunk's own records length is intact, so its complete messages are kept too
    expected = sum(chunk_message_counts(data)[:3])
    path = patched(scan.path, third_chunk.offset + 1, ABSURD.to_bytes(8, "little"), tmp_path / "absurd.mcap")
    session, peak = _open_traced(path)
    assert peak < 50 * MB
    assert session is not None
    remain = len(data) - third_chunk.offset - 9
    assert session.warnings[0] == (
        f"damaged MCAP: record at byte {third_chunk.offset} (opcode 0x06) declares "
        f"{ABSURD} bytes but only {remain} remain; recovered {expected} messages"
    )
    assert_salvage_is_a_prefix(session, scan)


def test_absurd_uncompressed_size_of_a_zstd_chunk(tmp_path: Path) -> None:
    scan = write_scan(tmp_path / "zstd.mcap", compression="zstd")
    data = scan.path.read_bytes()
    second_chunk = [r for r in walk(data) if r.op == OP_CHUNK][1]
    raw_size_at = second_chunk.offset + 9 + 16  # message_start_time, message_end_time, uncompressed_size
    path = patched(scan.path, raw_size_at, ABSURD.to_bytes(8, "little"), tmp_path / "absurd.mcap")
    session, peak = _open_traced(path)
    assert peak < 50 * MB
    assert session is not None
    assert recovered(session) == chunk_message_counts(data)[0]
    assert f"chunk declares {ABSURD} uncompressed bytes (limit {2 << 30})" in session.warnings[0]
    assert_salvage_is_a_prefix(session, scan)


# ----------------------------------------------------------------------------------------------------- timing


def test_duplicate_and_out_of_order_wrench_samples(tmp_path: Path) -> None:
    n = 30
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    fz = -10.0 - np.arange(n, dtype=np.float64)  # a value per time: tells which sample was kept
    order = list(range(n))
    order[4], order[5] = order[5], order[4]  # two swaps: 2 samples arrive before their predecessor
    order[20], order[21] = order[21], order[20]
    order.insert(10, 9)  # an exact re-send of sample 9
    order.insert(16, 15)  # and of sample 15
    write_t = t[order]
    write_f = np.c_[np.zeros(len(order)), np.zeros(len(order)), fz[order]]
    write_f = np.vstack([write_f, [[0.0, 0.0, 99.0]]])  # the same time as sample 25, another value
    write_t = np.append(write_t, t[25])
    path = tmp_path / "dup.mcap"
    with SessionWriter(path) as w:
        w.write_pose(
            t, np.c_[np.zeros(n), np.linspace(0, 0.05, n), np.zeros(n)], np.tile([0, 0, 0, 1.0], (n, 1))
        )
        w.write_wrench(write_t, write_f, np.zeros((len(write_t), 3)))
    descents = int(np.count_nonzero(np.diff(write_t) < 0))
    assert descents == 3  # the two swaps and the late conflicting sample

    session = open_session(path)
    info = session.stream("wrench")
    assert info is not None and info.count == n + 3
    assert (info.duplicates, info.conflicts, info.out_of_order) == (2, 1, descents)
    wrench = session.wrench
    assert wrench is not None
    np.testing.assert_array_equal(wrench.t_ns, t)  # sorted, each time once
    assert bool(np.all(np.diff(wrench.t_ns) > 0))
    np.testing.assert_array_equal(wrench.force_n[:, 2], fz)  # the first sample of each time is kept

    warnings = problems(validate_recording(path), "warning")
    assert (WRENCH_TOPIC, "2 duplicate time stamps dropped") in warnings
    assert (WRENCH_TOPIC, "1 samples repeat a time stamp with other values (the first kept)") in warnings
    assert (WRENCH_TOPIC, f"{descents} samples out of time order (sorted)") in warnings


def test_nan_in_the_wrench_is_kept_and_counted(tmp_path: Path) -> None:
    n = 40
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    force = np.c_[np.full(n, 0.5), np.full(n, -0.5), -12.0 - 0.01 * np.arange(n)]
    torque = np.full((n, 3), 0.05)
    force[0, 0] = np.nan  # the first message, which the vectorised decoder cross-checks
    torque[17, 2] = np.nan
    force[n - 1] = np.nan  # the last one, also cross-checked
    path = tmp_path / "nan.mcap"
    with SessionWriter(path) as w:
        w.write_pose(
            t, np.c_[np.zeros(n), np.linspace(0, 0.05, n), np.zeros(n)], np.tile([0, 0, 0, 1.0], (n, 1))
        )
        w.write_wrench(t, force, torque)
    session = open_session(path)
    wrench = session.wrench
    assert wrench is not None and len(wrench) == n
    np.testing.assert_array_equal(np.isnan(wrench.force_n), np.isnan(force))
    np.testing.assert_array_equal(np.isnan(wrench.torque_nm), np.isnan(torque))
    np.testing.assert_array_equal(wrench.force_n, force)  # NaN == NaN here; every other value exact
    assert np.flatnonzero(~wrench.finite).tolist() == [0, 17, n - 1]
    info = session.stream("wrench")
    assert info is not None and info.nonfinite == 3
    assert (WRENCH_TOPIC, "3 samples with NaN or infinite values") in problems(
        validate_recording(path), "warning"
    )


def test_frame_drops_are_reported_as_gaps(tmp_path: Path) -> None:
    nominal = T0 + np.round(np.arange(150) * 1e9 / 30).astype(np.int64)
    dropped = {20, 50, 80, *range(100, 110)}  # three single drops and one run of ten
    kept = [i for i in range(150) if i not in dropped]
    path = tmp_path / "drops.mcap"
    image = np.zeros((4, 4), np.uint8)
    with SessionWriter(path) as w:
        for i in kept:
            w.write_frame(int(nominal[i]), image)
    expected = (
        Gap(int(nominal[19]), int(nominal[21] - nominal[19])),
        Gap(int(nominal[49]), int(nominal[51] - nominal[49])),
        Gap(int(nominal[79]), int(nominal[81] - nominal[79])),
        Gap(int(nominal[99]), int(nominal[110] - nominal[99])),
    )
    session = open_session(path)
    info = session.stream("frames")
    assert info is not None and info.count == 150 - 13
    assert info.gaps == expected
    assert [round(g.duration_ns / 1e6, 1) for g in info.gaps] == [66.7, 66.7, 66.7, 366.7]
    longest = (nominal[110] - nominal[99]) / 1e9
    assert (FRAMES_TOPIC, f"4 frame drops (longest {longest:.3f} s)") in problems(
        validate_recording(path), "warning"
    )


# ----------------------------------------------------------------------------------------------- plausibility


def _pose_and_wrench(path: Path, position: npt.NDArray[np.float64]) -> Path:
    n = len(position)
    t = T0 + np.arange(n, dtype=np.int64) * 10_000_000
    with SessionWriter(path) as w:
        w.write_pose(t, position, np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)))
        w.write_wrench(t, np.tile([0.0, 0.0, -12.0], (n, 1)), np.zeros((n, 3)))
    return path


def test_a_robot_that_never_moves_is_an_error(tmp_path: Path) -> None:
    path = _pose_and_wrench(tmp_path / "still.mcap", np.tile([0.45, 0.10, 0.21], (50, 1)))
    report = validate_recording(path)
    assert not report.ok
    assert (POSE_TOPIC, "the robot never moves (probe travels 0.0 mm)") in problems(report, "error")


def test_a_robot_that_moves_is_not_reported_as_still(tmp_path: Path) -> None:
    position = np.c_[np.full(50, 0.45), np.linspace(0.10, 0.15, 50), np.full(50, 0.21)]
    report = validate_recording(_pose_and_wrench(tmp_path / "moving.mcap", position))
    assert not [
        p.message for p in report.problems if "never moves" in p.message or "millimetres" in p.message
    ]


def test_positions_in_millimetres_stored_as_metres(tmp_path: Path) -> None:
    position = np.c_[np.full(50, 300.0), np.linspace(100.0, 400.0, 50), np.full(50, 210.0)]
    report = validate_recording(_pose_and_wrench(tmp_path / "mm.mcap", position))
    assert not report.ok
    expected = "positions reach 400.0 m from the base: millimetres stored as metres?"
    assert (POSE_TOPIC, expected) in problems(report, "error")


# --------------------------------------------------------------------------------------------- not recordings


def _random_file(path: Path, seed: int = 3) -> Path:
    path.write_bytes(np.random.default_rng(seed).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    return path


def test_random_bytes_with_an_unknown_suffix(tmp_path: Path) -> None:
    path = _random_file(tmp_path / "scan.xyz")
    with pytest.raises(RecordingError) as err:
        open_session(path)
    assert str(err.value) == (
        f"{path}: cannot tell the recording format: its suffix is not one of "
        ".bag, .csv, .db3, .mcap, .mha, .mhd, .tsv, .txt"
    )


def test_random_bytes_named_mcap(tmp_path: Path) -> None:
    path = _random_file(tmp_path / "scan.mcap")
    with pytest.raises(RecordingError) as err:
        open_session(path)
    assert (
        str(err.value) == f"{path}: cannot tell the recording format: its first bytes match no known format"
    )
    with pytest.raises(RecordingError) as forced:
        open_session(path, fmt="mcap")
    assert str(forced.value) == f"{path}: not an MCAP file (the MCAP magic bytes are missing)"


def test_a_folder_that_is_not_a_bag(tmp_path: Path) -> None:
    folder = tmp_path / "notes"
    folder.mkdir()
    (folder / "readme.txt").write_text("not a recording\n")
    with pytest.raises(RecordingError) as err:
        open_session(folder)
    assert (
        str(err.value) == f"{folder}: a folder without metadata.yaml or .db3/.mcap storage files is not a bag"
    )


# ------------------------------------------------------------------------------------------- malformed images


def _store() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _header(store: Any, t_ns: int, frame_id: str) -> Any:
    types = store.types
    stamp = types["builtin_interfaces/msg/Time"](sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
    return types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def _image(store: Any, t_ns: int, height: int, width: int, encoding: str, step: int, nbytes: int) -> Any:
    data = (np.arange(nbytes) % 256).astype(np.uint8)
    return store.types["sensor_msgs/msg/Image"](
        header=_header(store, t_ns, "probe"),
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=0,
        step=step,
        data=data,
    )


def _pose(store: Any, t_ns: int, y: float) -> Any:
    types = store.types
    pose = types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=0.4, y=y, z=0.2),
        orientation=types["geometry_msgs/msg/Quaternion"](x=0, y=0, z=0, w=1),
    )
    return types["geometry_msgs/msg/PoseStamped"](header=_header(store, t_ns, "base"), pose=pose)


def write_raw(path: Path, store: Any, items: list[tuple[str, str, int, Any]]) -> Path:
    """An MCAP (ros2 profile, CDR) of message objects, whatever they hold: (topic, msgtype, log time, msg)."""
    from mcap.writer import Writer

    with path.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="ros2", library="spinefuse tests")
        channels: dict[str, int] = {}
        for topic, msgtype, t, msg in items:
            if topic not in channels:
                text, _ = store.generate_msgdef(msgtype, ros_version=2)
                schema = writer.register_schema(msgtype, "ros2msg", text.encode())
                channels[topic] = writer.register_channel(topic, "cdr", schema)
            payload = bytes(store.serialize_cdr(msg, msgtype))
            writer.add_message(channels[topic], log_time=t, publish_time=t, data=payload)
        writer.finish()  # type: ignore[no-untyped-call]
    return path


def _images_with_pose(path: Path, images: list[Any]) -> Path:
    store = _store()
    items = [
        (
            POSE_TOPIC,
            "geometry_msgs/msg/PoseStamped",
            T0 + i * 10_000_000,
            _pose(store, T0 + i * 10_000_000, 0.001 * i),
        )
        for i in range(20)
    ]
    items += [
        (FRAMES_TOPIC, "sensor_msgs/msg/Image", T0 + i * 33_333_333, image) for i, image in enumerate(images)
    ]
    return write_raw(path, store, sorted(items, key=lambda item: item[2]))


MALFORMED: dict[str, tuple[tuple[int, int, str, int, int], str]] = {
    # name: ((height, width, encoding, step, bytes), what follows "cannot decode sensor_msgs/msg/Image: ")
    "step-too-small": (
        (10, 12, "mono8", 8, 120),
        "frame 0: image data of 120 bytes does not hold 10×12 mono8 with step 8",
    ),
    "data-too-short": (
        (10, 12, "mono8", 12, 100),
        "frame 0: image data of 100 bytes does not hold 10×12 mono8 with step 12",
    ),
    "mono16-odd-step": (
        (10, 12, "mono16", 12, 240),
        "frame 0: image data of 240 bytes does not hold 10×12 mono16 with step 12",
    ),
    "unknown-encoding": (
        (10, 12, "yuv422", 24, 240),
        "frame 0: unsupported image encoding 'yuv422' "
        "(supported: mono8, 8uc1, mono16, 16uc1, rgb8, bgr8, rgba8, bgra8, 8uc3)",
    ),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_malformed_images_are_refused_for_their_topic(tmp_path: Path, case: str) -> None:
    (height, width, encoding, step, nbytes), why = MALFORMED[case]
    store = _store()
    images = [_image(store, T0 + i * 33_333_333, height, width, encoding, step, nbytes) for i in range(5)]
    path = _images_with_pose(tmp_path / f"{case}.mcap", images)
    session = open_session(path)
    assert session.frames is None
    info = {i.topic: i for i in session.streams}[FRAMES_TOPIC]
    assert info.role is None and info.count == 5
    assert info.error == f"cannot decode sensor_msgs/msg/Image: {why}"
    assert f"{FRAMES_TOPIC}: {info.error}" in session.warnings
    frames_role = next(r for r in session.roles if r.role == "frames")
    assert frames_role.topic is None
    assert frames_role.reason.endswith(f"unusable candidates: {FRAMES_TOPIC}: {info.error}")
    assert session.pose is not None and len(session.pose) == 20  # the rest of the session is intact


def test_a_malformed_later_frame_raises_a_decode_error(tmp_path: Path) -> None:
    store = _store()
    images = [_image(store, T0 + i * 33_333_333, 10, 12, "mono8", 12, 120) for i in range(5)]
    images[3] = _image(store, T0 + 3 * 33_333_333, 10, 12, "mono8", 12, 60)
    path = _images_with_pose(tmp_path / "later.mcap", images)
    session = open_session(path)
    assert session.frames is not None and len(session.frames) == 5
    np.testing.assert_array_equal(session.frames[2].image, (np.arange(120) % 256).reshape(10, 12))
    with pytest.raises(DecodeError) as err:
        session.frames[3]
    assert str(err.value).startswith(f"{path}, topic '{FRAMES_TOPIC}': ")
    with pytest.raises(DecodeError):
        list(session.frames)


# ---------------------------------------------------------------------------------------------- corrupt bytes


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_corrupt_compressed_chunk_is_salvaged(tmp_path: Path, compression: str) -> None:
    scan = write_scan(tmp_path / f"{compression}.mcap", compression=compression)
    data = scan.path.read_bytes()
    second_chunk = [r for r in walk(data) if r.op == OP_CHUNK][1]
    # the compressed records start after 4 u64/u32 fields, the compression name and the records length;
    # their first bytes are the zstd / lz4 frame magic, which no decompressor gets past
    records_at = second_chunk.offset + 9 + 32 + len(compression) + 8
    assert data[records_at : records_at + 4] in (b"\x28\xb5\x2f\xfd", b"\x04\x22\x4d\x18")
    path = patched(scan.path, records_at, b"\x00" * 4, tmp_path / "corrupt.mcap")
    session = open_or_refuse(path)
    assert session is not None  # the first chunk is intact
    assert recovered(session) == chunk_message_counts(data)[0]
    assert_salvage_is_a_prefix(session, scan)


def test_corrupt_summary_channel_record(scan: Scan, tmp_path: Path) -> None:
    data = scan.path.read_bytes()
    records = walk(data)
    data_end = next(r for r in records if r.op == OP_DATA_END)
    channel = next(r for r in records if r.op == OP_CHANNEL and r.offset > data_end.offset)
    topic_len_at = channel.offset + 9 + 2 + 2  # after the channel id and schema id
    path = patched(scan.path, topic_len_at, (0x00FFFFFF).to_bytes(4, "little"), tmp_path / "summary.mcap")
    session = open_or_refuse(path)
    assert session is not None  # the data section is intact and declares every channel itself
    assert {i.topic: i.count for i in session.streams} == counts_by_topic(scan.topics)


def test_corrupt_cdr_payload_of_a_pose_message(scan: Scan, tmp_path: Path) -> None:
    first = messages(scan.path.read_bytes())[0]
    assert scan.topics[0] == POSE_TOPIC
    payload_at = first.offset + 9 + 22
    path = patched(scan.path, payload_at, b"\x07\x07", tmp_path / "cdr.mcap")  # the CDR encapsulation id
    session = open_or_refuse(path)
    if session is not None:
        info = {i.topic: i for i in session.streams}[POSE_TOPIC]
        assert info.error is not None and "geometry_msgs/msg/PoseStamped" in info.error


def test_log_time_beyond_int64(scan: Scan, tmp_path: Path) -> None:
    victim = messages(scan.path.read_bytes())[2]
    log_time_at = victim.offset + 9 + 2 + 4  # after channel id and sequence
    path = patched(scan.path, log_time_at, b"\xff" * 8, tmp_path / "time.mcap")
    session = open_or_refuse(path)
    if session is not None:
        assert session.pose is None or int(session.pose.t_ns.max()) < 2**63 - 1


def test_message_record_shorter_than_its_header(scan: Scan, tmp_path: Path) -> None:
    index = 3
    victim = messages(scan.path.read_bytes())[index]
    assert scan.topics[index] == POSE_TOPIC
    path = patched(scan.path, victim.offset + 1, (10).to_bytes(8, "little"), tmp_path / "short.mcap")
    session = open_or_refuse(path)
    assert session is not None
    assert recovered(session) == index
    info = session.stream("pose")
    assert info is not None and session.pose is not None
    assert info.count == len(session.pose) == index


def test_labels_attachment_that_is_not_utf8(tmp_path: Path) -> None:
    scan = write_scan(tmp_path / "labels.mcap", labels={"annotator": "xxxxxxxx", "levels": []})
    data = scan.path.read_bytes()
    at = data.index(b'"xxxxxxxx"') + 3
    path = patched(scan.path, at, b"\xff", tmp_path / "bad-labels.mcap")
    session = open_or_refuse(path)
    assert session is not None and session.labels is None
    assert any(
        w.startswith("attachment 'labels.json' is not a valid labels document") for w in session.warnings
    )


# ------------------------------------------------------------------------------------------------- real files


@pytest.fixture(scope="module")
def recordings() -> Path:
    if not RECORDINGS.is_dir():
        pytest.skip(f"real recordings folder {RECORDINGS} is absent")
    return RECORDINGS


@pytest.mark.external
def test_qoi_compressed_images_are_refused_for_their_topic(recordings: Path) -> None:
    session = open_session(recordings / "qoi_image_transport" / "compressed.bag")
    assert session.format == "rosbag1"
    assert session.frames is None
    assert next(r for r in session.roles if r.role == "frames").topic is None
    (info,) = session.streams
    assert info.topic == "/spot/camera/hand_color/image/qoi" and info.count == 1
    assert info.error == (
        "cannot decode sensor_msgs/msg/CompressedImage: frame 0: compressed image format 'qoi; rgb8' "
        "is not supported (jpeg and png are)"
    )


CV_TOPICS = {
    "/spot/camera/hand_mono/image/cv": ((171, 224), np.uint8),  # 'mono8; jpeg compressed '
    "/spot/camera/frontleft/image/cv": ((480, 640), np.uint8),  # 'mono8; jpeg compressed '
    "/spot/camera/hand_color/image/cv": ((480, 640, 3), np.uint8),  # 'rgb8; jpeg compressed bgr8'
    "/spot/depth/frontleft/image/cv": ((240, 424), np.uint16),  # '16UC1; png compressed '
}


@pytest.mark.external
@pytest.mark.parametrize("topic", list(CV_TOPICS))
def test_cv_image_transport_compressed_images_decode(recordings: Path, topic: str) -> None:
    shape, dtype = CV_TOPICS[topic]
    session = open_session(
        recordings / "cv_image_transport" / "compressed.bag", OpenOptions(frames_topic=topic)
    )
    frames = session.frames
    assert frames is not None and frames.topic == topic and len(frames) == 1
    image = frames[0].image
    assert image.shape == shape and image.dtype == dtype
    assert frames.shape == shape
    info = session.stream("frames")
    assert info is not None and info.error is None and info.frame_shape == shape
    if dtype == np.uint16:
        assert int(image.max()) > 255  # real 16-bit depth, not squeezed to 8 bits
    if len(shape) == 3:
        assert not np.array_equal(image[..., 0], image[..., 2])  # colour, not grey in three planes


@pytest.mark.external
def test_real_empty_bag(recordings: Path) -> None:
    path = recordings / "rosbag.js" / "empty-file.bag"
    with pytest.raises(RecordingError) as err:
        open_session(path)
    assert str(err.value) == f"{path}: the file is empty (0 bytes)"


@pytest.mark.external
@pytest.mark.parametrize("name", ["rosbag.js/no-messages.bag", "foxglove-sdk/empty.mcap"])
def test_real_recordings_without_messages(recordings: Path, name: str) -> None:
    session = open_session(recordings / name)
    assert sum(i.count for i in session.streams) == 0
    assert all(r.topic is None for r in session.roles) and len(session.roles) == 4
    assert session.warnings == []
    assert not validate_recording(recordings / name).ok


@pytest.mark.external
def test_service_only_mcap(recordings: Path) -> None:
    session = open_session(recordings / "ros2_rosbag2/rosbag2_cpp/test/rosbag2_cpp/bags/only_services.mcap")
    assert [(i.topic, i.msgtype, i.count, i.declared_count, i.role) for i in session.streams] == [
        ("/add_two_ints/_service_event", "example_interfaces/srv/AddTwoInts_Event", 12, 12, None)
    ]
    assert all(r.topic is None for r in session.roles)
    pose = next(r for r in session.roles if r.role == "pose")
    assert pose.reason.endswith("; found example_interfaces/srv/AddTwoInts_Event")


WRONG_RMW = "ros2_rosbag2/rosbag2_tests/resources/mcap/wrong_rmw_test"


@pytest.mark.external
def test_bag_folder_with_a_wrong_serialization_format(recordings: Path) -> None:
    path = recordings / WRONG_RMW
    with pytest.raises(RecordingError) as err:
        open_session(path)
    assert str(err.value).startswith(f"{path}: ")
    assert "wrong_format" in err.value.detail


@pytest.mark.external
def test_mcap_with_a_wrong_message_encoding(recordings: Path) -> None:
    session = open_session(recordings / WRONG_RMW / "wrong_rmw_test_0.mcap")
    why = "message encoding 'wrong_format' is not supported (cdr, ros1, json are)"
    assert {(i.topic, i.count, i.error) for i in session.streams} == {
        ("/test_topic", 3, why),
        ("/array_topic", 4, why),
    }
    assert all(r.topic is None for r in session.roles)


@pytest.mark.external
def test_bag_folder_whose_metadata_hides_its_messages(recordings: Path) -> None:
    session = open_session(recordings / "ros2_rosbag2/rosbag2_py/test/resources/mcap/talker")
    assert session.format == "rosbag2"
    assert sum(i.count for i in session.streams) == 20
    assert {i.topic: i.count for i in session.streams} == {
        "/topic": 10,
        "/rosout": 10,
        "/parameter_events": 0,
    }
    assert session.warnings == [
        "metadata.yaml declares 20 messages but 0 were read through it; read the storage "
        "files directly instead (20 messages)"
    ]


@pytest.mark.external
def test_truncated_copy_of_a_real_mcap(recordings: Path, tmp_path: Path) -> None:
    source = recordings / "ros2_rosbag2/rosbag2_cpp/test/rosbag2_cpp/bags/only_topics.mcap"
    copy = tmp_path / "only_topics.mcap"
    shutil.copyfile(source, copy)
    data = copy.read_bytes()
    for at in (len(data) // 4, len(data) // 2, len(data) - 100):
        path = cut(copy, at, tmp_path / f"cut{at}.mcap")
        session = open_or_refuse(path)
        if session is not None:
            assert sum(i.count for i in session.streams) <= complete_before(data, at)
