"""`--annotate`: the recording's channels byte-identical, the levels as Foxglove messages read back."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from spinefuse.analyze import analyze_session
from spinefuse.errors import ConfigError
from spinefuse.fusion.bundle import load_bundle
from spinefuse.io import open_session
from spinefuse.levels.scheme import CLASS_NAMES
from spinefuse.report.annotate import (
    ANNOTATIONS_TOPIC,
    EVENTS_TOPIC,
    METADATA_RECORD,
    SCAN_TOPIC,
    write_annotated_mcap,
)
from spinefuse.signals.grid import position_along_mm
from spinefuse_cli.main import app

pytest.importorskip("foxglove")
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader


def _decoder(schema: Any) -> Any:
    """A protobuf message class built from the FileDescriptorSet the MCAP carries."""
    files = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for f in files.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def _read(path: Path) -> tuple[dict[str, list[Any]], list[Any], str]:
    messages: dict[str, list[Any]] = {}
    with path.open("rb") as f:
        reader = make_reader(f)
        profile = reader.get_header().profile
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            messages.setdefault(channel.topic, []).append((schema, channel, message))
    with path.open("rb") as f:
        metadata = list(make_reader(f).iter_metadata())
    return messages, metadata, profile


@pytest.fixture(scope="module")
def annotated(labelled_session: Path, tiny_bundle: Path, tmp_path_factory: pytest.TempPathFactory) -> Any:
    bundle = load_bundle(tiny_bundle)
    session = open_session(labelled_session)
    analysis = analyze_session(labelled_session, bundle, session=session)
    out = tmp_path_factory.mktemp("annotate") / "annotated.mcap"
    written = write_annotated_mcap(analysis, session, out)
    return analysis, session, written


def test_original_messages_are_byte_identical(labelled_session: Path, annotated: Any) -> None:
    _, _, written = annotated
    original, original_meta, profile = _read(labelled_session)
    copy, copy_meta, copy_profile = _read(written.path)
    assert copy_profile == profile
    assert written.copied == "mcap"
    assert written.copied_messages == sum(len(v) for v in original.values())
    for topic, items in original.items():
        got = copy[topic]
        assert len(got) == len(items)
        for (s0, c0, m0), (s1, c1, m1) in zip(items, got, strict=True):
            assert m1.data == m0.data and m1.log_time == m0.log_time and m1.publish_time == m0.publish_time
            assert c1.message_encoding == c0.message_encoding and s1.data == s0.data and s1.name == s0.name
    assert {m.name for m in original_meta} < {m.name for m in copy_meta}
    with labelled_session.open("rb") as f0, written.path.open("rb") as f1:
        a0 = [(a.name, a.data) for a in make_reader(f0).iter_attachments()]
        a1 = [(a.name, a.data) for a in make_reader(f1).iter_attachments()]
    assert a0 == a1 and a0


def test_image_annotations_name_the_level_under_the_probe(annotated: Any) -> None:
    analysis, session, written = annotated
    messages, metadata, _ = _read(written.path)
    items = messages[ANNOTATIONS_TOPIC]
    assert len(items) == len(session.frames) == written.annotations
    schema = items[0][0]
    assert schema.name == "foxglove.ImageAnnotations" and schema.encoding == "protobuf"
    cls = _decoder(schema)
    fusion = analysis.methods["fusion"]
    frame_t = np.asarray(session.frames.t_ns)
    s = position_along_mm(analysis.signals.axis, session.pose, frame_t)
    grid = analysis.positions_mm
    checked = 0
    for (_, _, message), t, pos in zip(items, frame_t.tolist(), s.tolist(), strict=True):
        assert message.log_time == t
        decoded = cls.FromString(message.data)
        texts = {a.text.split(": ")[0]: a.text.split(": ")[1] for a in decoded.texts}
        assert set(texts) == {m.name for m in analysis.methods.values() if m.ran}
        stamp = decoded.texts[0].timestamp
        assert stamp.seconds * 1_000_000_000 + stamp.nanos == t
        if np.isfinite(pos) and grid[0] <= pos <= grid[-1]:
            k = int(np.argmin(np.abs(grid - pos)))
            assert texts["Fusion"] == CLASS_NAMES[int(fusion.localisation.classes[k])]
            checked += 1
    assert checked > 0.8 * len(items)
    record = next(m for m in metadata if m.name == METADATA_RECORD)
    assert record.metadata["input_sha256"] == analysis.input_sha256


def test_scan_channel_and_level_events(annotated: Any) -> None:
    analysis, session, written = annotated
    messages, _, _ = _read(written.path)
    scan = messages[SCAN_TOPIC]
    assert scan[0][0].encoding == "jsonschema" and scan[0][1].message_encoding == "json"
    docs = [json.loads(m.data) for _, _, m in scan]
    assert len(docs) == len(session.pose)
    grid = analysis.positions_mm
    force = analysis.signals.force.values
    inside = [d for d in docs if d["position_mm"] is not None and grid[0] <= d["position_mm"] <= grid[-1]]
    assert inside
    for d in inside[:: max(1, len(inside) // 50)]:
        k = int(np.argmin(np.abs(grid - d["position_mm"])))
        assert d["force"] == pytest.approx(float(force[k]))
        assert d["methods"]["fusion"]["level"] == CLASS_NAMES[d["methods"]["fusion"]["class"]]
    events = messages[EVENTS_TOPIC]
    cls = _decoder(events[0][0])
    logs = [cls.FromString(m.data) for _, _, m in events]
    n_levels = sum(len(m.levels) for m in analysis.methods.values() if m.ran)
    assert len(logs) == written.events == 2 * n_levels
    method = next(m for m in analysis.methods.values() if m.ran and m.levels)
    first = method.levels[0]
    about = [
        g.message
        for g in logs
        if g.name == f"spinefuse.{method.variant}" and f" {first.level} (" in g.message
    ]
    assert len(about) == 2 and "enters" in about[0] and "leaves" in about[1]
    assert f"{first.start_mm:.1f}" in about[0]
    times = [m.log_time for _, _, m in events]
    assert times == sorted(times)


def test_refuses_to_overwrite_the_input_and_leaves_nothing(
    labelled_session: Path, annotated: Any, tmp_path: Path
) -> None:
    analysis, session, _ = annotated
    with pytest.raises(ConfigError, match="must not overwrite"):
        write_annotated_mcap(analysis, session, labelled_session)
    assert not list(labelled_session.parent.glob(".*.partial"))


def test_cli_annotate(
    labelled_session: Path, tiny_bundle: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import spinefuse.analyze
    import spinefuse.io

    opened: list[Path] = []

    def counted(path: Any, *args: Any, **kwargs: Any) -> Any:
        opened.append(Path(path))
        return open_session(path, *args, **kwargs)

    monkeypatch.setattr(spinefuse.io, "open_session", counted)
    monkeypatch.setattr(spinefuse.analyze, "open_session", counted)
    out = tmp_path / "a.mcap"
    result = CliRunner().invoke(
        app,
        [
            "analyze",
            str(labelled_session),
            "--models",
            str(tiny_bundle),
            "--out",
            str(tmp_path / "r"),
            "--annotate",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    assert "annotated:" in result.output and out.is_file()
    assert opened == [labelled_session]  # analysed and annotated from one opening
    timings = json.loads((tmp_path / "r" / "report.json").read_text())["timings_s"]
    assert list(timings)[:5] == ["startup", "imports", "load_models", "open", "signals"]
    assert timings["open"] > 0
    messages, _, _ = _read(out)
    assert {ANNOTATIONS_TOPIC, SCAN_TOPIC, EVENTS_TOPIC} <= set(messages)


def test_ros1_bag_channels_are_copied(external: Path, tmp_path: Path, annotated: Any) -> None:
    """A real ROS 1 bag: each connection becomes a ros1msg schema and a ros1 channel, bytes unchanged."""
    from rosbags.highlevel import AnyReader

    from spinefuse.io.copy import copy_records

    bag = external / "recordings" / "tiago" / "force_sensor.bag"
    from mcap.writer import Writer

    out = tmp_path / "bag.mcap"
    with out.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="ros1", library="test")
        kind, n = copy_records(bag, writer)
        writer.finish()
    assert kind == "ros1"
    with AnyReader([bag]) as reader:
        raws = [bytes(raw) for _, _, raw in reader.messages()]
    messages, _, _ = _read(out)
    (topic,) = messages
    got = messages[topic]
    assert n == len(raws) == len(got) == 576
    assert [m.data for _, _, m in got] == raws
    schema, channel, _ = got[0]
    assert schema.encoding == "ros1msg" and schema.name == "geometry_msgs/WrenchStamped"
    assert channel.message_encoding == "ros1" and b"Wrench wrench" in schema.data
