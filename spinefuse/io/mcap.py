"""MCAP reader: one pass over the data section, frames left on disk until asked for.

The scan reads record headers and the payloads of small role candidates (pose, wrench, probability);
frame payloads in uncompressed chunks are skipped with a seek and later read directly by offset, so a
session is opened and its frames streamed with about one read of the file. Compressed chunks (zstd, lz4)
are decompressed once in the scan and once more when their frames are streamed.

Damaged files are salvaged: the scan stops at the first record that is cut short or declares a length
beyond the end of the file, and reports how many messages it recovered. Declared lengths are checked
against the file size before anything is allocated.
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import numpy.typing as npt

from ..arrays import Int64Array
from ..errors import DecodeError, RecordingError
from ..log import logger
from .assemble import assemble_session
from .options import OpenOptions
from .ros import (
    Encoding,
    MessageDecoder,
    RawTopic,
    RoleSpec,
    add_definition,
    defines_all,
    frame_image,
    new_typestore,
    normalize_msgtype,
    role_specs,
)
from .session import FrameSource, Labels, Session
from .sidecar import attach_sidecars

MAGIC = b"\x89MCAP0\r\n"
METADATA_NAME = "spinefuse.session"
LABELS_ATTACHMENT = "labels.json"
MAX_CHUNK_BYTES = 2 << 30
"""Refuse to inflate a chunk that declares more than this many bytes (a corrupt or hostile length)."""

_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_ATTACHMENT, _OP_STATISTICS, _OP_METADATA, _OP_DATA_END = 9, 11, 12, 15
_MSG_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_ENCODINGS: dict[str, Encoding] = {"cdr": "cdr", "ros1": "ros1", "json": "json"}


class _Cursor:
    """Little-endian field reader over a bytes-like record body."""

    def __init__(self, data: bytes | memoryview, pos: int = 0) -> None:
        self.data = memoryview(data)
        self.pos = pos

    def take(self, n: int) -> memoryview:
        if self.pos + n > len(self.data):
            raise ValueError(f"field of {n} bytes runs past the end of its record")
        out = self.data[self.pos : self.pos + n]
        self.pos += n
        return out

    def u16(self) -> int:
        return int.from_bytes(self.take(2), "little")

    def u32(self) -> int:
        return int.from_bytes(self.take(4), "little")

    def u64(self) -> int:
        return int.from_bytes(self.take(8), "little")

    def string(self) -> str:
        return bytes(self.take(self.u32())).decode("utf-8", errors="replace")

    def blob32(self) -> bytes:
        return bytes(self.take(self.u32()))

    def string_map(self) -> dict[str, str]:
        end = self.pos + self.u32()
        out = {}
        while self.pos < end:
            key = self.string()
            out[key] = self.string()
        return out


@dataclass(frozen=True)
class _Location:
    """Where a frame payload lives: directly at `offset` in the file, or inside a compressed chunk."""

    offset: int
    length: int
    chunk: tuple[int, int, str, int] | None = None  # (file offset, compressed size, compression, raw size)


@dataclass
class _Channel:
    topic: str
    encoding: Encoding | None
    msgtype: str
    raw: RawTopic | None
    frames: list[_Location] | None


def _inflate(data: bytes, compression: str, raw_size: int) -> bytes:
    """Decompress a chunk; every failure becomes a ValueError saying what went wrong."""
    if raw_size > MAX_CHUNK_BYTES:
        raise ValueError(f"chunk declares {raw_size} uncompressed bytes (limit {MAX_CHUNK_BYTES})")
    try:
        if compression == "zstd":
            import zstandard

            out: bytes = zstandard.ZstdDecompressor().decompress(data, max_output_size=raw_size)
        elif compression == "lz4":
            import lz4.frame

            out = lz4.frame.decompress(data)
        else:
            raise ValueError(f"unsupported chunk compression {compression!r} (zstd and lz4 are supported)")
    except ValueError:
        raise
    except Exception as exc:  # zstandard.ZstdError, lz4's RuntimeError
        raise ValueError(f"corrupt {compression} chunk: {exc}") from exc
    if len(out) != raw_size:
        raise ValueError(f"{compression} chunk inflates to {len(out)} bytes, not the declared {raw_size}")
    return out


class _Scan:
    """State of one pass over an MCAP file."""

    def __init__(self, path: Path, f: BinaryIO, size: int) -> None:
        self.path, self.f, self.size = path, f, size
        self.profile = ""
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channels: dict[int, _Channel] = {}
        self.order: list[int] = []
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, bytes] = {}
        self.declared: dict[int, int] | None = None
        self.messages = 0
        self.orphans = 0
        self.damage: str | None = None
        self.summary_damage: str | None = None
        self.stores: dict[str, Any] = {}
        self.standard_types = False

    # --- channels and types -------------------------------------------------------------------------
    def _store(self, encoding: str) -> Any:
        """The typestore of 'ros1' or 'cdr' payloads: empty at first, every type from the recording's
        schemas (`_add_standard_types` adds the standard ROS 2 ones where a CDR schema defines too few)."""
        if encoding not in self.stores:
            self.stores[encoding] = new_typestore("ros1")
        return self.stores[encoding]

    def _add_standard_types(self) -> None:
        """Add the standard ROS 2 types to the CDR store (once): loading them costs ~60 ms, which a recording
        whose schemas define every type they use does not pay. A type the recording defined stays as it
        defined it."""
        if not self.standard_types:
            store = self._store("cdr")
            standard = new_typestore("cdr")
            store.register({k: v for k, v in standard.fielddefs.items() if k not in store.fielddefs})
            self.standard_types = True

    def add_channel(self, cid: int, schema_id: int, topic: str, message_encoding: str) -> None:
        if cid in self.channels:
            return
        name, schema_encoding, data = self.schemas.get(schema_id, ("", "", b""))
        encoding = _ENCODINGS.get(message_encoding)
        msgtype = normalize_msgtype(name) if name else ""
        raw = None
        frames: list[_Location] | None = None
        if encoding is not None and msgtype:
            raw = RawTopic(topic, msgtype, encoding)
            text = data.decode("utf-8", errors="replace")
            store_key = "ros1" if encoding == "ros1" else "cdr"
            if encoding != "json" and text:
                fmt = (
                    "ros2idl"
                    if schema_encoding == "ros2idl"
                    else ("ros1msg" if encoding == "ros1" else "ros2msg")
                )
                failure = add_definition(self._store(store_key), msgtype, fmt, text)
            else:
                failure = None
            if encoding == "cdr" and not defines_all(self._store("cdr"), msgtype):
                self._add_standard_types()
            if failure and msgtype not in self._store(store_key).fielddefs:
                raw.error = failure
            raw.specs = role_specs(msgtype, self._store(store_key) if encoding != "json" else None)
            if "frames" in raw.specs:
                frames = []
                raw.heads = []
            elif raw.wants_payloads:
                raw.payloads = []
        elif encoding is None:
            raw = RawTopic(
                topic,
                msgtype or "(no schema)",
                "cdr",
                error=f"message encoding {message_encoding!r} is not supported (cdr, ros1, json are)",
            )
        else:
            raw = RawTopic(topic, "(no schema)", encoding, error="channel has no schema")
        self.channels[cid] = _Channel(topic, encoding, msgtype, raw, frames)
        self.order.append(cid)

    @staticmethod
    def check_message(length: int, log_time: int) -> None:
        """Refuse message records too short for their header or with a time past int64."""
        if length < 22:
            raise ValueError(f"message record of {length} bytes is shorter than its 22-byte header")
        if log_time >= 1 << 63:
            raise ValueError(f"message log time {log_time} does not fit int64 nanoseconds")

    def on_message(
        self,
        cid: int,
        log_time: int,
        payload_at: int,
        length: int,
        read: Any,
        chunk: tuple[int, int, str, int] | None,
    ) -> None:
        ch = self.channels.get(cid)
        if ch is None or ch.raw is None:
            self.orphans += 1
            return
        self.messages += 1
        raw = ch.raw
        raw.log_t_ns.append(log_time)
        if ch.frames is not None and raw.heads is not None:
            ch.frames.append(_Location(payload_at, length, chunk))
            raw.heads.append(read(payload_at, min(length, 16)))
        elif raw.payloads is not None:
            raw.payloads.append(read(payload_at, length))

    # --- records ------------------------------------------------------------------------------------
    def handle(self, op: int, body: bytes) -> None:
        c = _Cursor(body)
        if op == _OP_HEADER:
            self.profile = c.string()
        elif op == _OP_SCHEMA:
            sid = c.u16()
            name, enc = c.string(), c.string()
            self.schemas.setdefault(sid, (name, enc, c.blob32()))
        elif op == _OP_CHANNEL:
            cid, sid = c.u16(), c.u16()
            topic, enc = c.string(), c.string()
            self.add_channel(cid, sid, topic, enc)
        elif op == _OP_METADATA:
            name = c.string()
            self.metadata[name] = c.string_map()
        elif op == _OP_ATTACHMENT:
            c.u64(), c.u64()
            name, _media = c.string(), c.string()
            n = c.u64()
            if name == LABELS_ATTACHMENT:
                self.attachments[name] = bytes(c.take(n))
        elif op == _OP_STATISTICS:
            c.take(8 + 2 + 4 + 4 + 4 + 4 + 8 + 8)
            end = c.pos + c.u32()
            counts = {}
            while c.pos < end:
                cid = c.u16()
                counts[cid] = c.u64()
            self.declared = counts

    def read_summary(self) -> None:
        """Load schemas, channels and statistics from the summary section, when the footer is intact."""
        footer_at = self.size - len(MAGIC) - 29
        if footer_at < len(MAGIC):
            return
        self.f.seek(footer_at)
        tail = self.f.read(29 + len(MAGIC))
        if tail[-len(MAGIC) :] != MAGIC or tail[0] != _OP_FOOTER:
            return
        summary_start = int.from_bytes(tail[9:17], "little")
        if not len(MAGIC) < summary_start < footer_at:
            return
        self.f.seek(summary_start)
        blob = self.f.read(footer_at - summary_start)
        pos = 0
        while pos + 9 <= len(blob):
            op, length = blob[pos], int.from_bytes(blob[pos + 1 : pos + 9], "little")
            if pos + 9 + length > len(blob):
                break
            if op in (_OP_SCHEMA, _OP_CHANNEL, _OP_STATISTICS):
                try:
                    self.handle(op, blob[pos + 9 : pos + 9 + length])
                except (ValueError, UnicodeDecodeError) as exc:
                    self.summary_damage = f"summary record at byte {summary_start + pos} is corrupt ({exc})"
                    self.declared = None
                    return
            pos += 9 + length

    def scan(self) -> None:
        f = self.f
        f.seek(len(MAGIC))
        pos = len(MAGIC)

        def file_read(at: int, n: int) -> bytes:
            f.seek(at)
            return f.read(n)

        while True:
            head = f.read(9)
            if len(head) < 9:
                if head or pos < self.size:
                    self.damage = f"the file ends inside a record header at byte {pos}"
                elif pos == self.size:
                    self.damage = "the file ends without a footer (recording was cut short)"
                break
            op, length = head[0], int.from_bytes(head[1:9], "little")
            if length > self.size - pos - 9:
                self.damage = (
                    f"record at byte {pos} (opcode {op:#04x}) declares {length} bytes but only "
                    f"{self.size - pos - 9} remain"
                )
                if op == _OP_CHUNK:
                    self._salvage_chunk(pos + 9, file_read)
                break
            body_at = pos + 9
            try:
                if op == _OP_MESSAGE:
                    cid, _seq, log_time, _pub = _MSG_HEAD.unpack(f.read(_MSG_HEAD.size))
                    self.check_message(length, log_time)
                    self.on_message(cid, log_time, body_at + 22, length - 22, file_read, None)
                elif op == _OP_CHUNK:
                    self._chunk(body_at, length, file_read)
                elif op in (_OP_FOOTER, _OP_DATA_END):
                    break
                elif op in (_OP_HEADER, _OP_SCHEMA, _OP_CHANNEL, _OP_METADATA, _OP_ATTACHMENT):
                    f.seek(body_at)
                    self.handle(op, f.read(length))
            except (ValueError, struct.error, UnicodeDecodeError) as exc:
                self.damage = f"record at byte {pos} (opcode {op:#04x}) is corrupt: {exc}"
                break
            pos = body_at + length
            f.seek(pos)

    def _chunk(self, at: int, length: int, file_read: Any) -> None:
        f = self.f
        f.seek(at)
        fixed = f.read(8 + 8 + 8 + 4 + 4)
        raw_size = int.from_bytes(fixed[16:24], "little")
        comp_len = int.from_bytes(fixed[28:32], "little")
        if comp_len > 64:
            raise ValueError(f"compression name of {comp_len} bytes")
        compression = f.read(comp_len).decode("ascii", errors="replace")
        records_len = int.from_bytes(f.read(8), "little")
        records_at = at + 32 + comp_len + 8
        if records_at + records_len > at + length:
            raise ValueError("chunk records run past the chunk")
        if compression == "":
            self._records(records_at, records_len, file_read, None)
            return
        data = _inflate(f.read(records_len), compression, raw_size)
        chunk = (records_at, records_len, compression, raw_size)
        self._records(0, len(data), lambda a, n: data[a : a + n], chunk, memoryview(data))

    def _salvage_chunk(self, at: int, file_read: Any) -> None:
        """Keep the complete messages of an uncompressed chunk that the file cuts short."""
        try:
            self.f.seek(at)
            fixed = self.f.read(32)
            comp_len = int.from_bytes(fixed[28:32], "little")
            if len(fixed) < 32 or comp_len != 0:
                return  # a compressed chunk cut short cannot be inflated
            records_len = int.from_bytes(self.f.read(8), "little")
            records_at = at + 32 + 8
            available = max(0, min(records_len, self.size - records_at))
            self._records(records_at, available, file_read, None, stop_at_end=True)
        except (ValueError, struct.error, UnicodeDecodeError):
            return

    def _records(
        self,
        start: int,
        total: int,
        read: Any,
        chunk: tuple[int, int, str, int] | None,
        view: memoryview | None = None,
        stop_at_end: bool = False,
    ) -> None:
        pos, end = start, start + total
        while pos + 9 <= end:
            head = read(pos, 9)
            op, length = head[0], int.from_bytes(head[1:9], "little")
            if pos + 9 + length > end:
                if stop_at_end:
                    return
                raise ValueError(f"chunk record at {pos} declares {length} bytes past the chunk end")
            if op == _OP_MESSAGE:
                cid, _seq, log_time, _pub = _MSG_HEAD.unpack(read(pos + 9, _MSG_HEAD.size))
                self.check_message(length, log_time)
                self.on_message(cid, log_time, pos + 9 + 22, length - 22, read, chunk)
            elif op in (_OP_SCHEMA, _OP_CHANNEL):
                self.handle(op, read(pos + 9, length))
            pos += 9 + length


class _McapFrames(FrameSource):
    """Frames of one MCAP topic, read by offset; compressed chunks are inflated once per visit."""

    def __init__(
        self,
        path: Path,
        t_ns: Int64Array,
        locations: list[_Location],
        decoder: MessageDecoder,
        msgtype: str,
        spec: RoleSpec,
        topic: str,
    ) -> None:
        super().__init__(t_ns)
        self._path, self._locations, self._decoder, self._msgtype = path, locations, decoder, msgtype
        self._spec = spec
        self.topic = topic
        self._cached: tuple[int, bytes] | None = None

    def _payload(self, fd: int, loc: _Location) -> bytes:
        if loc.chunk is None:
            return os.pread(fd, loc.length, loc.offset)
        at, size, compression, raw_size = loc.chunk
        if self._cached is None or self._cached[0] != at:
            self._cached = (at, _inflate(os.pread(fd, size, at), compression, raw_size))
        return self._cached[1][loc.offset : loc.offset + loc.length]

    def _image(self, fd: int, index: int) -> npt.NDArray[Any]:
        try:
            payload = self._payload(fd, self._locations[index])
            return frame_image(self._decoder.decode(payload, self._msgtype), self._spec)
        except (ValueError, OSError) as exc:  # ImageError is a ValueError
            raise DecodeError(self._path, f"frame {index}: {exc}", topic=self.topic) from exc

    def read(self, index: int) -> npt.NDArray[Any]:
        fd = os.open(self._path, os.O_RDONLY)
        try:
            return self._image(fd, index)
        finally:
            os.close(fd)

    def iter_range(self, start: int, stop: int) -> Iterator[npt.NDArray[Any]]:
        fd = os.open(self._path, os.O_RDONLY)
        try:
            for i in range(start, stop):
                yield self._image(fd, i)
        finally:
            os.close(fd)
            self._cached = None

    def iter_indices(self, indices: Sequence[int]) -> Iterator[npt.NDArray[Any]]:
        """Only the frames at `indices` are read and decoded (by offset)."""
        fd = os.open(self._path, os.O_RDONLY)
        try:
            for i in indices:
                yield self._image(fd, i)
        finally:
            os.close(fd)
            self._cached = None


def open_mcap(path: Path, options: OpenOptions) -> Session:
    """Open an MCAP file (ros2/CDR, ros1 or JSON message encodings) as a `Session`."""
    size = path.stat().st_size
    if size == 0:
        raise RecordingError(path, "the file is empty (0 bytes)")
    with path.open("rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise RecordingError(path, "not an MCAP file (the MCAP magic bytes are missing)")
        scan = _Scan(path, f, size)
        scan.read_summary()
        scan.scan()
    warnings: list[str] = []
    if scan.damage:
        if scan.messages == 0 and not scan.channels:
            raise RecordingError(path, f"damaged MCAP with nothing recoverable: {scan.damage}")
        warnings.append(f"damaged MCAP: {scan.damage}; recovered {scan.messages} messages")
        logger.warning("%s: %s", path, warnings[-1])
    if scan.summary_damage:
        warnings.append(f"{scan.summary_damage}; its declared counts were not used")
    if scan.orphans:
        warnings.append(f"{scan.orphans} messages on channels that were never declared were skipped")
    topics = []
    for cid in scan.order:
        ch = scan.channels[cid]
        assert ch.raw is not None
        if scan.declared is not None:
            ch.raw.declared_count = scan.declared.get(cid, 0)
        topics.append(ch.raw)
    decoders = {
        "cdr": MessageDecoder(scan._store("cdr"), "cdr"),
        "ros1": MessageDecoder(scan._store("ros1"), "ros1"),
        "json": MessageDecoder(None, "json"),
    }
    by_topic = {ch.raw.topic: ch for ch in scan.channels.values() if ch.raw is not None}

    def frame_source(raw: RawTopic, keep: npt.NDArray[np.intp], t_ns: Int64Array) -> FrameSource:
        locations = by_topic[raw.topic].frames or []
        return _McapFrames(
            path,
            t_ns,
            [locations[i] for i in keep],
            decoders[raw.encoding],
            raw.msgtype,
            raw.specs["frames"],
            raw.topic,
        )

    session = assemble_session(path, "mcap", topics, decoders, options, frame_source, warnings)
    _attach_embedded(session, scan)
    attach_sidecars(session, options)
    return session


def _attach_embedded(session: Session, scan: _Scan) -> None:
    """Metadata record and labels attachment written per data_schema, when present."""
    record = scan.metadata.get(METADATA_NAME)
    if record is not None:
        try:
            doc = json.loads(record.get("json", "{}"))
        except json.JSONDecodeError as exc:
            session.warnings.append(f"metadata record {METADATA_NAME!r} is not valid JSON: {exc}")
        else:
            if isinstance(doc, dict):
                session.metadata = doc
            else:
                session.warnings.append(
                    f"metadata record {METADATA_NAME!r} holds a {type(doc).__name__}, not an object"
                )
    labels = scan.attachments.get(LABELS_ATTACHMENT)
    if labels is not None:
        try:
            session.labels = Labels.from_dict(json.loads(labels), source=f"{scan.path}#{LABELS_ATTACHMENT}")
        except (ValueError, KeyError, TypeError) as exc:  # JSONDecodeError and UnicodeDecodeError included
            session.warnings.append(f"attachment {LABELS_ATTACHMENT!r} is not a valid labels document: {exc}")
