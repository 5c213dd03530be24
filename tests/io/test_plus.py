"""Tests of the PLUS sequence metafile reader on synthetic files and on the real phantom recording."""

from __future__ import annotations

import json
import math
import tracemalloc
import zlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from spinefuse.errors import DecodeError, RecordingError, RoleError
from spinefuse.io import plus
from spinefuse.io.options import OpenOptions
from spinefuse.io.plus import open_plus, read_header, rotation_to_quaternion
from spinefuse.io.session import Gap

EXTERNAL = Path(__file__).resolve().parents[2] / ".." / "shared" / "external"
PHANTOM = EXTERNAL / "spine-us" / "SpinePhantomFreehand.igs.mha"

N, H, W = 5, 3, 4
TIMES_S = [10.0, 10.1, 10.2, 10.3, 10.4]


def rot_z(deg: float) -> npt.NDArray[np.float64]:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def transform(rotation: npt.NDArray[np.float64], t_mm: Sequence[float]) -> str:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rotation, t_mm
    return " ".join(repr(float(v)) for v in m.ravel())


def volume(n: int = N, dtype: npt.DTypeLike = np.uint8) -> npt.NDArray[np.generic]:
    """Pixel (row, column) of frame k holds k*40 + row*10 + column (k < 6 fits in uint8)."""
    k, r, c = np.meshgrid(np.arange(n), np.arange(H), np.arange(W), indexing="ij")
    return (k * 40 + r * 10 + c).astype(dtype)


def write_sequence(
    path: Path,
    images: npt.NDArray[np.generic] | None = None,
    *,
    compress: bool = False,
    raw_file: str | None = None,
    times: Sequence[float | None] = TIMES_S,
    transforms: dict[str, list[tuple[str, str]]] | None = None,
    image_status: Sequence[str] | None = None,
    element_type: str = "MET_UCHAR",
    msb: bool = False,
) -> Path:
    """Write a PLUS sequence file; `transforms` maps a name to per-frame (matrix text, status)."""
    images = volume(len(times)) if images is None else images
    n = images.shape[0]
    if transforms is None:
        transforms = {
            "ProbeToTracker": [(transform(rot_z(90), (100.0 * k, -20.0, 5.5)), "OK") for k in range(n)],
            "StylusToTracker": [(transform(np.eye(3), (1.0, 2.0, 3.0)), "OK") for _ in range(n)],
        }
    data = images.astype(images.dtype.newbyteorder(">" if msb else "<")).tobytes()
    if compress:
        data = zlib.compress(data)
    lines = ["ObjectType = Image", "NDims = 3", "BinaryData = True", f"BinaryDataByteOrderMSB = {msb}"]
    lines += [f"CompressedData = {compress}"] + ([f"CompressedDataSize = {len(data)}"] if compress else [])
    lines += [f"DimSize = {W} {H} {n}", f"ElementType = {element_type}", "ElementSpacing = 0.2 0.2 1"]
    lines += ["UltrasoundImageOrientation = MF"]
    for k in range(n):
        for name, samples in transforms.items():
            matrix, status = samples[k]
            lines += [
                f"Seq_Frame{k:04d}_{name}Transform = {matrix}",
                f"Seq_Frame{k:04d}_{name}TransformStatus = {status}",
            ]
        if times[k] is not None:
            lines.append(f"Seq_Frame{k:04d}_Timestamp = {times[k]}")
        lines.append(f"Seq_Frame{k:04d}_ImageStatus = {image_status[k] if image_status else 'OK'}")
    lines.append(f"ElementDataFile = {raw_file or 'LOCAL'}")
    header = ("\n".join(lines) + "\n").encode("latin-1")
    if raw_file:
        path.write_bytes(header)
        (path.parent / raw_file).write_bytes(data)
    else:
        path.write_bytes(header + data)
    return path


