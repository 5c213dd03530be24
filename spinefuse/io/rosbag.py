"""ROS 1 bags and ROS 2 bags (sqlite3 or MCAP storage; folders, bare storage files, split files).

Backed by `rosbags`: message types come from the definitions embedded in the bag (ROS 1 connection
headers, ROS 2 type descriptions) on top of the standard ROS 2 types, so custom types such as iiwa_msgs
need no hand-written list. Each failure of `rosbags` is re-raised as a `RecordingError` naming the path.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..arrays import Int64Array
from ..errors import DecodeError, RecordingError
from .assemble import assemble_session
from .options import OpenOptions
from .ros import Encoding, MessageDecoder, RawTopic, RoleSpec, frame_image, normalize_msgtype, role_specs
from .session import FrameSource, Session
from .sidecar import attach_sidecars

STORAGE_SUFFIXES = (".db3", ".mcap")


def _reader(paths: Sequence[Path]) -> Any:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    return AnyReader(list(paths), default_typestore=get_typestore(Stores.ROS2_HUMBLE))


def _explain(path: Path, exc: Exception) -> RecordingError:
    text = str(exc) or type(exc).__name__
    if "Could not parse" in text or "not supported" in text or "Profile" in text:
        text = f"rosbags cannot read it: {text}"
    return RecordingError(path, text)


class _BagFrames(FrameSource):
    """Frames of one topic, fetched by re-reading the bag (sequentially, or by time for one frame)."""

    def __init__(
        self,
        paths: Sequence[Path],
        topic: str,
        t_log: Int64Array,
        keep: npt.NDArray[np.intp],
        t_ns: Int64Array,
        spec: RoleSpec,
    ) -> None:
        super().__init__(t_ns)
        self._paths, self._topic, self._spec = list(paths), topic, spec
        self._keep, self._t_log = keep, t_log

    def _messages(
        self, start: int | None = None, stop: int | None = None
    ) -> Iterator[tuple[Any, Any, bytes]]:
        with _reader(self._paths) as reader:
            conns = [c for c in reader.connections if c.topic == self._topic]
            for conn, _t, raw in reader.messages(connections=conns, start=start, stop=stop):
                yield reader, conn, raw

    def _image(self, index: int, reader: Any, conn: Any, raw: bytes) -> npt.NDArray[Any]:
        try:
            return frame_image(reader.deserialize(raw, conn.msgtype), self._spec)
        except Exception as exc:  # rosbags' SerdeError, ImageError, short payloads
            raise DecodeError(self._paths[0], f"frame {index}: {exc}", topic=self._topic) from exc

    def read(self, index: int) -> npt.NDArray[Any]:
        t = int(self._t_log[self._keep[index]])
        for reader, conn, raw in self._messages(t, t + 1):
            return self._image(index, reader, conn, raw)
        raise RecordingError(
            self._paths[0], f"frame {index} at {t} ns is no longer in the bag", topic=self._topic
        )

    def iter_range(self, start: int, stop: int) -> Iterator[npt.NDArray[Any]]:
        if stop <= start:
            return
        wanted = {int(k): i for i, k in enumerate(self._keep[start:stop], start=start)}
        first = int(self._t_log[self._keep[start]])
        offset = int(np.searchsorted(self._t_log, first, side="left"))
        for position, (reader, conn, raw) in enumerate(self._messages(first), start=offset):
            index = wanted.pop(position, None)
            if index is not None:
                yield self._image(index, reader, conn, raw)
            if not wanted:
                return


def _collect(reader: Any) -> tuple[list[RawTopic], int]:
    """One pass over every message: times for all topics, payloads for pose/wrench/probability
    candidates, the first bytes of each frame."""
    encoding: Encoding = "cdr" if reader.is2 else "ros1"
    topics: dict[str, RawTopic] = {}
    unsupported: dict[str, str] = {}
    for conn in reader.connections:
        msgtype = normalize_msgtype(conn.msgtype)
        raw = topics.get(conn.topic)
        if raw is None:
            raw = RawTopic(conn.topic, msgtype, encoding, declared_count=0)
            if conn.msgtype in reader.typestore.fielddefs:
                raw.specs = role_specs(conn.msgtype, reader.typestore)
            if conn.msgtype not in reader.typestore.fielddefs:
                unsupported[conn.topic] = (
                    f"type {conn.msgtype} has no definition in the bag or the ROS 2 defaults"
                )
            if "frames" in raw.specs:
                raw.heads = []
            elif raw.wants_payloads:
                raw.payloads = []
            topics[conn.topic] = raw
        raw.declared_count = (raw.declared_count or 0) + int(conn.msgcount)
    count = 0
    for conn, t, data in reader.messages():
        raw = topics[conn.topic]
        raw.log_t_ns.append(int(t))
        if raw.heads is not None:
            raw.heads.append(bytes(data[:16]))
        elif raw.payloads is not None:
            raw.payloads.append(bytes(data))
        count += 1
    for topic, why in unsupported.items():
        if topics[topic].log_t_ns:
            topics[topic].error = why
    return list(topics.values()), count


def _storage_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix in STORAGE_SUFFIXES)


def open_rosbag(path: Path, options: OpenOptions) -> Session:
    """Open a ROS 1 `.bag`, a ROS 2 bag folder, or a bare ROS 2 `.db3` storage file as a `Session`."""
    paths = [path]
    warnings: list[str] = []
    try:
        with _reader(paths) as reader:
            topics, count = _collect(reader)
            is2 = bool(reader.is2)
            typestore = reader.typestore
        declared = sum(t.declared_count or 0 for t in topics)
        if path.is_dir() and count < declared and _storage_files(path):
            # rosbags can drop messages of a bag folder whose metadata disagrees with its storage
            # (for instance QoS strings); the storage files themselves hold the truth.
            paths = _storage_files(path)
            with _reader(paths) as reader:
                retry, retry_count = _collect(reader)
                typestore = reader.typestore
            warnings.append(
                f"metadata.yaml declares {declared} messages but {count} were read through it; "
                f"read the storage files directly instead ({retry_count} messages)"
            )
            topics, count = retry, retry_count
    except RecordingError:
        raise
    except Exception as exc:  # rosbags raises many exception types; all mean "cannot read this bag"
        raise _explain(path, exc) from exc
    for raw in topics:
        if raw.declared_count is not None and raw.declared_count != len(raw.log_t_ns):
            warnings.append(f"{raw.topic}: {raw.declared_count} messages declared, {len(raw.log_t_ns)} read")
    encoding: Encoding = "cdr" if is2 else "ros1"
    decoders: dict[str, MessageDecoder] = {encoding: MessageDecoder(typestore, encoding)}
    fmt = "rosbag2" if is2 else "rosbag1"

    def frame_source(raw: RawTopic, keep: npt.NDArray[np.intp], t_ns: Int64Array) -> FrameSource:
        spec = raw.specs["frames"]
        return _BagFrames(paths, raw.topic, np.asarray(raw.log_t_ns, dtype=np.int64), keep, t_ns, spec)

    session = assemble_session(path, fmt, topics, decoders, options, frame_source, warnings)
    attach_sidecars(session, options)
    return session
