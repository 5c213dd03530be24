"""Writing sessions as MCAP per data_schema: ROS 2 CDR messages, a metadata record, a labels attachment.

Default topics: /spinefuse/pose (geometry_msgs/PoseStamped), /spinefuse/wrench (WrenchStamped),
/spinefuse/frames (sensor_msgs/Image mono8 or mono16), /spinefuse/probability (std_msgs/Float32).
The file is written to a temporary name and renamed when complete, so a failed write leaves nothing.
Chunks are uncompressed by default: speckle frames gain little from zstd, and uncompressed chunks let
readers seek straight to a frame.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from .. import __version__
from ..arrays import FloatArray, Int64Array
from ..errors import RecordingError
from ..fsutil import WholeOrNothing
from .mcap import LABELS_ATTACHMENT, METADATA_NAME
from .session import Labels

POSE_TOPIC = "/spinefuse/pose"
WRENCH_TOPIC = "/spinefuse/wrench"
FRAMES_TOPIC = "/spinefuse/frames"
PROBABILITY_TOPIC = "/spinefuse/probability"

_TYPES = {
    "pose": "geometry_msgs/msg/PoseStamped",
    "wrench": "geometry_msgs/msg/WrenchStamped",
    "frames": "sensor_msgs/msg/Image",
    "probability": "std_msgs/msg/Float32",
}


def encode_stamped(t_ns: Int64Array, values: FloatArray, frame_id: str) -> list[bytes]:
    """CDR payloads (little endian) of Header-led messages ending in float64 fields, all at once.

    The layout is that of PoseStamped (7 doubles) and WrenchStamped (6): encapsulation, stamp, frame_id,
    padding to 8 bytes (counted after the encapsulation header), the doubles.
    """
    n = len(t_ns)
    name = frame_id.encode() + b"\x00"
    head = 4 + 4 + 4 + 4 + len(name)
    offset = 4 + -(-(head - 4) // 8) * 8
    block = np.zeros((n, offset + 8 * values.shape[1]), dtype=np.uint8)
    block[:, 1] = 1  # CDR little endian
    sec, nsec = np.divmod(np.asarray(t_ns, dtype=np.int64), 1_000_000_000)
    block[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(n, 4)
    block[:, 8:12] = nsec.astype("<u4").view(np.uint8).reshape(n, 4)
    block[:, 12:16] = np.frombuffer(np.uint32(len(name)).astype("<u4").tobytes(), dtype=np.uint8)
    block[:, 16:head] = np.frombuffer(name, dtype=np.uint8)
    block[:, offset:] = np.ascontiguousarray(values, dtype="<f8").view(np.uint8).reshape(n, -1)
    return [row.tobytes() for row in block]


def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


class SessionWriter(WholeOrNothing):
    """Stream a session into an MCAP file. Use as a context manager; `close()` commits the file.

    >>> with SessionWriter(path, metadata={...}) as w:
    ...     w.write_pose(t_ns, position_m, quat_xyzw)
    """

    def __init__(
        self,
        path: str | Path,
        *,
        metadata: dict[str, Any] | None = None,
        labels: Labels | dict[str, Any] | None = None,
        compression: str = "none",
        chunk_size: int = 4 << 20,
        frame_id: str = "base",
        sensor_frame_id: str = "ft_sensor",
    ) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self._tmp = self.path.with_name(f".{self.path.name}.partial")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = self._tmp.open("wb")
        except OSError as exc:
            raise RecordingError(self.path, f"cannot write here: {exc.strerror or exc}") from exc
        kinds = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}
        if compression not in kinds:
            raise RecordingError(
                self.path, f"unknown compression {compression!r} (one of {', '.join(kinds)})"
            )
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=kinds[compression])
        self._writer.start(profile="ros2", library=f"spinefuse {__version__}")
        self._store = _typestore()
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self.frame_id, self.sensor_frame_id = frame_id, sensor_frame_id
        self._metadata, self._labels = metadata, labels
        self._closed = False

    def _channel(self, role: str, topic: str | None) -> int:
        default = {
            "pose": POSE_TOPIC,
            "wrench": WRENCH_TOPIC,
            "frames": FRAMES_TOPIC,
            "probability": PROBABILITY_TOPIC,
        }[role]
        topic = topic or default
        if topic not in self._channels:
            msgtype = _TYPES[role]
            text, _ = self._store.generate_msgdef(msgtype, ros_version=2)
            schema = self._writer.register_schema(msgtype, "ros2msg", text.encode())
            self._channels[topic] = self._writer.register_channel(topic, "cdr", schema)
        return self._channels[topic]

    def _emit(self, cid: int, t_ns: int, payload: bytes) -> None:
        seq = self._seq.get(cid, 0)
        self._seq[cid] = seq + 1
        self._writer.add_message(cid, log_time=int(t_ns), data=payload, publish_time=int(t_ns), sequence=seq)

    def _header(self, t_ns: int, frame_id: str) -> Any:
        mod = self._store.types
        stamp = mod["builtin_interfaces/msg/Time"](
            sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000)
        )
        return mod["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def _cdr(self, msg: Any, msgtype: str) -> bytes:
        return bytes(self._store.serialize_cdr(msg, msgtype))

    def _write_stamped(
        self,
        role: str,
        topic: str | None,
        frame_id: str,
        t_ns: npt.ArrayLike,
        values: FloatArray,
        log_t_ns: npt.ArrayLike | None,
    ) -> None:
        t = np.asarray(t_ns, dtype=np.int64)
        log = t if log_t_ns is None else np.asarray(log_t_ns, dtype=np.int64)
        cid = self._channel(role, topic)
        for stamp, payload in zip(log, encode_stamped(t, values, frame_id), strict=True):
            self._emit(cid, int(stamp), payload)

    def write_pose(
        self,
        t_ns: npt.ArrayLike,
        position_m: npt.ArrayLike,
        orientation_xyzw: npt.ArrayLike,
        *,
        topic: str | None = None,
        log_t_ns: npt.ArrayLike | None = None,
    ) -> None:
        """Probe poses [m] in the base frame; `log_t_ns` (default: the header stamps) is the receive time."""
        values = np.c_[
            np.asarray(position_m, dtype=np.float64), np.asarray(orientation_xyzw, dtype=np.float64)
        ]
        self._write_stamped("pose", topic, self.frame_id, t_ns, values, log_t_ns)

    def write_wrench(
        self,
        t_ns: npt.ArrayLike,
        force_n: npt.ArrayLike,
        torque_nm: npt.ArrayLike,
        *,
        topic: str | None = None,
        log_t_ns: npt.ArrayLike | None = None,
    ) -> None:
        """Force [N] and torque [N·m] in the sensor frame."""
        values = np.c_[np.asarray(force_n, dtype=np.float64), np.asarray(torque_nm, dtype=np.float64)]
        self._write_stamped("wrench", topic, self.sensor_frame_id, t_ns, values, log_t_ns)

    def write_frame(
        self,
        t_ns: int,
        image: npt.NDArray[Any],
        *,
        topic: str | None = None,
        log_t_ns: int | None = None,
        frame_id: str = "probe",
    ) -> None:
        """One B-mode frame: H×W uint8 (mono8) or uint16 (mono16)."""
        if image.ndim != 2 or image.dtype not in (np.uint8, np.uint16):
            raise RecordingError(
                self.path, f"frames must be H×W uint8 or uint16, got {image.shape} {image.dtype}"
            )
        encoding = "mono8" if image.dtype == np.uint8 else "mono16"
        data = np.ascontiguousarray(image).astype(image.dtype.newbyteorder("<"), copy=False).view(np.uint8)
        msg = self._store.types[_TYPES["frames"]](
            header=self._header(int(t_ns), frame_id),
            height=image.shape[0],
            width=image.shape[1],
            encoding=encoding,
            is_bigendian=0,
            step=image.shape[1] * image.itemsize,
            data=data.reshape(-1),
        )
        self._emit(
            self._channel("frames", topic),
            int(t_ns if log_t_ns is None else log_t_ns),
            self._cdr(msg, _TYPES["frames"]),
        )

    def write_frames(
        self, frames: Iterable[tuple[int, npt.NDArray[Any]]], *, topic: str | None = None
    ) -> None:
        for t, image in frames:
            self.write_frame(t, image, topic=topic)

    def write_probability(
        self, t_ns: npt.ArrayLike, values: npt.ArrayLike, *, topic: str | None = None
    ) -> None:
        """A precomputed per-frame vertebra probability in [0, 1]."""
        cid = self._channel("probability", topic)
        for t, v in zip(np.asarray(t_ns, dtype=np.int64), np.asarray(values, dtype=float), strict=True):
            self._emit(
                cid,
                int(t),
                self._cdr(self._store.types[_TYPES["probability"]](data=float(v)), _TYPES["probability"]),
            )

    def set_metadata(self, metadata: dict[str, Any] | None) -> None:
        """Replace the session metadata written at `close` (e.g. completed once a capture has finished)."""
        self._metadata = metadata

    def set_labels(self, labels: Labels | dict[str, Any] | None) -> None:
        """Replace the labels written at `close`."""
        self._labels = labels

    def close(self) -> None:
        """Write metadata and labels, finish the file and move it into place."""
        if self._closed:
            return
        self._closed = True
        if self._metadata is not None:
            self._writer.add_metadata(METADATA_NAME, {"json": json.dumps(self._metadata, sort_keys=True)})
        if self._labels is not None:
            doc = self._labels.to_dict() if isinstance(self._labels, Labels) else self._labels
            self._writer.add_attachment(
                0, 0, LABELS_ATTACHMENT, "application/json", json.dumps(doc, sort_keys=True).encode()
            )
        self._writer.finish()  # type: ignore[no-untyped-call]
        self._file.close()
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        """Drop the partial file."""
        self._closed = True
        self._file.close()
        self._tmp.unlink(missing_ok=True)
