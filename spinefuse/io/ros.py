"""ROS messages, whatever the container: types from embedded definitions, role specs and decoding.

Containers (MCAP, ROS 1 bags, ROS 2 bags) hand over raw payloads; this module turns them into arrays.
Stamped pose and wrench messages have a fixed layout once their frame_id length is fixed, so batches of
equal-length payloads are decoded with one `numpy` view instead of one Python call per message.
"""

from __future__ import annotations

import base64
import io
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from ..schema import topic_roles
from .session import Role

Encoding = Literal["cdr", "ros1", "json"]


def normalize_msgtype(name: str) -> str:
    """'pkg/Type', 'pkg/msg/Type' and 'pkg::msg::Type' all become 'pkg/msg/Type'."""
    parts = [p for p in name.replace("::", "/").split("/") if p]
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return "/".join(parts)


@dataclass(frozen=True)
class RoleSpec:
    """How a message type fills a role: where the value sits (`path`), what kind it is, its priority."""

    role: Role
    kind: str
    path: str
    priority: int


@dataclass
class RawTopic:
    """What a container reader collected for one topic: log times and, for small role candidates, payloads.

    Frame topics keep only the first bytes of each payload (`heads`, enough for the header stamp).
    """

    topic: str
    msgtype: str
    encoding: Encoding
    log_t_ns: list[int] = field(default_factory=list)
    payloads: list[bytes] | None = None
    heads: list[bytes] | None = None
    declared_count: int | None = None
    spec: RoleSpec | None = None
    error: str | None = None


class MessageDecoder:
    """Deserialises payloads of one encoding with a rosbags typestore (or JSON)."""

    def __init__(self, typestore: Any, encoding: Encoding) -> None:
        self.typestore = typestore
        self.encoding = encoding

    def knows(self, msgtype: str) -> bool:
        return self.encoding == "json" or msgtype in self.typestore.fielddefs

    def decode(self, payload: bytes | memoryview, msgtype: str) -> Any:
        """The message object; a payload that does not decode raises ValueError saying why."""
        try:
            if self.encoding == "json":
                return json.loads(bytes(payload), object_hook=lambda d: SimpleNamespace(**d))
            if self.encoding == "ros1":
                return self.typestore.deserialize_ros1(payload, msgtype)
            return self.typestore.deserialize_cdr(payload, msgtype)
        except ValueError:
            raise
        except Exception as exc:  # rosbags' SerdeError, struct.error, IndexError on short payloads
            raise ValueError(f"payload of {len(payload)} bytes does not decode as {msgtype} ({exc})") from exc


