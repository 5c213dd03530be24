"""Reader for PLUS toolkit sequence metafiles (MetaImage ``.igs.mha``, ``.mha``, ``.mhd`` + ``.raw``).

A sequence file is a text header (``Key = Value`` lines up to ``ElementDataFile``) followed by, or pointing
to, a W×H×N pixel volume, raw or as one zlib stream. Per-frame fields ``Seq_FrameNNNN_<Name>`` carry the
timestamp [s], the image status and tracker transforms (row-major 4×4, translation in mm).
"""

from __future__ import annotations

import itertools
import re
import zlib
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray, Int64Array
from ..errors import DecodeError, RecordingError, RoleError
from .options import OpenOptions
from .session import FrameSource, FrameStream, PoseTrack, RoleChoice, Session, StreamInfo
from .sidecar import attach_sidecars
from .timing import find_gaps, order_samples, rate_hz

ELEMENT_TYPES = {
    "MET_UCHAR": "u1", "MET_CHAR": "i1", "MET_USHORT": "u2", "MET_SHORT": "i2", "MET_UINT": "u4",
    "MET_INT": "i4", "MET_ULONG_LONG": "u8", "MET_LONG_LONG": "i8", "MET_FLOAT": "f4", "MET_DOUBLE": "f8",
}  # fmt: skip
"""MetaImage element types this reader decodes, with their numpy type codes."""

_FRAME_KEY = re.compile(r"Seq_Frame(\d+)_(\w+)")
_MAX_LINE = 1 << 20  # bytes per header line
_CHUNK = 1 << 18  # compressed bytes read at a time
_ZLIB_MAX_RATIO = 1032  # zlib cannot expand data more than this; a header claiming more is not believed
_CACHE_FRAMES = 4
_Index = npt.NDArray[np.intp]


@dataclass(frozen=True)
class PlusHeader:
    """The parsed header: global fields, per-frame fields by frame number, and where the pixels are.

    Pixel data start `data_offset` bytes into `data_path`; `compressed_size` [bytes] is the length of the
    zlib stream, None when uncompressed. Images are `width` × `height` pixels; `dtype` has the file's
    byte order.
    """

    fields: dict[str, str]
    frames: dict[int, dict[str, str]]
    data_path: Path
    data_offset: int
    width: int
    height: int
    count: int
    channels: int
    dtype: np.dtype[Any]
    compressed_size: int | None

    @property
    def frame_bytes(self) -> int:
        return self.width * self.height * self.channels * self.dtype.itemsize

    @property
    def frame_shape(self) -> tuple[int, ...]:
        """H×W, or H×W×C for multi-channel images."""
        return (self.height, self.width) + ((self.channels,) if self.channels > 1 else ())


def _integers(path: Path, fields: dict[str, str], key: str, default: str | None = None) -> list[int]:
    text = fields.get(key, default)
    if text is None:
        raise RecordingError(path, f"header has no {key}; expected e.g. '{key} = 820 616 21'")
    try:
        return [int(v) for v in text.split()]
    except ValueError:
        raise RecordingError(path, f"{key} = {text!r}: expected whitespace-separated integers") from None


def _header_lines(path: Path) -> tuple[dict[str, str], dict[int, dict[str, str]], str, int]:
    """Global fields, per-frame fields, the ElementDataFile value and the byte offset just after it."""
    fields: dict[str, str] = {}
    frames: dict[int, dict[str, str]] = {}
    try:
        with path.open("rb") as f:
            for lineno in itertools.count(1):
                raw = f.readline(_MAX_LINE)
                if not raw:
                    raise RecordingError(path, "no 'ElementDataFile = ...' line: not a MetaImage header")
                line = raw.decode("latin-1").strip()
                key, sep, value = (s.strip() for s in line.partition("="))
                if line and not sep:
                    raise RecordingError(path, f"header line {lineno} is not 'Key = Value': {line[:60]!r}")
                if key == "ElementDataFile":
                    return fields, frames, value, f.tell()
                if m := _FRAME_KEY.fullmatch(key):
                    frames.setdefault(int(m[1]), {})[m[2]] = value
                elif line:
                    fields[key] = value
    except OSError as exc:
        raise RecordingError(path, f"cannot read the file: {exc}") from exc
    raise AssertionError("unreachable")