def replace_bytes(path: Path, old: bytes, new: bytes) -> Path:
    content = path.read_bytes()
    assert old in content
    path.write_bytes(content.replace(old, new, 1))
    return path


@pytest.fixture(params=["raw", "zlib", "mhd"])
def sequence(request: pytest.FixtureRequest, tmp_path: Path) -> Path:
    """The same synthetic recording as uncompressed .mha, zlib .mha and .mhd + .raw."""
    if request.param == "mhd":
        return write_sequence(tmp_path / "scan.mhd", raw_file="scan.raw")
    return write_sequence(tmp_path / "scan.igs.mha", compress=request.param == "zlib")


def test_frames_pixels_and_shape(sequence: Path) -> None:
    session = open_plus(sequence, OpenOptions())
    assert session.format == "plus" and session.source == sequence
    assert session.frames is not None and len(session.frames) == N
    assert session.frames.shape == (H, W) and session.frames.encoding == "mono8"
    expected = volume()
    for k in (0, 3, N - 1):
        image = session.frames[k].image
        assert image.shape == (H, W) and image.dtype == np.uint8
        np.testing.assert_array_equal(image, expected[k])
    assert session.frames[2].image[1, 3] == (2 * 40 + 1 * 10 + 3)
    assert session.warnings == []


def test_random_access_equals_streaming(sequence: Path) -> None:
    frames = open_plus(sequence, OpenOptions()).frames
    assert frames is not None
    streamed = [f.image for f in frames]
    for k in (4, 1, 1, 3, 0, 2, 4):  # backwards, repeated and forwards
        np.testing.assert_array_equal(frames[k].image, streamed[k])
    np.testing.assert_array_equal(frames[-1].image, streamed[-1])
    view = frames[1:4]
    assert len(view) == 3 and list(view.t_ns) == list(frames.t_ns[1:4])
    for got, want in zip(view, streamed[1:4], strict=True):
        np.testing.assert_array_equal(got.image, want)
    batches = list(frames.iter_batches(2))
    assert [len(b) for b in batches] == [2, 2, 1]
    frames[0].image[:] = 255  # returned arrays are the caller's own
    np.testing.assert_array_equal(frames[0].image, streamed[0])


def test_timestamps_in_ns(sequence: Path) -> None:
    session = open_plus(sequence, OpenOptions(time_base="header"))
    assert session.time_base == "header"
    want = [10_000_000_000, 10_100_000_000, 10_200_000_000, 10_300_000_000, 10_400_000_000]
    assert session.frames is not None and list(session.frames.t_ns) == want
    assert session.pose is not None and list(session.pose.t_ns) == want
    assert session.frames.t_ns.dtype == np.int64
    assert session.start_ns == want[0] and session.end_ns == want[-1]
    info = session.stream("frames")
    assert info is not None and info.rate_hz == pytest.approx(10.0)


def test_timestamp_rounding(tmp_path: Path) -> None:
    path = write_sequence(tmp_path / "t.mha", volume(2), times=[215.102186, 216.947186])
    frames = open_plus(path, OpenOptions()).frames
    assert frames is not None and list(frames.t_ns) == [215_102_186_000, 216_947_186_000]


def test_pose_in_metres_and_quaternion(sequence: Path) -> None:
    session = open_plus(sequence, OpenOptions())
    pose = session.pose
    assert pose is not None and len(pose) == N
    want = np.array([[0.1 * k, -0.02, 0.0055] for k in range(N)])
    np.testing.assert_allclose(pose.position_m, want, rtol=0, atol=1e-12)
    half = math.sqrt(0.5)
    np.testing.assert_allclose(pose.orientation_xyzw, np.tile([0.0, 0.0, half, half], (N, 1)), atol=1e-12)
    assert pose.topic == "ProbeToTrackerTransform"
    assert (pose.frame_id, pose.child_frame_id) == ("Tracker", "Probe")
    assert pose.path_length_m() == pytest.approx(0.4)


