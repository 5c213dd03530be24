"""Label documents: order and overlap checks, the recording hash, atomic saves with a backup, frame CSV."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from spinefuse.errors import SchemaError
from spinefuse.label.document import (
    Extent,
    check_extents,
    extents_from_frames,
    frame_csv,
    labels_document,
    read_frame_csv,
    read_labels,
    save_labels,
)

SHA = "ab" * 32
OTHER = "cd" * 32


def test_check_extents_sorts_and_refuses_bad_orders() -> None:
    ordered = check_extents([Extent("L4", 40, 60), Extent("L5", 10, 30)], "x")
    assert [e.level for e in ordered] == ["L5", "L4"]
    with pytest.raises(SchemaError, match="overlaps L4"):
        check_extents([Extent("L5", 10, 45), Extent("L4", 40, 60)], "x")
    with pytest.raises(SchemaError, match="the probe meets L5 first"):
        check_extents([Extent("L4", 10, 30), Extent("L5", 40, 60)], "x")
    with pytest.raises(SchemaError, match="L3 is labelled 2 times"):
        check_extents([Extent("L3", 10, 30), Extent("L3", 40, 60)], "x")
    with pytest.raises(SchemaError, match="must be after start"):
        check_extents([Extent("L2", 30, 30)], "x")
    with pytest.raises(SchemaError, match="unknown level 'L7'"):
        check_extents([Extent("L7", 0, 1)], "x")


def test_save_is_atomic_keeps_a_backup_and_checks_the_hash(tmp_path: Path) -> None:
    path = tmp_path / "scan.labels.json"
    first = labels_document([Extent("L5", 10, 30)], SHA, annotator="ab")
    assert save_labels(path, first) is None
    second = labels_document([Extent("L5", 12, 31), Extent("L4", 40, 62.5)], SHA)
    backup = save_labels(path, second)
    assert backup == tmp_path / "scan.labels.json.bak"
    assert json.loads(backup.read_text())["levels"] == [{"level": "L5", "start_mm": 10.0, "end_mm": 30.0}]
    doc = read_labels(path, SHA)
    assert doc["levels"][1] == {"level": "L4", "start_mm": 40.0, "end_mm": 62.5}
    assert doc["recording_sha256"] == SHA
    with pytest.raises(SchemaError, match="made on another recording"):
        read_labels(path, OTHER)
    bad = dict(
        second,
        levels=[{"level": "L5", "start_mm": 10, "end_mm": 45}, {"level": "L4", "start_mm": 40, "end_mm": 60}],
    )
    with pytest.raises(SchemaError, match="overlaps"):
        save_labels(path, bad)
    assert read_labels(path, SHA) == doc  # the refused save changed nothing
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scan.labels.json", "scan.labels.json.bak"]


def test_per_frame_csv_round_trip(tmp_path: Path) -> None:
    t_ns = np.arange(12, dtype=np.int64) * 33_000_000 + 5
    positions = np.arange(12, dtype=np.float64) * 5.0  # 0 … 55 mm
    classes = ["background", "L5", "L5", "L5", "gap", "L4", "L4", "gap", "gap", "L3", "L3", "background"]
    extents = extents_from_frames(classes, positions, "x")
    assert extents == [Extent("L5", 5.0, 15.0), Extent("L4", 25.0, 30.0), Extent("L3", 45.0, 50.0)]
    text = frame_csv(extents, t_ns, positions)
    csv_path = tmp_path / "frames.csv"
    csv_path.write_text(text)
    assert read_frame_csv(csv_path, t_ns) == classes
    by_time = tmp_path / "by_time.csv"
    by_time.write_text("t_ns,class\n" + f"{t_ns[3]},L5\n{t_ns[4]},L5\n")
    assert read_frame_csv(by_time, t_ns)[2:6] == ["background", "L5", "L5", "background"]
    broken = tmp_path / "broken.csv"
    broken.write_text("frame,class\n0,L5\n1,L9\n")
    with pytest.raises(SchemaError, match="line 3: unknown class 'L9'"):
        read_frame_csv(broken, t_ns)
    twice = ["L5", "gap", "L5"]
    with pytest.raises(SchemaError, match="L5 is labelled 2 times"):
        extents_from_frames(twice, [0.0, 5.0, 10.0], "y.csv")