def _data_path(path: Path, data_file: str) -> Path:
    """The detached data file named by ElementDataFile, inside the header's folder (or a folder under it);
    an absolute path, a drive, or a '..' step out of it is refused."""
    posix = PurePosixPath(data_file.replace("\\", "/"))
    if posix.is_absolute() or PureWindowsPath(data_file).drive or ".." in posix.parts:
        raise RecordingError(
            path,
            f"ElementDataFile = {data_file!r}: the data file must lie in the header's folder "
            f"({path.parent}); absolute paths and '..' are refused",
        )
    return path.parent.joinpath(*posix.parts)


def read_header(path: Path) -> PlusHeader:
    """Parse the header and check the declared volume against the data size before anything is read."""
    fields, frames, data_file, offset = _header_lines(path)
    if data_file.upper() == "LIST" or "%" in data_file or not data_file:
        raise RecordingError(path, f"ElementDataFile = {data_file!r}: expected LOCAL or one file name")
    data_path = path if data_file.upper() == "LOCAL" else _data_path(path, data_file)
    if data_path != path:
        if not data_path.is_file():
            raise RecordingError(path, f"data file {data_file!r} (ElementDataFile) not found at {data_path}")
        offset = _integers(path, fields, "HeaderSize", "0")[0]
    dims = _integers(path, fields, "DimSize")
    ndims = _integers(path, fields, "NDims", str(len(dims)))[0]
    if len(dims) != ndims or not 2 <= ndims <= 4 or (ndims == 4 and dims[2] != 1) or min(dims) < 1:
        raise RecordingError(path, f"DimSize = {fields['DimSize']!r}: expected 'W H N' (NDims = {ndims})")
    etype = fields.get("ElementType", "")
    if etype not in ELEMENT_TYPES:
        raise RecordingError(
            path, f"ElementType {etype!r} unsupported; expected one of {list(ELEMENT_TYPES)}"
        )
    msb = fields.get("BinaryDataByteOrderMSB", fields.get("ElementByteOrderMSB", "False")).lower() == "true"
    channels = _integers(path, fields, "ElementNumberOfChannels", "1")[0]
    if channels < 1:
        raise RecordingError(path, f"ElementNumberOfChannels = {channels}: expected a positive integer")
    compressed = fields.get("CompressedData", "False").lower() == "true"
    file_size = data_path.stat().st_size
    dtype = np.dtype(ELEMENT_TYPES[etype]).newbyteorder(">" if msb else "<")
    total = dims[0] * dims[1] * (dims[-1] if ndims > 2 else 1) * channels * dtype.itemsize
    if offset < 0 and not compressed:  # HeaderSize = -1: the data are the last bytes of the file
        offset = max(0, file_size - total)
    available = max(0, file_size - offset)
    comp_size = _integers(path, fields, "CompressedDataSize", str(available))[0] if compressed else None
    size = f"DimSize {fields['DimSize']} of {etype} ×{channels} needs {total} bytes"
    if comp_size is None and total > available:
        raise RecordingError(path, f"{size}, but only {available} bytes of data follow: truncated")
    if comp_size is not None:
        if not 0 <= comp_size <= available:
            raise RecordingError(
                path, f"CompressedDataSize = {comp_size} > {available} bytes left: truncated"
            )
        if total > _ZLIB_MAX_RATIO * comp_size + 64:
            raise RecordingError(path, f"{size}; {comp_size} bytes of zlib data cannot hold that: bad header")
        with data_path.open("rb") as f:
            f.seek(offset)
            try:  # inflating one byte checks the zlib header
                zlib.decompressobj().decompress(f.read(min(1024, comp_size)), 1)
            except zlib.error as exc:
                raise RecordingError(path, f"CompressedData = True but data are not zlib: {exc}") from exc
    count = dims[-1] if ndims > 2 else 1
    return PlusHeader(fields, frames, data_path, offset, dims[0], dims[1], count, channels, dtype, comp_size)


class _PlusFrames(FrameSource):
    """Frames of the volume; stream frame i is volume frame `volume[i]`."""

    def __init__(self, head: PlusHeader, t_ns: Int64Array, volume: _Index, source: Path) -> None:
        super().__init__(t_ns)
        self.head, self.volume, self.source = head, volume, source

    def image(self, data: bytes | bytearray) -> npt.NDArray[Any]:
        """Pixel bytes → an H×W (×C) array in native byte order (always a fresh array)."""
        image = np.frombuffer(data, dtype=self.head.dtype).reshape(self.head.frame_shape)
        return image.astype(self.head.dtype.newbyteorder("="))


