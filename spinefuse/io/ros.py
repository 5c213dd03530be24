"""ROS messages, whatever the container: types from embedded definitions, role specs and decoding.

Containers (MCAP, ROS 1 bags, ROS 2 bags) hand over raw payloads; this module turns them into arrays.
What a message type carries is found by structure (`structure.py`: a PoseStamped, Pose, TransformStamped,
Transform, WrenchStamped, Wrench, Image or CompressedImage at any depth, with its std_msgs/Header, whatever
the fields are named; several candidates of one role are ranked by name hint, depth, definition order).
`data_schema/topics.json` adds the priority of known types and the types read by a fixed path (tf2_msgs
TFMessage, std_msgs Float32/Float64).

Decoding, fastest first, each batch checked against the generic decoder on the first, middle and last
message: (1) when the header leads the message and the values are float64 followed only by fixed-size fields
(PoseStamped, WrenchStamped, both iiwa_msgs layouts of CartesianPose and CartesianWrench), the values sit
at a fixed distance from the end of every payload and the stamp at bytes 4–12: one `numpy` view per payload
length; (2) otherwise, when the layout has no sequence of messages or strings, `layout.py` walks every
payload at once, one `numpy` step per field; (3) else each payload is deserialised once and the values and
stamp read with one getter along the paths found for its type.
"""

from __future__ import annotations

import base64
import io
import json
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import cache
from operator import attrgetter
from types import SimpleNamespace
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray, Int64Array
from ..schema import topic_roles
from .layout import batch_values, compile_layout
from .session import ROLES, Role
from .structure import Candidate, choose, deciding_rule, find_candidates, trailing_bytes

Encoding = Literal["cdr", "ros1", "json"]


def normalize_msgtype(name: str) -> str:
    """'pkg/Type', 'pkg/msg/Type' and 'pkg::msg::Type' all become 'pkg/msg/Type'."""
    parts = [p for p in name.replace("::", "/").split("/") if p]
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return "/".join(parts)


@dataclass(frozen=True)
class RoleSpec:
    """How a message type fills a role.

    `path`: where the values sit (a Pose, Transform, Wrench, image, the TFMessage `transforms` or a scalar);
    `kind`: what they are; `priority`: the type's rank among topics (topics.json; types found only by
    structure rank 5). `header_path`: the header that stamps them (None without one); `header_at_front`:
    its stamp is at bytes 4–12 of every payload; `value_doubles`: the values are that many float64 and
    nothing else; `trailing`: (size, alignment) of the fixed-size primitives after them, None when something
    of variable size follows (both enable the batch decode). `node`/`found_type`: the message matched by
    structure, and `passed_over` the other candidates of the role in the type, each with why.
    """

    role: Role
    kind: str
    path: str
    priority: int
    header_path: str | None = None
    header_at_front: bool = False
    value_doubles: int | None = None
    trailing: tuple[tuple[int, int], ...] | None = None
    node: str = ""
    found_type: str = ""
    passed_over: tuple[str, ...] = ()
    decided_by: str | None = None
    """The rule that put this candidate before the runner-up ('name hint', 'depth', 'definition order',
    'requested'), None when it was the only one."""
    alternatives: tuple[RoleSpec, ...] = ()
    """The candidates passed over, as specs of their own (for a requested field)."""

    def describe(self) -> str:
        """The chosen field, for reports: 'poseStamped.pose (geometry_msgs/PoseStamped poseStamped)'."""
        if not self.found_type:
            return self.path or "(the message)"
        node = f" {self.node}" if self.node else ""
        return f"{self.path or '(the message)'} ({self.found_type.replace('/msg/', '/')}{node})"

    def label(self) -> str:
        """The found field and its type: 'reading.pose (geometry_msgs/PoseStamped)'."""
        return f"{self.node or '(the message)'} ({self.found_type.replace('/msg/', '/')})"

    def fields(self) -> list[str]:
        """The paths that can be requested for this role: the chosen field's, then the others'."""
        return [s.node or s.path for s in (self, *self.alternatives) if s.node or s.path]

    def with_field(self, wanted: str) -> RoleSpec | None:
        """The candidate whose found field (or value path) is `wanted`, the others passed over as not
        requested; None when the type has no such candidate."""
        every = (self, *self.alternatives)
        for spec in every:
            if wanted in (spec.node, spec.path):
                others = tuple(f"{s.label()}: not the requested field" for s in every if s is not spec)
                return replace(spec, passed_over=others, decided_by="requested", alternatives=())
        return None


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
    specs: dict[Role, RoleSpec] = field(default_factory=dict)
    error: str | None = None
    role_errors: dict[Role, str] = field(default_factory=dict)

    def spec(self, role: Role) -> RoleSpec | None:
        return self.specs.get(role)

    @property
    def wants_payloads(self) -> bool:
        """Pose, wrench and probability candidates keep whole payloads (frames only their heads)."""
        return bool(self.specs) and "frames" not in self.specs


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