def test_rotation_to_quaternion_known_and_random() -> None:
    half = math.sqrt(0.5)
    x180 = np.diag([1.0, -1.0, -1.0])
    known = np.stack([np.eye(3), rot_z(90), x180, rot_z(180), rot_z(-90) * 2.0])  # last one scaled ×2
    want = np.array([[0, 0, 0, 1], [0, 0, half, half], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, -half, half]])
    np.testing.assert_allclose(rotation_to_quaternion(known), want, atol=1e-12)
    rng = np.random.default_rng(3)
    q = rng.normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    mats = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=1),
        ],
        axis=1,
    )
    got = rotation_to_quaternion(mats)
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-12)
    assert np.all(got[:, 3] >= 0)
    np.testing.assert_allclose(got, q * np.sign(q[:, 3:]), atol=1e-12)


def test_invalid_transforms_are_skipped(tmp_path: Path) -> None:
    statuses = ["OK", "INVALID", "OK", "INVALID", "OK"]
    probe = [(transform(np.eye(3), (10.0 * k, 0.0, 0.0)), s) for k, s in enumerate(statuses)]
    path = write_sequence(tmp_path / "s.mha", compress=True, transforms={"ProbeToTracker": probe})
    session = open_plus(path, OpenOptions())
    assert session.pose is not None and len(session.pose) == 3
    np.testing.assert_allclose(session.pose.position_m[:, 0], [0.0, 0.02, 0.04])
    assert list(session.pose.t_ns) == [10_000_000_000, 10_200_000_000, 10_400_000_000]
    info = session.stream("pose")
    assert info is not None and (info.count, info.declared_count) == (3, 5)
    assert any("skipped 2" in w for w in session.warnings)
    assert session.frames is not None and len(session.frames) == 5  # images do not depend on the tracker


@pytest.mark.parametrize("compress", [False, True])
def test_frames_with_bad_image_status_are_skipped(tmp_path: Path, compress: bool) -> None:
    status = ["OK", "INVALID", "OK", "OK", "MISSING"]
    path = write_sequence(tmp_path / "s.mha", compress=compress, image_status=status)
    session = open_plus(path, OpenOptions())
    frames = session.frames
    assert frames is not None and len(frames) == 3
    assert list(frames.t_ns) == [10_000_000_000, 10_200_000_000, 10_300_000_000]
    expected = volume()
    for got, k in zip(frames, (0, 2, 3), strict=True):
        np.testing.assert_array_equal(got.image, expected[k])
    np.testing.assert_array_equal(frames[2].image, expected[3])
    np.testing.assert_array_equal(frames[0].image, expected[0])
    assert any("skipped 2 of 5 frames" in w for w in session.warnings)
    info = session.stream("frames")
    assert info is not None and (info.count, info.declared_count) == (3, 5)


def test_gap_in_timestamps_is_reported(tmp_path: Path) -> None:
    times = [round(0.1 * k, 1) for k in range(20)] + [round(3.5 + 0.1 * k, 1) for k in range(20)]
    path = write_sequence(tmp_path / "g.mha", volume(len(times)), times=times, compress=True)
    session = open_plus(path, OpenOptions())
    for role in ("frames", "pose"):
        info = session.stream(role)
        assert info is not None and info.count == 40
        assert info.gaps == (Gap(1_900_000_000, 1_600_000_000),)
        assert info.rate_hz is not None and 5.0 < info.rate_hz <= 10.0 + 1e-9
    json.dumps(session.summary())


def test_out_of_order_frames_are_sorted(tmp_path: Path) -> None:
    times = [10.0, 10.2, 10.1, 10.3, 10.4]
    path = write_sequence(tmp_path / "o.mha", times=times, compress=True)
    session = open_plus(path, OpenOptions())
    frames = session.frames
    assert frames is not None and list(np.diff(frames.t_ns) > 0) == [True] * 4
    info = session.stream("frames")
    assert info is not None and info.out_of_order == 1
    expected = volume()
    for got, k in zip(frames, (0, 2, 1, 3, 4), strict=True):
        np.testing.assert_array_equal(got.image, expected[k])
    np.testing.assert_array_equal(frames[2].image, expected[1])