class _RawFrames(_PlusFrames):
    """Uncompressed data: each frame is one seek and one read."""

    def read(self, index: int) -> npt.NDArray[Any]:
        n = self.head.frame_bytes
        try:
            with self.head.data_path.open("rb") as f:
                f.seek(self.head.data_offset + int(self.volume[index]) * n)
                data = f.read(n)
        except OSError as exc:
            raise DecodeError(self.source, f"cannot read frame {index}: {exc}") from exc
        if len(data) != n:
            raise DecodeError(self.source, f"frame {index} is truncated: {len(data)} of {n} bytes")
        return self.image(data)


class _Inflater:
    """A position in the zlib stream that inflates one frame at a time, so memory stays bounded."""

    def __init__(self, frames: _PlusFrames) -> None:
        self.head, self.source = frames.head, frames.source
        self.restart()

    def restart(self) -> None:
        """Go back to the first frame."""
        self.next_volume, self._fed, self._zlib = 0, 0, zlib.decompressobj()  # _fed: compressed bytes read

    def frame(self, volume: int) -> bytearray:
        """The pixel bytes of volume frame `volume`: inflates on from the current position, discarding the
        frames before it, or restarts from the first frame when `volume` lies behind. Errors restart too."""
        if volume < self.next_volume:
            self.restart()
        try:
            while True:
                out = self._inflate_next()
                self.next_volume += 1
                if self.next_volume > volume:
                    return out
        except (zlib.error, OSError) as exc:
            self.restart()
            raise DecodeError(self.source, f"cannot inflate frame {volume}: {exc}") from exc
        except DecodeError:
            self.restart()
            raise

    def _inflate_next(self) -> bytearray:
        head, size = self.head, self.head.compressed_size or 0
        out, pending = bytearray(), self._zlib.unconsumed_tail
        while len(out) < head.frame_bytes:
            if not pending and not self._zlib.eof and self._fed < size:
                with head.data_path.open("rb") as f:
                    f.seek(head.data_offset + self._fed)
                    pending = f.read(min(_CHUNK, size - self._fed))
                self._fed += len(pending)
            if not pending:
                message = f"zlib data end inside frame {self.next_volume} of {head.count}: truncated"
                raise DecodeError(self.source, message)
            out += self._zlib.decompress(pending, head.frame_bytes - len(out))
            pending = self._zlib.unconsumed_tail
        return out


class _ZlibFrames(_PlusFrames):
    """zlib data. Iteration inflates the stream once, front to back, one frame in memory at a time.

    Random access inflates on from the last frame read when the wanted frame lies ahead and otherwise
    restarts from the first frame (cost grows with the index); the last few frames read are cached.
    """

    def __init__(self, head: PlusHeader, t_ns: Int64Array, volume: _Index, source: Path) -> None:
        super().__init__(head, t_ns, volume, source)
        self._cursor = _Inflater(self)
        self._cache: OrderedDict[int, npt.NDArray[Any]] = OrderedDict()

    def read(self, index: int) -> npt.NDArray[Any]:
        volume = int(self.volume[index])
        if volume not in self._cache:
            self._cache[volume] = self.image(self._cursor.frame(volume))
            if len(self._cache) > _CACHE_FRAMES:
                self._cache.popitem(last=False)
        self._cache.move_to_end(volume)
        return self._cache[volume].copy()

    def iter_range(self, start: int, stop: int) -> Iterator[npt.NDArray[Any]]:
        cursor = _Inflater(self)  # its own, so random access during iteration does not disturb it
        for i in range(start, stop):
            yield self.image(cursor.frame(int(self.volume[i])))