def new_typestore(encoding: Encoding) -> Any:
    """An empty store for ROS 1 payloads (every type comes from the recording), or one holding the
    standard ROS 2 types for CDR."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.EMPTY if encoding == "ros1" else Stores.ROS2_HUMBLE)


def add_definition(store: Any, msgtype: str, fmt: str, text: str) -> str | None:
    """Register a type (and the types it embeds) from its definition text; types the store already has
    are kept. `fmt` is 'ros2msg', 'ros1msg' or 'ros2idl'. Returns why it failed, or None."""
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    try:
        types = get_types_from_idl(text) if fmt == "ros2idl" else get_types_from_msg(text, msgtype)
        store.register({k: v for k, v in types.items() if k not in store.fielddefs})
    except Exception as exc:  # rosbags raises several kinds for bad definitions
        return f"cannot parse its embedded {fmt} definition ({exc})"
    return None


def _known_specs() -> dict[str, RoleSpec]:
    specs: dict[str, RoleSpec] = {}
    for role, table in topic_roles()["roles"].items():
        for entry in table["types"]:
            specs[entry["msgtype"]] = RoleSpec(role, entry["kind"], entry.get("path", ""), entry["priority"])
    return specs


_GENERIC = {
    "geometry_msgs/msg/Pose": ("pose", "pose"),
    "geometry_msgs/msg/Transform": ("pose", "transform"),
    "geometry_msgs/msg/Wrench": ("wrench", "wrench"),
}


def role_spec(msgtype: str, typestore: Any) -> RoleSpec | None:
    """The role a message type can fill: from data_schema/topics.json, else by finding a Pose, Transform or
    Wrench field (not inside an array) up to three levels deep. Generic matches rank below known types."""
    known = _known_specs().get(msgtype)
    if known is not None:
        return known
    fielddefs = getattr(typestore, "fielddefs", {})

    def search(name: str, prefix: str, depth: int) -> RoleSpec | None:
        if depth > 3 or name not in fielddefs:
            return None
        for fname, (nodetype, detail) in fielddefs[name][1]:
            if int(nodetype) != 2:  # rosbags Nodetype.NAME: a nested message, not an array or base type
                continue
            path = f"{prefix}{fname}"
            if detail in _GENERIC:
                role, kind = _GENERIC[detail]
                return RoleSpec(role, kind, path, 5)  # type: ignore[arg-type]
            found = search(detail, path + ".", depth + 1)
            if found:
                return found
        return None

    return search(msgtype, "", 0)


def get_path(msg: Any, path: str) -> Any:
    for part in path.split(".") if path else []:
        msg = getattr(msg, part)
    return msg


def find_header(msg: Any, path: str = "") -> Any:
    """The message's std_msgs/Header: on the message itself, else on the first sub-message along `path`
    that has one (iiwa's CartesianPose keeps it in `poseStamped.header`). None without any."""
    node = msg
    for part in ["", *path.split(".")] if path else [""]:
        if part:
            node = getattr(node, part, None)
        header = getattr(node, "header", None)
        if header is not None:
            return header
    return None


def header_stamp_ns(msg: Any, path: str = "") -> int | None:
    """header.stamp as int64 ns (ROS 2 sec/nanosec, ROS 1 sec/nsec, or JSON), None without a header."""
    stamp = getattr(find_header(msg, path), "stamp", None)
    if stamp is None:
        return None
    nsec = getattr(stamp, "nanosec", getattr(stamp, "nsec", 0))
    return int(stamp.sec) * 1_000_000_000 + int(nsec)


class PoseSamples:
    """Decoded pose samples: header stamps [ns] (-1 when absent), position [m], quaternion x, y, z, w."""

    def __init__(
        self,
        stamp_ns: npt.NDArray[np.int64],
        values: npt.NDArray[np.float64],
        frame_id: str,
        child_frame_id: str = "",
        index: npt.NDArray[np.intp] | None = None,
    ) -> None:
        self.stamp_ns = stamp_ns
        self.values = values
        self.frame_id = frame_id
        self.child_frame_id = child_frame_id
        self.index = np.arange(len(values)) if index is None else index


def _trailing_doubles(
    payloads: Sequence[bytes], encoding: Encoding, n: int
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]] | None:
    """Header stamp and the trailing `n` float64 of Header-led messages, vectorised per payload length.

    Valid for messages laid out as Header then `n` doubles (PoseStamped, WrenchStamped): with the length
    fixed, every offset is fixed. Returns None when a payload is too short or big-endian CDR shows up.
    """
    count = len(payloads)
    stamps = np.empty(count, dtype=np.int64)
    values = np.empty((count, n), dtype=np.float64)
    lengths = np.fromiter((len(p) for p in payloads), dtype=np.int64, count=count)
    stamp_at = 4  # CDR: after the 4-byte encapsulation header; ROS 1: after the uint32 seq
    for length in np.unique(lengths):
        idx = np.flatnonzero(lengths == length)
        if length < stamp_at + 12 + 8 * n:
            return None
        block = np.frombuffer(b"".join(payloads[int(i)] for i in idx), dtype=np.uint8).reshape(
            len(idx), length
        )
        if encoding == "cdr" and np.any(block[:, 1] != 1):
            return None  # big-endian or XCDR2 encapsulation: leave it to the generic decoder
        sec = block[:, stamp_at : stamp_at + 4].copy().view("<i4" if encoding == "cdr" else "<u4")[:, 0]
        nsec = block[:, stamp_at + 4 : stamp_at + 8].copy().view("<u4")[:, 0]
        stamps[idx] = sec.astype(np.int64) * 1_000_000_000 + nsec.astype(np.int64)
        values[idx] = block[:, length - 8 * n :].copy().view("<f8")
    return stamps, values