def test_streams_and_roles(sequence: Path) -> None:
    session = open_plus(sequence, OpenOptions())
    by_topic = {s.topic: s for s in session.streams}
    assert set(by_topic) == {"image", "ProbeToTrackerTransform", "StylusToTrackerTransform"}
    assert by_topic["image"].msgtype == "plus/Image" and by_topic["image"].frame_shape == (H, W)
    assert by_topic["ProbeToTrackerTransform"].role == "pose"
    assert by_topic["StylusToTrackerTransform"].role is None
    assert by_topic["StylusToTrackerTransform"].msgtype == "plus/Transform"
    roles = {r.role: r for r in session.roles}
    assert set(roles) == {"pose", "frames", "wrench", "probability"}
    assert roles["pose"].topic == "ProbeToTrackerTransform"
    assert roles["pose"].candidates == ("StylusToTrackerTransform",) and roles["pose"].reason
    assert roles["frames"].topic == "image"
    assert (
        roles["wrench"].topic is None
        and roles["wrench"].reason == "PLUS sequence files carry no force/torque"
    )
    assert roles["probability"].topic is None


def _names(names: list[str], invalid: Sequence[str] = ()) -> dict[str, list[tuple[str, str]]]:
    return {
        n: [
            (transform(np.eye(3), (float(i), 0.0, 0.0)), "INVALID" if n in invalid else "OK")
            for _ in range(N)
        ]
        for i, n in enumerate(names)
    }


@pytest.mark.parametrize(
    ("names", "invalid", "chosen"),
    [
        (["AToB", "ProbeToReference", "ProbeToTracker"], [], "ProbeToTrackerTransform"),
        (["AToB", "ProbeToReference", "ProbeToTracker"], ["ProbeToTracker"], "ProbeToReferenceTransform"),
        (["AToB", "ProbeToWorld", "ZProbeToTable"], [], "ProbeToWorldTransform"),
        (["ZetaToTracker", "StylusToTracker"], [], "StylusToTrackerTransform"),
        (["ZetaToTracker", "StylusToTracker"], ["StylusToTracker"], "ZetaToTrackerTransform"),
    ],
)
def test_transform_choice(tmp_path: Path, names: list[str], invalid: list[str], chosen: str) -> None:
    path = write_sequence(tmp_path / "c.mha", transforms=_names(names, invalid))
    session = open_plus(path, OpenOptions())
    assert session.pose is not None and session.pose.topic == chosen
    role = next(r for r in session.roles if r.role == "pose")
    assert role.topic == chosen and set(role.candidates) == {f"{n}Transform" for n in names} - {chosen}


@pytest.mark.parametrize("override", ["StylusToTracker", "StylusToTrackerTransform"])
def test_pose_topic_override(tmp_path: Path, override: str) -> None:
    path = write_sequence(tmp_path / "c.mha", transforms=_names(["ProbeToTracker", "StylusToTracker"]))
    session = open_plus(path, OpenOptions(pose_topic=override))
    assert session.pose is not None and session.pose.topic == "StylusToTrackerTransform"
    np.testing.assert_allclose(session.pose.position_m[0], [0.001, 0.0, 0.0])
    with pytest.raises(RoleError, match="NoSuch"):
        open_plus(path, OpenOptions(pose_topic="NoSuchToTracker"))


def test_no_usable_transform(tmp_path: Path) -> None:
    path = write_sequence(tmp_path / "n.mha", transforms=_names(["ProbeToTracker"], ["ProbeToTracker"]))
    session = open_plus(path, OpenOptions())
    assert session.pose is None and session.frames is not None
    assert next(r for r in session.roles if r.role == "pose").topic is None
    assert any("no pose" in w for w in session.warnings)