def rotation_to_quaternion(r: FloatArray) -> FloatArray:
    """Unit quaternions x, y, z, w (w ≥ 0) of n×3×3 rotation matrices; a column scale is removed first.

    Candidate row k below equals 4·q_k·q; the row with the largest q_k is the best conditioned one and is
    the one normalised (Shepperd's method), so angles near 180° stay accurate.
    """
    m = r / np.linalg.norm(r, axis=1, keepdims=True)
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = (m[:, i, j] for i in range(3) for j in range(3))
    cand = np.stack(
        [
            np.stack([1 + m00 - m11 - m22, m01 + m10, m02 + m20, m21 - m12], axis=1),
            np.stack([m01 + m10, 1 - m00 + m11 - m22, m12 + m21, m02 - m20], axis=1),
            np.stack([m02 + m20, m12 + m21, 1 - m00 - m11 + m22, m10 - m01], axis=1),
            np.stack([m21 - m12, m02 - m20, m10 - m01, 1 + m00 + m11 + m22], axis=1),
        ],
        axis=1,
    )
    best = np.argmax(np.nan_to_num(np.diagonal(cand, axis1=1, axis2=2), nan=-np.inf), axis=1)
    q: FloatArray = cand[np.arange(len(m)), best]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return q


def _is_ok(status: str | None) -> bool:
    """A missing status (older files) counts as OK."""
    return status is None or status.upper() == "OK"


def _timestamps(path: Path, rows: list[dict[str, str]]) -> Int64Array:
    """`Seq_FrameNNNN_Timestamp` [s] of every frame → int64 ns."""
    seconds = np.empty(len(rows), dtype=np.float64)
    for i, row in enumerate(rows):
        text = row.get("Timestamp")
        try:
            seconds[i] = float(text or "nan")
        except ValueError:
            seconds[i] = np.nan
        if not np.isfinite(seconds[i]):
            raise RecordingError(path, f"Seq_Frame{i:04d}_Timestamp = {text!r}: expected a time in seconds")
    return np.rint(seconds * 1e9).astype(np.int64)


def _stream(
    topic: str, msgtype: str, t: Int64Array, declared: int, key: Int64Array | None = None, **kw: Any
) -> tuple[StreamInfo, _Index]:
    """The `StreamInfo` of samples at times `t` [ns], and the indices that order them without duplicates."""
    order = order_samples(t, key)
    kept = t[order.keep]
    info = StreamInfo(
        topic,
        msgtype,
        len(kept),
        declared_count=declared,
        rate_hz=rate_hz(kept),
        start_ns=int(kept[0]) if len(kept) else None,
        end_ns=int(kept[-1]) if len(kept) else None,
        gaps=find_gaps(kept),
        duplicates=order.duplicates,
        conflicts=order.conflicts,
        out_of_order=order.out_of_order,
        **kw,
    )
    return info, order.keep


def _choose_transform(path: Path, ok: dict[str, int], options: OpenOptions) -> tuple[str | None, str]:
    """The probe transform field name and why; `ok` counts the OK samples of each transform."""
    if options.pose_topic is not None:
        name = options.pose_topic.removesuffix("Transform") + "Transform"
        if name not in ok:
            raise RoleError(path, f"pose_topic {options.pose_topic!r} names no transform; found {sorted(ok)}")
        return name, "chosen by pose_topic"
    usable = sorted(n for n, c in ok.items() if c > 0)
    for name in ("ProbeToTrackerTransform", "ProbeToReferenceTransform"):
        if name in usable:
            return name, f"preferred probe transform {name}"
    if probe := [n for n in usable if "ProbeTo" in n]:
        return probe[0], "first *ProbeTo* transform with OK samples"
    if usable:
        return usable[0], "no probe transform; alphabetically first transform with OK samples"
    return None, "no transform has a sample with status OK"


def _add_frames(session: Session, head: PlusHeader, rows: list[dict[str, str]], t: Int64Array) -> StreamInfo:
    """Set `session.frames` to the frames with ImageStatus OK, in time order; return their `StreamInfo`."""
    volume = np.flatnonzero([_is_ok(r.get("ImageStatus")) for r in rows])
    if len(volume) < head.count:
        session.warnings.append(
            f"skipped {head.count - len(volume)} of {head.count} frames: ImageStatus not OK"
        )
    kind = f"{head.dtype.itemsize * 8}{head.dtype.kind.upper().replace('I', 'S')}C{head.channels}"
    encoding = {"8UC1": "mono8", "16UC1": "mono16", "8UC3": "rgb8", "8UC4": "rgba8"}.get(kind, kind)
    shape = head.frame_shape
    info, keep = _stream(
        "image", "plus/Image", t[volume], head.count, role="frames", encoding=encoding, frame_shape=shape
    )
    if info.duplicates:
        session.warnings.append(f"image: dropped {info.duplicates} frames that repeat a timestamp")
    if len(keep):
        cls = _RawFrames if head.compressed_size is None else _ZlibFrames
        source = cls(head, t[volume][keep], volume[keep], session.source)
        session.frames = FrameStream(
            source,
            topic="image",
            encoding=encoding,
            shape=head.frame_shape,
            pixel_spacing_mm=element_spacing_mm(head.fields),
        )
    return info


