"""Tests of the CSV trace reader: synthetic files with known values, then the real UR3 spine scan."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from spinefuse.errors import ConfigError, RecordingError
from spinefuse.io.csv import open_csv
from spinefuse.io.options import OpenOptions
from spinefuse.io.session import RoleChoice, Session

EXTERNAL = Path(__file__).resolve().parents[2] / ".." / "shared" / "external"
SPINE_US = EXTERNAL / "spine-us"

T0 = 1_700_000_000.123456  # epoch seconds with whole microseconds
T0_NS = 1_700_000_000_123_456_000


def write(path: Path, header: list[str], rows: Sequence[Sequence[object]], sep: str = ",") -> Path:
    lines = [sep.join(header)] + [sep.join(str(v) for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def scan(tmp_path: Path, n: int = 5, name: str = "scan.csv") -> Path:
    """A 100 Hz trace: Y_tcp advances 1 mm per row, Fz = -15 N, torque 0.1 N·m about x, probability i/10."""
    header = ["timestamp", "X_tcp", "Y_tcp", "Z_tcp", "Fx", "Fy", "Fz", "Mx", "My", "Mz", "Frame_Probability"]
    rows = [
        [f"{T0 + i * 0.01:.6f}", 0.5, 0.001 * i, 0.2, 0.0, 0.5, -15.0, 0.1, 0.0, 0.0, i / 10]
        for i in range(n)
    ]
    return write(tmp_path / name, header, rows)


def role(session: Session, name: str) -> RoleChoice:
    return next(r for r in session.roles if r.role == name)


# ---------------------------------------------------------------------------------------------- synthetic


def test_basic_trace_values(tmp_path: Path) -> None:
    s = open_csv(scan(tmp_path), OpenOptions())
    assert s.format == "csv" and s.time_base == "log" and s.frames is None
    assert s.pose is not None and s.wrench is not None and s.probability is not None
    assert len(s.pose) == len(s.wrench) == len(s.probability) == 5
    expected_t = T0_NS + np.arange(5, dtype=np.int64) * 10_000_000
    np.testing.assert_array_equal(s.pose.t_ns, expected_t)
    np.testing.assert_array_equal(s.wrench.t_ns, expected_t)
    assert s.pose.t_ns.dtype == np.int64
    np.testing.assert_allclose(s.pose.position_m[:, 1], [0.0, 0.001, 0.002, 0.003, 0.004])
    np.testing.assert_allclose(s.wrench.force_n[:, 2], -15.0)
    np.testing.assert_allclose(s.wrench.torque_nm[:, 0], 0.1)
    np.testing.assert_allclose(s.probability.values, [0.0, 0.1, 0.2, 0.3, 0.4])
    assert s.probability.name == "probability" and s.probability.topic == "csv:Frame_Probability"
    assert s.pose.topic == "csv:X_tcp,Y_tcp,Z_tcp"
    np.testing.assert_array_equal(s.pose.orientation_xyzw, np.tile([0.0, 0.0, 0.0, 1.0], (5, 1)))
    pose = role(s, "pose")
    assert pose.topic == "X_tcp,Y_tcp,Z_tcp"
    assert "detected by name" in pose.reason and "identity quaternion" in pose.reason
    assert role(s, "wrench").topic == "Fx,Fy,Fz,Mx,My,Mz"
    assert role(s, "frames").topic is None
    info = s.stream("pose")
    assert info is not None and info.msgtype == "csv/columns" and info.count == 5
    assert info.rate_hz == pytest.approx(100.0, rel=1e-3)
    assert info.start_ns == T0_NS and info.end_ns == T0_NS + 40_000_000
    assert s.duration_s == pytest.approx(0.04)
    assert s.warnings == []


@pytest.mark.parametrize(
    ("header", "values", "options", "expected"),
    [
        (
            "timestamp",
            ["1700000000123", "1700000000133"],
            {},
            [1_700_000_000_123_000_000, 1_700_000_000_133_000_000],
        ),
        (
            "time",
            ["1700000000123456", "1700000000123556"],
            {},
            [1_700_000_000_123_456_000, 1_700_000_000_123_556_000],
        ),
        (
            "stamp",
            ["1700000000123456789", "1700000000133456789"],
            {},
            [1_700_000_000_123_456_789, 1_700_000_000_133_456_789],
        ),
        ("t", ["0.0", "0.0125"], {}, [0, 12_500_000]),
        ("t", ["0", "25"], {"time_unit": "ms"}, [0, 25_000_000]),
        ("t_ns", ["0", "1000"], {}, [0, 1000]),
        ("time_ms", ["10.5", "20.5"], {}, [10_500_000, 20_500_000]),
    ],
)
def test_time_units(
    tmp_path: Path, header: str, values: list[str], options: dict[str, str], expected: list[int]
) -> None:
    path = write(tmp_path / "t.csv", [header, "x", "y", "z"], [[v, 1, 2, 3] for v in values])
    s = open_csv(path, OpenOptions(**options))  # type: ignore[arg-type]
    assert s.pose is not None
    assert s.pose.t_ns.tolist() == expected


def test_millimetre_positions_warn_unless_unit_given(tmp_path: Path) -> None:
    rows = [[i * 0.1, 100.0, 10.0 * i, 5.0] for i in range(4)]  # 30 mm along y
    path = write(tmp_path / "mm.csv", ["time", "pos_x", "pos_y", "pos_z"], rows)
    guessed = open_csv(path, OpenOptions())
    assert guessed.pose is not None
    np.testing.assert_allclose(guessed.pose.position_m[:, 1], [0, 10, 20, 30])  # not rescaled silently
    assert any("position_unit='mm'" in w for w in guessed.warnings)
    told = open_csv(path, OpenOptions(position_unit="mm"))
    assert told.pose is not None
    np.testing.assert_allclose(told.pose.position_m[:, 1], [0.0, 0.01, 0.02, 0.03])
    np.testing.assert_allclose(told.pose.position_m[0], [0.1, 0.0, 0.005])
    assert told.warnings == []
    assert "position in mm" in role(told, "pose").reason


def test_rotation_vector_becomes_quaternion(tmp_path: Path) -> None:
    half = math.sqrt(0.5)
    rows = [[0.0, 0.1, 0, 0, 0, 0, math.pi / 2], [0.1, 0.2, 0, 0, math.pi, 0, 0]]  # 90° about z, 180° about x
    path = write(
        tmp_path / "ur.csv", ["timestamp", "X_tcp", "Y_tcp", "Z_tcp", "Rx_tcp", "Ry_tcp", "Rz_tcp"], rows
    )
    s = open_csv(path, OpenOptions())
    assert s.pose is not None
    np.testing.assert_allclose(s.pose.orientation_xyzw[0], [0, 0, half, half], atol=1e-12)
    np.testing.assert_allclose(np.abs(s.pose.orientation_xyzw[1]), [1, 0, 0, 0], atol=1e-12)
    assert s.pose.topic == "csv:X_tcp,Y_tcp,Z_tcp,Rx_tcp,Ry_tcp,Rz_tcp"
    assert "rotvec" in role(s, "pose").reason


def test_quaternion_is_normalised_and_rpy_mapped(tmp_path: Path) -> None:
    half = math.sqrt(0.5)
    rows: list[list[float]] = [[0, 1, 0, 0, 0, 0, 2, 2], [0.1, 2, 0, 0, 0, 0, 0, 3]]
    path = write(tmp_path / "q.csv", ["t", "x", "y", "z", "qx", "qy", "qz", "qw"], rows)
    s = open_csv(path, OpenOptions())
    assert s.pose is not None
    np.testing.assert_allclose(s.pose.orientation_xyzw, [[0.0, 0.0, half, half], [0.0, 0.0, 0.0, 1.0]])
    euler: list[list[float]] = [[0, 1, 0, 0, 0, 0, math.pi / 2], [1, 2, 0, 0, 0, 0, 0]]
    rpy = write(tmp_path / "rpy.csv", ["t", "x", "y", "z", "a", "b", "c"], euler)
    s2 = open_csv(rpy, OpenOptions(csv_columns={"rpy": ["a", "b", "c"]}))
    assert s2.pose is not None
    np.testing.assert_allclose(s2.pose.orientation_xyzw[0], [0, 0, half, half], atol=1e-12)


def test_mapping_overrides_detection(tmp_path: Path) -> None:
    header = ["Zeit", "X_tcp", "Y_tcp", "Z_tcp", "ax", "ay", "az", "Kraft_x", "Kraft_y", "Kraft_z"]
    rows = [[i, 1, 2, 3, 10 + i, 20, 30, 1, 2, -12] for i in range(3)]
    path = write(tmp_path / "mapped.csv", header, rows)
    mapping = {"time": "zeit", "position": ["ax", "ay", "az"], "force": ["Kraft_x", "Kraft_y", "Kraft_z"]}
    s = open_csv(path, OpenOptions(csv_columns=mapping, position_unit="mm"))
    assert s.pose is not None and s.wrench is not None
    np.testing.assert_allclose(s.pose.position_m[:, 0], [0.010, 0.011, 0.012])
    assert s.pose.t_ns.tolist() == [0, 1_000_000_000, 2_000_000_000]
    pose = role(s, "pose")
    assert pose.topic == "ax,ay,az" and pose.reason.startswith("mapped")
    assert role(s, "wrench").topic == "Kraft_x,Kraft_y,Kraft_z"
    assert "no torque columns" in role(s, "wrench").reason
    np.testing.assert_array_equal(s.wrench.torque_nm, np.zeros((3, 3)))


def test_semicolon_and_tab_delimiters(tmp_path: Path) -> None:
    rows = [["0,0", "1,5", "0", "0", "-10,25"], ["0,5", "2,5", "0", "0", "-11"]]  # decimal commas
    semi = write(tmp_path / "semi.csv", ["time", "x", "y", "z", "fz"], rows, sep=";")
    s = open_csv(semi, OpenOptions(csv_columns={"force": ["x", "y", "fz"]}))
    assert s.pose is None and s.wrench is not None
    np.testing.assert_allclose(s.wrench.force_n[:, 2], [-10.25, -11.0])
    assert s.wrench.t_ns.tolist() == [0, 500_000_000]
    tab = write(tmp_path / "tab.tsv", ["time", "x", "y", "z"], [[0, 1, 2, 3], [1, 4, 5, 6]], sep="\t")
    s2 = open_csv(tab, OpenOptions())
    assert s2.pose is not None
    np.testing.assert_allclose(s2.pose.position_m[1], [4, 5, 6])


def test_nan_force_is_kept_and_counted(tmp_path: Path) -> None:
    path = scan(tmp_path)
    lines = path.read_text().splitlines()
    cells = lines[3].split(",")
    cells[4] = "nan"  # Fx of row 2
    cells[6] = "overload"  # Fz of row 2: not a number
    lines[3] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    s = open_csv(path, OpenOptions())
    assert s.wrench is not None and len(s.wrench) == 5
    assert np.isnan(s.wrench.force_n[2, 0]) and np.isnan(s.wrench.force_n[2, 2])
    assert s.wrench.finite.tolist() == [True, True, False, True, True]
    wrench, pose = s.stream("wrench"), s.stream("pose")
    assert wrench is not None and wrench.nonfinite == 1
    assert pose is not None and pose.nonfinite == 0


def test_rows_without_time_are_dropped_with_warning(tmp_path: Path) -> None:
    path = scan(tmp_path)
    lines = path.read_text().splitlines()
    lines[2] = "," + lines[2].split(",", 1)[1]  # empty time
    lines[4] = "n/a," + lines[4].split(",", 1)[1]
    path.write_text("\n".join(lines) + "\n")
    s = open_csv(path, OpenOptions())
    assert s.pose is not None and len(s.pose) == 3
    assert s.pose.t_ns.tolist() == [T0_NS, T0_NS + 20_000_000, T0_NS + 40_000_000]
    assert any("dropped 2 row(s)" in w for w in s.warnings)
    info = s.stream("pose")
    assert info is not None and info.count == 3


def test_unsorted_rows_and_exact_duplicates(tmp_path: Path) -> None:
    rows = [[0.2, 3, 0, 0], [0.0, 1, 0, 0], [0.1, 2, 0, 0], [0.1, 2, 0, 0], [0.3, 4, 0, 0]]
    s = open_csv(write(tmp_path / "u.csv", ["time", "x", "y", "z"], rows), OpenOptions())
    assert s.pose is not None
    assert s.pose.t_ns.tolist() == [0, 100_000_000, 200_000_000, 300_000_000]
    np.testing.assert_allclose(s.pose.position_m[:, 0], [1, 2, 3, 4])
    info = s.stream("pose")
    assert info is not None and info.duplicates == 1 and info.out_of_order == 1 and info.count == 5


def test_placeholder_columns_are_skipped(tmp_path: Path) -> None:
    rows = [[i, 0, 0, 0, 0.7, 0.1 * i, -0.2, 0] for i in range(3)]
    path = write(
        tmp_path / "p.csv", ["timestamp", "X_tcp", "Y_tcp", "Z_tcp", "X", "Y", "Z", "probability"], rows
    )
    s = open_csv(path, OpenOptions())
    assert s.pose is not None and s.pose.topic == "csv:X,Y,Z"
    pose = role(s, "pose")
    assert "skipped X_tcp,Y_tcp,Z_tcp" in pose.reason
    assert pose.candidates == ("X_tcp,Y_tcp,Z_tcp",)
    # a placeholder with no alternative is still used, and reported
    assert s.probability is not None and s.probability.values.tolist() == [0, 0, 0]
    assert s.warnings == ["columns probability (probability) hold only zeros or empty cells"]


def test_headerless_file_mapped_by_position(tmp_path: Path) -> None:
    path = tmp_path / "bare.csv"
    path.write_text("0.0,1,2,3\n0.5,4,5,6\n")
    s = open_csv(path, OpenOptions(csv_columns={"time": "0", "position": ["1", "2", "3"]}))
    assert s.pose is not None and s.pose.position_m.tolist() == [[1, 2, 3], [4, 5, 6]]
    with pytest.raises(RecordingError, match="no header row") as err:
        open_csv(path, OpenOptions())
    assert str(path) in str(err.value)


def test_sidecars_are_attached(tmp_path: Path) -> None:
    path = scan(tmp_path)
    doc = {"schema_version": 1, "subject_id": "S01"}
    (tmp_path / "scan.metadata.json").write_text(json.dumps(doc))
    assert open_csv(path, OpenOptions()).metadata == doc


def test_missing_mapped_column_names_it_and_lists_columns(tmp_path: Path) -> None:
    path = scan(tmp_path)
    with pytest.raises(RecordingError) as err:
        open_csv(path, OpenOptions(csv_columns={"force": ["Fx", "Fy", "F_z"]}))
    message = str(err.value)
    assert str(path) in message and "'F_z'" in message and "found columns:" in message
    assert "Fz" in message and "Frame_Probability" in message


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ("", "empty file"),
        ("\n  \n", "empty file"),
        ("timestamp,x,y,z\n", "0 data row"),
        ("timestamp,x,y,z\n0,1,2,3\n", "1 data row"),
        ("when,x,y,z\n0,1,2,3\n1,2,3,4\n", "no time column"),
        ("timestamp,x,y,z\n,1,2,3\nabc,2,3,4\n", "valid time"),
        ("1,2,3\n4,5,6\n", "no header row"),
        ("timestamp,x\n0,1\n1,2,3,4,5\n", "cannot parse"),
    ],
)
def test_bad_input_raises_recording_error_with_path(tmp_path: Path, content: str, needle: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(content)
    with pytest.raises(RecordingError) as err:
        open_csv(path, OpenOptions())
    assert str(path) in str(err.value) and needle in str(err.value)


def test_no_time_column_message_lists_names_and_columns(tmp_path: Path) -> None:
    path = write(tmp_path / "nt.csv", ["when", "X_tcp", "Y_tcp", "Z_tcp"], [[0, 1, 2, 3], [1, 2, 3, 4]])
    with pytest.raises(RecordingError) as err:
        open_csv(path, OpenOptions())
    message = str(err.value)
    assert "timestamp" in message and "t_ns" in message
    assert "found columns: when, X_tcp, Y_tcp, Z_tcp" in message


def test_binary_and_missing_files(tmp_path: Path) -> None:
    blob = tmp_path / "blob.csv"
    blob.write_bytes(b"\xff\xfe\x00\x81" * 64)
    for path in (blob, tmp_path / "absent.csv"):
        with pytest.raises(RecordingError) as err:
            open_csv(path, OpenOptions())
        assert str(path) in str(err.value)


@pytest.mark.parametrize(
    "options",
    [
        OpenOptions(position_unit="cm"),
        OpenOptions(time_unit="min"),
        OpenOptions(csv_columns={"speed": "v"}),
        OpenOptions(csv_columns={"position": ["x", "y"]}),
        OpenOptions(csv_columns={"rotvec": ["a", "b", "c"], "rpy": ["a", "b", "c"]}),
    ],
)
def test_bad_options_raise_config_error(tmp_path: Path, options: OpenOptions) -> None:
    with pytest.raises(ConfigError):
        open_csv(scan(tmp_path), options)


# ---------------------------------------------------------------------------------------------- real data


def real(name: str) -> Path:
    path = SPINE_US / name
    if not path.is_file():
        pytest.skip(f"real data not present: {path}")
    return path


def data_rows(path: Path) -> list[list[str]]:
    with path.open(newline="") as fh:
        return [row for row in csv.reader(fh) if row]


@pytest.mark.external
def test_real_ur3_scan() -> None:
    path = real("Move_thread_output0.csv")
    rows = data_rows(path)
    assert len(rows) - 1 == 1568  # header + 1,568 samples
    s = open_csv(path, OpenOptions())
    assert s.pose is not None and s.wrench is not None and s.probability is not None
    assert len(s.pose) == len(s.wrench) == len(s.probability) == len(rows) - 1
    assert s.pose.t_ns[0] == 1_623_073_137_360_596_000  # 1623073137.3605957 s, rounded to the µs
    y = s.pose.position_m[:, 1]
    assert y.max() - y.min() == pytest.approx(0.288, abs=0.002)
    assert s.pose.topic == "csv:X_tcp,Y_tcp,Z_tcp,Rx,Ry,Rz"
    np.testing.assert_allclose(np.linalg.norm(s.pose.orientation_xyzw, axis=1), 1.0)
    assert 10 < abs(float(s.wrench.force_n[:, 2].mean())) < 20
    p = s.probability.values
    assert p.min() >= 0.0
    # The authors' CNN output is not clipped: 205 rows exceed 1 (up to 1.21); they are kept and reported.
    assert int(np.count_nonzero(p > 1)) == 205 and p.max() == pytest.approx(1.2124, abs=1e-4)
    assert any("205 value(s) of 'Frame_Probability' lie outside [0, 1]" in w for w in s.warnings)
    info = s.stream("pose")
    assert info is not None and info.count == 1568 and info.nonfinite == 0
    assert info.rate_hz == pytest.approx(27, abs=1.0)
    assert s.duration_s == pytest.approx(59, abs=0.5)
    assert "X,Y,Z" in role(s, "pose").candidates


@pytest.mark.external
def test_real_high_rate_export_without_header() -> None:
    path = real("robot_frames_high_fps.csv")
    n = len(data_rows(path))
    s = open_csv(path, OpenOptions())
    assert s.pose is not None and s.wrench is not None and len(s.pose) == n == 1883
    assert s.pose.topic == "csv:X,Y,Z,Rx,Ry,Rz"  # X_tcp.. are all zero in this export
    assert any("no header row" in w for w in s.warnings)
    assert s.probability is not None and not s.probability.values.any()  # a placeholder column, reported
    assert any("Frame_Probability (probability) hold only zeros" in w for w in s.warnings)
    info = s.stream("pose")
    assert info is not None and info.rate_hz == pytest.approx(32, abs=1.0)
    assert s.duration_s == pytest.approx(59, abs=0.5)
    z = s.pose.position_m[:, 2]
    assert z.max() - z.min() == pytest.approx(0.288, abs=0.002)  # the same sweep, along base z