def defines_all(store: Any, msgtype: str) -> bool:
    """Whether `store` defines `msgtype` and every type it embeds, at any depth."""
    seen: set[str] = set()
    todo = [msgtype]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        if name not in store.fielddefs:
            return False
        for _, (kind, desc) in store.fielddefs[name][1]:
            while kind in (3, 4):  # an array or sequence: (element (kind, desc), length)
                (kind, desc), _ = desc
            if kind == 2:  # another message type
                todo.append(desc)
    return True


GENERIC_PRIORITY = 5
"""Rank of a type that topics.json does not list, found by structure alone: after every listed type."""


@dataclass(frozen=True)
class _TableEntry:
    kind: str
    path: str | None
    priority: int


@cache
def _table() -> dict[str, dict[Role, _TableEntry]]:
    """topics.json by message type: kind, fixed path (tf and scalars only) and priority per role."""
    out: dict[str, dict[Role, _TableEntry]] = {}
    for role, table in topic_roles()["roles"].items():
        for entry in table["types"]:
            out.setdefault(entry["msgtype"], {})[role] = _TableEntry(
                entry["kind"], entry.get("path"), entry["priority"]
            )
    return out


@cache
def _standard_fielddefs() -> dict[str, Any]:
    """The standard ROS 2 types, for messages without embedded definitions (JSON encoding)."""
    return dict(new_typestore("cdr").fielddefs)


def role_specs(msgtype: str, typestore: Any) -> dict[Role, RoleSpec]:
    """Every role a message type can fill, in role order (see the module docstring and structure.py)."""
    fielddefs = getattr(typestore, "fielddefs", None) or _standard_fielddefs()
    table = _table().get(msgtype, {})
    out: dict[Role, RoleSpec] = {}
    for role, entry in table.items():
        if entry.path is not None:
            header = "header" if entry.kind == "tf" else None
            out[role] = RoleSpec(role, entry.kind, entry.path, entry.priority, header_path=header)
    if msgtype in fielddefs:
        chosen = choose(find_candidates(msgtype, fielddefs))
        if "frames" in chosen:
            chosen = {"frames": chosen["frames"]}
        for role, (best, others) in chosen.items():
            if role in out:
                continue
            known = table.get(role)
            priority = known.priority if known else GENERIC_PRIORITY
            out[role] = replace(
                _spec_of(best, priority),
                passed_over=tuple(f"{c.describe()}: {why}" for c, why in others),
                decided_by=deciding_rule(best, others[0][0]) if others else None,
                alternatives=tuple(_spec_of(c, priority) for c, _ in others),
            )
    return {r: out[r] for r in ROLES if r in out}


def _spec_of(c: Candidate, priority: int) -> RoleSpec:
    return RoleSpec(
        c.role,
        c.kind,
        c.path,
        priority,
        header_path=c.header_path,
        header_at_front=c.header_at_front,
        value_doubles=c.value_doubles,
        trailing=c.trailing,
        node=c.node,
        found_type=c.found_type,
    )


def get_path(msg: Any, path: str | None) -> Any:
    """The sub-message at a dotted field path ('' or None: the message itself)."""
    return attrgetter(path)(msg) if path else msg


def stamp_ns(header: Any) -> int | None:
    """A header's stamp as int64 ns (ROS 2 sec/nanosec, ROS 1 sec/nsec, or JSON), None without one."""
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return None
    nsec = getattr(stamp, "nanosec", getattr(stamp, "nsec", 0))
    return int(stamp.sec) * 1_000_000_000 + int(nsec)


def header_stamp_ns(msg: Any, header_path: str | None = "header") -> int | None:
    """The stamp of the header at `header_path` in `msg` as int64 ns; None without one."""
    if header_path is None:
        return None
    return stamp_ns(get_path(msg, header_path))


