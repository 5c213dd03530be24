"""Copying a recording's channels into a new MCAP, bytes unchanged (annotated and relabelled copies).

`copy_records(source, writer)` copies into an open `mcap.writer.Writer`: of an MCAP, every schema,
channel, message (log time, publish time, sequence, bytes), attachment and metadata record; of a ROS 1
or ROS 2 bag, each connection as a `ros1msg` / `ros2msg` schema with a `ros1` / `cdr` channel and the raw
message bytes. Other inputs (CSV, PLUS) have no channels: nothing is copied. Failures are re-raised as
`RecordingError` naming the source.
"""

from __future__ import annotations

import os
from collections.abc import Collection, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ..errors import RecordingError
from .rosbag import STORAGE_SUFFIXES


def _copy_mcap(source: Path, writer: Any, skip_attachments: Collection[str]) -> int:
    from mcap.reader import make_reader

    n = 0
    with source.open("rb") as f:
        reader = make_reader(f)
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.id not in channels:
                schema_id = 0
                if schema is not None:
                    if schema.id not in schemas:
                        schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                    schema_id = schemas[schema.id]
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schema_id, dict(channel.metadata)
                )
            writer.add_message(
                channels[channel.id],
                log_time=message.log_time,
                data=message.data,
                publish_time=message.publish_time,
                sequence=message.sequence,
            )
            n += 1
    with source.open("rb") as f:
        reader = make_reader(f)
        for attachment in reader.iter_attachments():
            if attachment.name in skip_attachments:
                continue
            writer.add_attachment(
                attachment.create_time,
                attachment.log_time,
                attachment.name,
                attachment.media_type,
                attachment.data,
            )
    with source.open("rb") as f:
        reader = make_reader(f)
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, dict(record.metadata))
    return n


def _copy_bag(source: Path, writer: Any) -> tuple[str, int]:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    bag = source.parent if source.suffix in STORAGE_SUFFIXES else source
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        ros1 = bag.is_file()
        channels: dict[int, int] = {}
        for conn in reader.connections:
            msgdef = getattr(conn.msgdef, "data", "") or ""
            if not msgdef and not ros1:
                try:
                    msgdef, _ = reader.typestore.generate_msgdef(conn.msgtype, ros_version=2)
                except Exception:
                    msgdef = ""
            name = conn.msgtype.replace("/msg/", "/") if ros1 else conn.msgtype
            schema = writer.register_schema(name, "ros1msg" if ros1 else "ros2msg", msgdef.encode())
            meta = {"md5sum": conn.digest} if ros1 else {}
            channels[conn.id] = writer.register_channel(conn.topic, "ros1" if ros1 else "cdr", schema, meta)
        n = 0
        for conn, t_ns, raw in reader.messages():
            writer.add_message(channels[conn.id], log_time=int(t_ns), data=bytes(raw), publish_time=int(t_ns))
            n += 1
    return ("ros1" if ros1 else "ros2"), n


def input_kind(source: Path) -> str:
    """'mcap', 'bag' (ROS 1 or ROS 2) or 'none' (nothing to copy)."""
    if source.is_dir() or source.suffix in (".bag", ".db3"):
        return "bag"
    with source.open("rb") as f:
        magic = f.read(8)
    return "mcap" if magic.startswith(b"\x89MCAP") else "none"


def recording_profile(source: Path) -> str:
    """The MCAP profile to write a copy of `source` under ('ros1', 'ros2', or the MCAP's own)."""
    kind = input_kind(source)
    if kind == "mcap":
        from mcap.reader import make_reader

        with source.open("rb") as f:
            return str(make_reader(f).get_header().profile)
    if kind == "bag":
        return "ros1" if source.is_file() and source.suffix == ".bag" else "ros2"
    return ""


def copy_records(source: Path, writer: Any, *, skip_attachments: Collection[str] = ()) -> tuple[str, int]:
    """Copy `source`'s channels into `writer`; returns what was copied ('mcap', 'ros1', 'ros2' or 'none')
    and the number of messages. Attachments named in `skip_attachments` are left out (MCAP only)."""
    kind = input_kind(source)
    try:
        if kind == "mcap":
            return "mcap", _copy_mcap(source, writer, skip_attachments)
        if kind == "bag":
            return _copy_bag(source, writer)
    except RecordingError:
        raise
    except Exception as exc:
        raise RecordingError(source, f"its channels cannot be copied: {exc}") from exc
    return "none", 0


@contextmanager
def copy_writer(source: Path, out: Path) -> Iterator[Any]:
    """An MCAP writer (uncompressed chunks) under `source`'s profile, on a temporary file beside `out`
    that becomes `out` when the block ends without error; on an error nothing is left at `out`."""
    from mcap.writer import CompressionType, Writer

    from .. import __version__

    tmp = out.with_name(f".{out.name}.partial")
    try:
        with tmp.open("wb") as f:
            writer = Writer(f, compression=CompressionType.NONE)
            writer.start(profile=recording_profile(source), library=f"spinefuse {__version__}")
            yield writer
            writer.finish()  # type: ignore[no-untyped-call]
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