def _vector(v: Any) -> list[float]:
    return [float(v.x), float(v.y), float(v.z)]


def _quat(q: Any) -> list[float]:
    return [float(q.x), float(q.y), float(q.z), float(q.w)]


_FAST = {"geometry_msgs/msg/PoseStamped": 7, "geometry_msgs/msg/WrenchStamped": 6}


def decode_vectors(
    raw: RawTopic, decoder: MessageDecoder, spec: RoleSpec, tf_child: str | None = None
) -> PoseSamples:
    """Decode a pose or wrench topic into samples (values: 7 columns for pose, 6 for wrench)."""
    payloads = raw.payloads or []
    n_out = 6 if spec.role == "wrench" else 7
    if not payloads:
        return PoseSamples(np.empty(0, np.int64), np.empty((0, n_out)), "")
    first = decoder.decode(payloads[0], raw.msgtype)
    frame_id = str(getattr(find_header(first, spec.path), "frame_id", ""))
    fast = _FAST.get(raw.msgtype)
    if fast and decoder.encoding != "json" and spec.kind in ("pose", "wrench"):
        result = _trailing_doubles(payloads, decoder.encoding, fast)
        if result is not None and _agrees(result, payloads, decoder, raw.msgtype, spec):
            return PoseSamples(result[0], result[1], frame_id)
    if spec.kind == "tf":
        return _decode_tf(payloads, decoder, raw.msgtype, tf_child)
    stamps = np.full(len(payloads), -1, dtype=np.int64)
    values = np.empty((len(payloads), n_out), dtype=np.float64)
    for i, payload in enumerate(payloads):
        msg = decoder.decode(payload, raw.msgtype)
        stamps[i] = header_stamp_ns(msg, spec.path) or -1
        values[i] = _values(get_path(msg, spec.path), spec.kind)
    return PoseSamples(stamps, values, frame_id)


def _values(part: Any, kind: str) -> list[float]:
    if kind == "wrench":
        return _vector(part.force) + _vector(part.torque)
    if kind == "transform":
        return _vector(part.translation) + _quat(part.rotation)
    return _vector(part.position) + _quat(part.orientation)


def _agrees(
    result: tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]],
    payloads: Sequence[bytes],
    decoder: MessageDecoder,
    msgtype: str,
    spec: RoleSpec,
) -> bool:
    """Check the vectorised decode against the generic decoder on the first and last message."""
    for i in {0, len(payloads) - 1}:
        msg = decoder.decode(payloads[i], msgtype)
        expected = np.array(_values(get_path(msg, spec.path), spec.kind))
        if header_stamp_ns(msg) != result[0][i] or not np.array_equal(expected, result[1][i], equal_nan=True):
            return False
    return True


def tf_child_frames(payloads: Sequence[bytes], decoder: MessageDecoder, msgtype: str) -> dict[str, int]:
    """How many transforms each child frame has in a TFMessage topic."""
    counts: dict[str, int] = {}
    for payload in payloads:
        for tf in decoder.decode(payload, msgtype).transforms:
            counts[tf.child_frame_id] = counts.get(tf.child_frame_id, 0) + 1
    return counts


def _decode_tf(
    payloads: Sequence[bytes], decoder: MessageDecoder, msgtype: str, child: str | None
) -> PoseSamples:
    stamps: list[int] = []
    values: list[list[float]] = []
    index: list[int] = []
    parent = ""
    for i, payload in enumerate(payloads):
        for tf in decoder.decode(payload, msgtype).transforms:
            if tf.child_frame_id != child:
                continue
            parent = tf.header.frame_id
            stamps.append(header_stamp_ns(tf) or -1)
            values.append(_vector(tf.transform.translation) + _quat(tf.transform.rotation))
            index.append(i)
    return PoseSamples(
        np.array(stamps, dtype=np.int64),
        np.array(values, dtype=np.float64).reshape(-1, 7),
        parent,
        child or "",
        np.array(index, dtype=np.intp),
    )