class PoseSamples:
    """Decoded pose samples: header stamps [ns] (-1 when absent), position [m], quaternion x, y, z, w."""

    def __init__(
        self,
        stamp_ns: Int64Array,
        values: FloatArray,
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
    payloads: Sequence[bytes], encoding: Encoding, n: int, stamped: bool, after: int = 0
) -> tuple[Int64Array, FloatArray] | None:
    """Header stamp and the `n` float64 that end `after` bytes before the end of each payload, vectorised
    per payload length.

    Valid for messages whose values are `n` doubles followed by `after` bytes of fixed-size fields and, when
    `stamped`, whose header leads (PoseStamped, WrenchStamped, iiwa_msgs CartesianPose and CartesianWrench,
    custom types laid out like them): the stamp sits at bytes 4–12 and the values at a fixed distance from
    the end, whatever lies between. Without a header the stamps are -1. Returns None when a payload is too
    short or big-endian CDR shows up.
    """
    count = len(payloads)
    stamps = np.full(count, -1, dtype=np.int64)
    values = np.empty((count, n), dtype=np.float64)
    lengths = np.fromiter((len(p) for p in payloads), dtype=np.int64, count=count)
    stamp_at = 4  # CDR: after the 4-byte encapsulation header; ROS 1: after the uint32 seq
    shortest = after + (stamp_at + 12 + 8 * n if stamped else 8 * n + (4 if encoding == "cdr" else 0))
    for length in sorted(set(lengths.tolist())):  # np.unique would import numpy.ma (~60 ms)
        idx = np.flatnonzero(lengths == length)
        if length < shortest:
            return None
        block = np.frombuffer(b"".join(payloads[int(i)] for i in idx), dtype=np.uint8).reshape(
            len(idx), length
        )
        if encoding == "cdr" and np.any(block[:, 1] != 1):
            return None  # big-endian or XCDR2 encapsulation: leave it to the generic decoder
        if stamped:
            sec = block[:, stamp_at : stamp_at + 4].copy().view("<i4" if encoding == "cdr" else "<u4")[:, 0]
            nsec = block[:, stamp_at + 4 : stamp_at + 8].copy().view("<u4")[:, 0]
            stamps[idx] = sec.astype(np.int64) * 1_000_000_000 + nsec.astype(np.int64)
        values[idx] = block[:, length - after - 8 * n : length - after].copy().view("<f8")
    return stamps, values


def _vector(v: Any) -> list[float]:
    return [float(v.x), float(v.y), float(v.z)]


def _quat(q: Any) -> list[float]:
    return [float(q.x), float(q.y), float(q.z), float(q.w)]


def decode_vectors(
    raw: RawTopic, decoder: MessageDecoder, spec: RoleSpec, tf_child: str | None = None
) -> PoseSamples:
    """Decode a pose or wrench topic into samples (values: 7 columns for pose, 6 for wrench)."""
    payloads = raw.payloads or []
    n_out = 6 if spec.role == "wrench" else 7
    if not payloads:
        return PoseSamples(np.empty(0, np.int64), np.empty((0, n_out)), "")
    if spec.kind == "tf":
        return _decode_tf(payloads, decoder, raw.msgtype, tf_child)
    first = decoder.decode(payloads[0], raw.msgtype)
    header = get_path(first, spec.header_path) if spec.header_path is not None else None
    frame_id = str(getattr(header, "frame_id", ""))
    child = str(getattr(get_path(first, spec.node), "child_frame_id", "")) if spec.kind == "transform" else ""
    stamped = spec.header_path is not None
    after = batch_offset(spec, decoder.encoding, n_out)
    if after is not None:
        result = _trailing_doubles(payloads, decoder.encoding, n_out, stamped, after)
        if result is not None and _agrees(result, payloads, decoder, raw.msgtype, spec):
            return PoseSamples(result[0], result[1], frame_id, child)
    elif decoder.encoding != "json" and spec.value_doubles == n_out:
        result = _walked(payloads, decoder, raw.msgtype, spec, n_out)
        if result is not None and _agrees(result, payloads, decoder, raw.msgtype, spec):
            return PoseSamples(result[0], result[1], frame_id, child)
    get, with_stamp = _row_getter(spec, first)
    decode, msgtype = decoder.decode, raw.msgtype
    try:
        rows = [get(decode(payload, msgtype)) for payload in payloads]
    except (AttributeError, TypeError):  # a JSON message without some field: read it the slow way
        return _decode_each(payloads, decoder, msgtype, spec, n_out, frame_id, child)
    table = np.array(rows, dtype=np.float64).reshape(len(payloads), -1)
    stamps = np.full(len(payloads), -1, dtype=np.int64)
    if with_stamp:
        stamps = table[:, n_out].astype(np.int64) * 1_000_000_000 + table[:, n_out + 1].astype(np.int64)
        stamps[stamps == 0] = -1
    return PoseSamples(stamps, np.ascontiguousarray(table[:, :n_out]), frame_id, child)