def test_override_to_transform_without_ok_samples(tmp_path: Path) -> None:
    transforms = _names(["ProbeToTracker", "StylusToTracker"], ["StylusToTracker"])
    path = write_sequence(tmp_path / "c.mha", transforms=transforms)
    session = open_plus(path, OpenOptions(pose_topic="StylusToTracker"))
    assert session.pose is None
    assert next(r for r in session.roles if r.role == "pose").topic is None
    assert any("StylusToTrackerTransform has no OK sample" in w for w in session.warnings)


def test_uint16_big_endian(tmp_path: Path) -> None:
    images = volume(dtype=np.uint16) + 1000
    path = write_sequence(tmp_path / "u.mha", images, element_type="MET_USHORT", msb=True, compress=True)
    frames = open_plus(path, OpenOptions()).frames
    assert frames is not None and frames.encoding == "mono16"
    got = frames[4].image
    assert got.dtype == np.uint16 and got.dtype.isnative
    np.testing.assert_array_equal(got, images[4])
    assert int(got[2, 3]) == 1000 + 4 * 40 + 23


def test_small_read_chunks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Inflating through many tiny reads gives the same frames (chunk boundaries inside frames)."""
    monkeypatch.setattr(plus, "_CHUNK", 7)
    images = np.random.default_rng(0).integers(0, 255, size=(N, H, W), dtype=np.uint8)
    frames = open_plus(write_sequence(tmp_path / "r.mha", images, compress=True), OpenOptions()).frames
    assert frames is not None
    np.testing.assert_array_equal(np.stack([f.image for f in frames]), images)
    np.testing.assert_array_equal(frames[3].image, images[3])


def test_streaming_does_not_hold_the_volume(tmp_path: Path) -> None:
    """Iterating a zlib volume of 8 MB holds about one read chunk (256 KiB) and a frame."""
    n, size = 120, 256
    images = np.random.default_rng(4).integers(0, 255, size=(n, size, size), dtype=np.uint8)
    path = tmp_path / "big.mha"
    header = (
        f"NDims = 3\nDimSize = {size} {size} {n}\nElementType = MET_UCHAR\nCompressedData = True\n"
        + "".join(f"Seq_Frame{k:04d}_Timestamp = {k * 0.05}\n" for k in range(n))
        + "ElementDataFile = LOCAL\n"
    )
    path.write_bytes(header.encode() + zlib.compress(images.tobytes(), 1))
    checksums = [int(im.sum()) for im in images]
    del images
    frames = open_plus(path, OpenOptions()).frames
    assert frames is not None
    tracemalloc.start()
    try:
        got = [int(f.image.sum()) for f in frames]
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert got == checksums
    assert peak < 2**20, peak


def test_header_fields(tmp_path: Path) -> None:
    head = read_header(write_sequence(tmp_path / "h.mha", compress=True))
    assert (head.width, head.height, head.count, head.channels) == (W, H, N, 1)
    assert head.fields["UltrasoundImageOrientation"] == "MF" and head.fields["ElementSpacing"] == "0.2 0.2 1"
    assert head.frames[2]["Timestamp"] == "10.2" and head.frame_shape == (H, W)


# Bad input: each case names the file and what was wrong.


def _bad(path: Path, match: str, error: type[RecordingError] = RecordingError) -> None:
    with pytest.raises(error, match=match) as info:
        open_plus(path, OpenOptions())
    assert str(path) in str(info.value) and info.value.path == path


def test_bad_header_cases(tmp_path: Path) -> None:
    def fresh(name: str) -> Path:
        return write_sequence(tmp_path / f"{name}.mha")

    p = fresh("noelem")
    p.write_bytes(p.read_bytes().split(b"ElementDataFile")[0])
    _bad(p, "ElementDataFile")
    _bad(replace_bytes(fresh("nodim"), b"DimSize = 4 3 5\n", b""), "no DimSize")
    _bad(replace_bytes(fresh("dimtext"), b"DimSize = 4 3 5", b"DimSize = 4 three 5"), "integers")
    _bad(replace_bytes(fresh("dimcount"), b"DimSize = 4 3 5", b"DimSize = 4 3"), "W H N")
    _bad(replace_bytes(fresh("etype"), b"MET_UCHAR", b"MET_STRING"), "ElementType 'MET_STRING'")
    _bad(replace_bytes(fresh("list"), b"= LOCAL", b"= LIST"), "LOCAL or one file")
    _bad(replace_bytes(fresh("notime"), b"Seq_Frame0003_Timestamp = 10.3\n", b""), "Seq_Frame0003_Timestamp")
    _bad(replace_bytes(fresh("badtime"), b"= 10.3\n", b"= soon\n"), "Seq_Frame0003_Timestamp")
    _bad(replace_bytes(fresh("matrix"), b"Transform = 1.0 ", b"Transform = "), "16 numbers")
    garbage = tmp_path / "garbage.mha"
    garbage.write_bytes(bytes(range(256)) * 4)
    _bad(garbage, "Key = Value")
    _bad(tmp_path / "absent.mha", "cannot read")


@pytest.mark.parametrize("compress", [False, True])
def test_absurd_size_fails_fast(tmp_path: Path, compress: bool) -> None:
    path = write_sequence(tmp_path / "big.mha", compress=compress)
    _bad(replace_bytes(path, b"DimSize = 4 3 5", b"DimSize = 100000 100000 1000"), "10000000000000 bytes")


def test_truncated_uncompressed(tmp_path: Path) -> None:
    path = write_sequence(tmp_path / "t.mha")
    path.write_bytes(path.read_bytes()[:-5])
    _bad(path, "truncated")
    raw = write_sequence(tmp_path / "t.mhd", raw_file="t.raw")
    (tmp_path / "t.raw").write_bytes((tmp_path / "t.raw").read_bytes()[:-1])
    _bad(raw, "truncated")


def test_truncated_compressed(tmp_path: Path) -> None:
    path = write_sequence(tmp_path / "t.mha", compress=True)
    path.write_bytes(path.read_bytes()[:-5])
    _bad(path, "CompressedDataSize")
    # A consistent header whose zlib stream stops early: the first frames still decode, then it fails.
    images = np.random.default_rng(1).integers(0, 255, size=(N, H, W), dtype=np.uint8)
    cut = write_sequence(tmp_path / "cut.mha", images, compress=True)
    size = len(zlib.compress(images.tobytes()))
    replace_bytes(cut, f"CompressedDataSize = {size}".encode(), f"CompressedDataSize = {size - 20}".encode())
    cut.write_bytes(cut.read_bytes()[:-20])
    frames = open_plus(cut, OpenOptions()).frames
    assert frames is not None
    np.testing.assert_array_equal(frames[0].image, images[0])
    with pytest.raises(DecodeError, match="truncated") as info:
        [f.image for f in frames]
    assert str(cut) in str(info.value)
    with pytest.raises(DecodeError, match="truncated"):
        frames[N - 1]
    np.testing.assert_array_equal(frames[1].image, images[1])  # a failed read leaves no broken state


def test_corrupt_zlib(tmp_path: Path) -> None:
    path = write_sequence(tmp_path / "z.mha", compress=True)
    content = path.read_bytes()
    start = content.index(b"ElementDataFile = LOCAL\n") + len(b"ElementDataFile = LOCAL\n")
    path.write_bytes(content[:start] + b"\x00\x01" + content[start + 2 :])
    _bad(path, "not zlib")
    images = np.random.default_rng(2).integers(0, 255, size=(60, H, W), dtype=np.uint8)
    late = write_sequence(tmp_path / "late.mha", images, compress=True, times=[float(k) for k in range(60)])
    flipped = bytearray(late.read_bytes())
    for i in range(len(flipped) - 200, len(flipped) - 10):
        flipped[i] ^= 0x5A
    late.write_bytes(bytes(flipped))
    frames = open_plus(late, OpenOptions()).frames
    assert frames is not None
    np.testing.assert_array_equal(frames[0].image, images[0])
    with pytest.raises(DecodeError) as info:
        frames[59]
    assert str(late) in str(info.value)


def test_missing_raw_file(tmp_path: Path) -> None:
    path = write_sequence(tmp_path / "m.mhd", raw_file="m.raw")
    (tmp_path / "m.raw").unlink()
    _bad(path, "m.raw")


# The real phantom recording (skipped when ../shared/external is absent).


@pytest.fixture(scope="module")
def phantom() -> Path:
    if not PHANTOM.is_file():
        pytest.skip(f"real PLUS recording not found at {PHANTOM}")
    return PHANTOM


@pytest.mark.external
def test_phantom_recording(phantom: Path) -> None:
    session = open_plus(phantom, OpenOptions())
    head = read_header(phantom)
    assert head.compressed_size is not None and (head.width, head.height) == (820, 616)
    frames = session.frames
    assert frames is not None and len(frames) == 21 and frames.shape == (616, 820)
    image = frames[10].image
    assert image.shape == (616, 820) and image.dtype == np.uint8 and int(image.max()) > int(image.min())
    assert session.pose is not None and len(session.pose) == 21
    assert session.pose.topic == "ProbeToTrackerTransform"
    position = session.pose.position_m
    assert np.all(np.isfinite(position)) and np.all(np.linalg.norm(position, axis=1) < 3.0)
    np.testing.assert_allclose(position[0], [0.172641, -0.0980022, -0.0220262], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(session.pose.orientation_xyzw, axis=1), 1.0, atol=1e-12)
    assert session.pose.t_ns[0] == 215_102_186_000 and session.pose.t_ns[-1] == 216_947_186_000
    assert session.warnings == []


@pytest.mark.external
def test_phantom_random_access_matches_stream(phantom: Path) -> None:
    frames = open_plus(phantom, OpenOptions()).frames
    assert frames is not None
    streamed = {i: f.image for i, f in enumerate(frames) if i in (0, 7, 20)}
    for i in (20, 0, 7):
        np.testing.assert_array_equal(frames[i].image, streamed[i])


@pytest.mark.parametrize(
    "name", ["{abs}", "../outside.raw", "sub/../../outside.raw", "..\\outside.raw", "C:\\data\\outside.raw"]
)
def test_element_data_file_outside_the_header_folder_is_refused(tmp_path: Path, name: str) -> None:
    outside = tmp_path / "outside.raw"
    folder = tmp_path / "rec"
    folder.mkdir()
    write_sequence(folder / "donor.mhd", raw_file="donor.raw")  # a valid detached pair to borrow from
    (folder / "donor.raw").replace(outside)
    header = (
        (folder / "donor.mhd")
        .read_text()
        .replace("ElementDataFile = donor.raw", f"ElementDataFile = {name.format(abs=outside)}")
    )
    path = folder / "m.mhd"
    path.write_text(header)
    _bad(path, "the data file must lie in the header's folder .*absolute paths and '..' are refused")


def test_element_data_file_in_a_subfolder_is_read(tmp_path: Path) -> None:
    path = write_sequence(tmp_path / "m.mhd", raw_file="m.raw")
    before = open_plus(path, OpenOptions())
    assert before.frames is not None
    n, last = len(before.frames), before.frames[-1].image.copy()
    (tmp_path / "data").mkdir()
    (tmp_path / "m.raw").replace(tmp_path / "data" / "m.raw")
    path.write_text(path.read_text().replace("ElementDataFile = m.raw", "ElementDataFile = data/m.raw"))
    moved = open_plus(path, OpenOptions())
    assert moved.frames is not None and len(moved.frames) == n > 1
    np.testing.assert_array_equal(moved.frames[-1].image, last)