def decode_scalar(raw: RawTopic, decoder: MessageDecoder, spec: RoleSpec) -> npt.NDArray[np.float64]:
    """Decode a scalar topic (std_msgs Float32/Float64 `data`)."""
    return np.array(
        [float(get_path(decoder.decode(p, raw.msgtype), spec.path)) for p in raw.payloads or []],
        dtype=np.float64,
    )


class ImageError(ValueError):
    """An image message that cannot be turned into pixels; the reader names the file and topic."""


_RAW_LAYOUT = {
    "mono8": (np.uint8, 1),
    "8uc1": (np.uint8, 1),
    "mono16": (np.uint16, 1),
    "16uc1": (np.uint16, 1),
    "rgb8": (np.uint8, 3),
    "bgr8": (np.uint8, 3),
    "rgba8": (np.uint8, 4),
    "bgra8": (np.uint8, 4),
    "8uc3": (np.uint8, 3),
}


def image_from_message(msg: Any, msgtype: str) -> npt.NDArray[Any]:
    """Pixels of a sensor_msgs Image or CompressedImage: H×W (mono) or H×W×3 (RGB order)."""
    if msgtype.endswith("CompressedImage"):
        return _decompress(str(msg.format), _as_array(msg.data).tobytes())
    encoding = str(msg.encoding).lower()
    if encoding not in _RAW_LAYOUT:
        raise ImageError(f"unsupported image encoding {msg.encoding!r} (supported: {', '.join(_RAW_LAYOUT)})")
    dtype, channels = _RAW_LAYOUT[encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    data = _as_array(msg.data)
    itemsize = np.dtype(dtype).itemsize
    if step < width * channels * itemsize or len(data) < height * step:
        raise ImageError(
            f"image data of {len(data)} bytes does not hold {height}×{width} {encoding} with step {step}"
        )
    rows = data[: height * step].reshape(height, step)[:, : width * channels * itemsize]
    if itemsize > 1:
        stored = np.dtype(dtype).newbyteorder(">" if int(getattr(msg, "is_bigendian", 0)) else "<")
        rows = np.ascontiguousarray(rows).view(stored).astype(dtype, copy=False)
    image = rows.reshape(height, width, channels) if channels > 1 else rows.reshape(height, width)
    if encoding.startswith("bgr"):
        image = image[..., [2, 1, 0]]
    elif channels == 4:
        image = image[..., :3]
    return np.ascontiguousarray(image)


def _as_array(data: Any) -> npt.NDArray[np.uint8]:
    """A message's byte array as uint8 without copying when it already is one."""
    if isinstance(data, np.ndarray) and data.dtype == np.uint8:
        return data.reshape(-1)
    return np.frombuffer(_as_bytes(data), dtype=np.uint8)


def _as_bytes(data: Any) -> bytes:
    if isinstance(data, str):  # JSON encodes byte arrays as base64
        return base64.b64decode(data)
    if isinstance(data, np.ndarray):
        return data.tobytes()
    return bytes(data)


def _decompress(fmt: str, data: bytes) -> npt.NDArray[Any]:
    """JPEG or PNG by magic bytes (also inside compressedDepth's 12-byte header); anything else refused."""
    from PIL import Image, UnidentifiedImageError

    start = 12 if data[12:16] == b"\x89PNG" and data[:4] != b"\x89PNG" else 0
    magic = data[start : start + 4]
    if not (magic[:2] == b"\xff\xd8" or magic == b"\x89PNG"):
        raise ImageError(f"compressed image format {fmt!r} is not supported (jpeg and png are)")
    try:
        with Image.open(io.BytesIO(data[start:])) as opened:
            img = opened.convert("RGB") if opened.mode in ("RGBA", "P", "CMYK", "LA") else opened
            return np.asarray(img)
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:
        raise ImageError(f"corrupt {fmt!r} image: {exc}") from exc