def _walked(
    payloads: Sequence[bytes], decoder: MessageDecoder, msgtype: str, spec: RoleSpec, n_out: int
) -> tuple[Int64Array, FloatArray] | None:
    """The batch decode of layouts with variable-size fields after the values (see layout.py)."""
    stamp = None if spec.header_path is None else f"{spec.header_path}.stamp"
    marks = {spec.path: 8} | ({} if stamp is None else {stamp: 4})
    ops = compile_layout(msgtype, decoder.typestore.fielddefs, marks)
    if ops is None:
        return None
    return batch_values(ops, payloads, decoder.encoding, spec.path, n_out, stamp)


def batch_offset(spec: RoleSpec, encoding: Encoding, n_out: int) -> int | None:
    """Bytes between the values and the payload's end when the batch decode applies, else None."""
    if encoding == "json" or spec.value_doubles != n_out or spec.trailing is None:
        return None
    if spec.header_path is not None and not spec.header_at_front:
        return None
    return trailing_bytes(spec.trailing, encoding)


_FIELDS = {
    "wrench": ("force.x", "force.y", "force.z", "torque.x", "torque.y", "torque.z"),
    "transform": ("translation.x", "translation.y", "translation.z", *(f"rotation.{c}" for c in "xyzw")),
    "pose": ("position.x", "position.y", "position.z", *(f"orientation.{c}" for c in "xyzw")),
}


def _row_getter(spec: RoleSpec, first: Any) -> tuple[Any, bool]:
    """One C-level getter of a message's values (and header sec, nsec when it has a stamp): the decode loop
    then costs one deserialise and one call per message."""
    prefix = f"{spec.path}." if spec.path else ""
    names = [prefix + name for name in _FIELDS[spec.kind]]
    stamp = None if spec.header_path is None else getattr(get_path(first, spec.header_path), "stamp", None)
    if stamp is not None:
        nsec = "nanosec" if hasattr(stamp, "nanosec") else "nsec"
        names += [f"{spec.header_path}.stamp.sec", f"{spec.header_path}.stamp.{nsec}"]
    return attrgetter(*names), stamp is not None


def _decode_each(
    payloads: Sequence[bytes],
    decoder: MessageDecoder,
    msgtype: str,
    spec: RoleSpec,
    n_out: int,
    frame_id: str,
    child: str,
) -> PoseSamples:
    """Message by message, tolerating messages without a header or stamp."""
    stamps = np.full(len(payloads), -1, dtype=np.int64)
    values = np.empty((len(payloads), n_out), dtype=np.float64)
    for i, payload in enumerate(payloads):
        msg = decoder.decode(payload, msgtype)
        stamps[i] = header_stamp_ns(msg, spec.header_path) or -1
        values[i] = _values(get_path(msg, spec.path), spec.kind)
    return PoseSamples(stamps, values, frame_id, child)


def _values(part: Any, kind: str) -> list[float]:
    if kind == "wrench":
        return _vector(part.force) + _vector(part.torque)
    if kind == "transform":
        return _vector(part.translation) + _quat(part.rotation)
    return _vector(part.position) + _quat(part.orientation)


def _agrees(
    result: tuple[Int64Array, FloatArray],
    payloads: Sequence[bytes],
    decoder: MessageDecoder,
    msgtype: str,
    spec: RoleSpec,
) -> bool:
    """Check the vectorised decode against the generic decoder on the first, middle and last message."""
    for i in sorted({0, len(payloads) // 2, len(payloads) - 1}):
        msg = decoder.decode(payloads[i], msgtype)
        expected = np.array(_values(get_path(msg, spec.path), spec.kind))
        stamp = header_stamp_ns(msg, spec.header_path)
        if (-1 if stamp is None else stamp) != result[0][i]:
            return False
        if not np.array_equal(expected, result[1][i], equal_nan=True):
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


def decode_scalar(raw: RawTopic, decoder: MessageDecoder, spec: RoleSpec) -> FloatArray:
    """Decode a scalar topic (std_msgs Float32/Float64 `data`)."""
    value = attrgetter(spec.path)
    return np.array(
        [float(value(decoder.decode(p, raw.msgtype))) for p in raw.payloads or []], dtype=np.float64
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


def frame_image(msg: Any, spec: RoleSpec) -> npt.NDArray[Any]:
    """Pixels of the image a frames message carries at `spec.path` (see `image_from_message`)."""
    return image_from_message(get_path(msg, spec.path), spec.found_type or "sensor_msgs/msg/Image")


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