def element_spacing_mm(fields: dict[str, str]) -> tuple[float, float] | None:
    """(row, column) pixel spacing [mm/px] from the header's ``ElementSpacing = x y [z]`` (column first),
    as written; None when absent or not two positive numbers. PLUS writes ``1 1 1`` when it does not know
    the spacing: `models.frame_region` judges whether it is plausible."""
    try:
        values = [float(v) for v in fields.get("ElementSpacing", "").split()]
    except ValueError:
        return None
    if len(values) < 2 or not (values[0] > 0 and values[1] > 0):
        return None
    return values[1], values[0]


def _add_pose(
    session: Session, name: str, rows: list[dict[str, str]], ok: list[int], t: Int64Array, chosen: bool
) -> StreamInfo:
    """The `StreamInfo` of transform `name` (OK samples `ok`); when `chosen`, it becomes `session.pose`."""
    idx = np.array(ok, dtype=np.intp)
    try:
        mat = np.array([[float(v) for v in rows[i][name].split()] for i in idx], dtype=np.float64)
        mat = mat.reshape(len(idx), 4, 4)
    except ValueError:
        raise RecordingError(
            session.source, f"a Seq_FrameNNNN_{name} is not 16 numbers (row-major 4×4)"
        ) from None
    declared = sum(name in r for r in rows)
    nonfinite = int(np.count_nonzero(~np.isfinite(mat).all(axis=(1, 2))))
    key = np.array([hash(m.tobytes()) for m in mat], dtype=np.int64)  # a duplicate repeats time and matrix
    role = "pose" if chosen else None
    info, keep = _stream(name, "plus/Transform", t[idx], declared, role=role, nonfinite=nonfinite, key=key)
    if chosen and len(keep):
        if len(idx) < declared:
            session.warnings.append(f"{name}: skipped {declared - len(idx)} samples whose status is not OK")
        parts = re.fullmatch(r"(.+?)To([A-Z].*)Transform", name)
        frame_id, child = (parts[2], parts[1]) if parts else ("", "")
        position_m, quat = mat[keep, :3, 3] / 1000.0, rotation_to_quaternion(mat[keep, :3, :3])
        session.pose = PoseTrack(
            t[idx][keep], position_m, quat, name, frame_id=frame_id, child_frame_id=child
        )
    return info


def open_plus(path: Path, options: OpenOptions) -> Session:
    """Open a PLUS sequence file: lazy frames (ImageStatus OK only), probe pose [m] and stream reports.

    PLUS stamps images and transforms with one clock, so the 'log' and 'header' time bases are the same
    times here; `options.time_base` is only recorded in `Session.time_base`.
    """
    path = Path(path)
    head = read_header(path)
    rows = [head.frames.get(i, {}) for i in range(head.count)]
    t = _timestamps(path, rows)
    session = Session(source=path, format="plus", time_base=options.time_base)

    frames_info = _add_frames(session, head, rows, t)
    names = sorted({k for r in rows for k in r if k.endswith("Transform")})
    ok = {n: [i for i, r in enumerate(rows) if n in r and _is_ok(r.get(f"{n}Status"))] for n in names}
    chosen, reason = _choose_transform(path, {n: len(v) for n, v in ok.items()}, options)
    poses = [_add_pose(session, name, rows, ok[name], t, name == chosen) for name in names]
    if session.pose is None:
        session.warnings.append(f"no pose: {reason if chosen is None else f'{chosen} has no OK sample'}")
    session.streams = (frames_info, *poses)
    session.roles = (
        RoleChoice("frames", None if session.frames is None else "image", (), "the image volume (OK frames)"),
        RoleChoice(
            "pose", None if session.pose is None else chosen, tuple(n for n in names if n != chosen), reason
        ),
        RoleChoice("wrench", None, (), "PLUS sequence files carry no force/torque"),
        RoleChoice("probability", None, (), "PLUS sequence files carry no per-frame probability"),
    )
    attach_sidecars(session, options)
    return session
