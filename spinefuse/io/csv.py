"""Reader for CSV traces of robotic scans: one row per sample, one clock for every column.

A CSV has a single clock, so every stream shares the row times and `Session.time_base` is simply
`options.time_base` (log and header time cannot differ). Columns come from `options.csv_columns` or are
detected by name, case-insensitively, in the fixed order of `TIME_NAMES` and `GROUPS`: the first complete,
unused group wins, except that a group whose cells are all zero or empty (a logger's placeholder) loses to
any other match; mapped columns are reserved before detection starts.

Units: times become int64 ns, positions m, forces N, torques N·m, orientation a unit quaternion x, y, z, w
(rotation vectors and roll/pitch/yaw are in rad). The time unit is `options.time_unit`, else the column
name's suffix (`_s`, `_ms`, `_us`, `_ns`), else the median magnitude: ≥ 1e17 ns, ≥ 1e14 µs, ≥ 1e11 ms,
otherwise s (epoch seconds ~1.6e9, or relative seconds from ~0). Integer times convert exactly; fractional
times are rounded to the µs first. The position unit is `options.position_unit`, else m, with a warning when
the positions span more than 5 (which looks like mm).
"""

from __future__ import annotations

import csv as stdcsv
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
import pandas as pd

from ..arrays import BoolArray, FloatArray, Int64Array
from ..errors import ConfigError, RecordingError
from ..log import logger
from .options import OpenOptions
from .session import ROLES, PoseTrack, Role, RoleChoice, ScalarTrack, Session, StreamInfo, WrenchTrack
from .sidecar import attach_sidecars
from .timing import Ordering, find_gaps, order_samples, rate_hz

Names = tuple[str, ...]

TIME_NAMES: Names = (
    "timestamp", "time", "t", "stamp", "time_s", "timestamp_s", "t_s", "time_ms", "timestamp_ms", "t_ms",
    "time_us", "timestamp_us", "t_us", "time_ns", "timestamp_ns", "t_ns", "stamp_ns",
)  # fmt: skip


def _axes(stems: str, axes: str = "xyz") -> tuple[Names, ...]:
    return tuple(tuple(stem.replace("*", a) for a in axes) for stem in stems.split())


GROUPS: dict[str, tuple[Names, ...]] = {
    "time": tuple((n,) for n in TIME_NAMES),
    "position": _axes("*_tcp * pos_* p* tcp_* position_*"),
    "orientation": _axes("q* quat_* orientation_*", "xyzw"),
    "rotvec": _axes("r*_tcp r* rot_* rotvec_*"),
    "rpy": (("roll", "pitch", "yaw"),),
    "force": _axes("f* force_*"),
    "torque": _axes("m* t* torque_*"),
    "probability": (("frame_probability",), ("probability",), ("prob",), ("p_vertebra",)),
}
"""Column names looked for per `csv_columns` key, in order of preference (compared lower-case)."""

ORIENTATION_KEYS = ("orientation", "rotvec", "rpy")
_SIZES = {k: len(v[0]) for k, v in GROUPS.items()}
_TIME_SCALE = {"s": 10**9, "ms": 10**6, "us": 10**3, "ns": 1}
_SEPARATORS = {",": "comma", ";": "semicolon", "\t": "tab"}
_EMPTY = "; all its values are zero or empty"

POLYU_LAYOUT: Names = (
    "index", "timestamp", "X_im", "Y_im", "Frame_Probability", "X_tcp", "Y_tcp", "Z_tcp", "X", "Y", "Z",
    "Rx", "Ry", "Rz", "Fx", "Fy", "Fz", "Mx", "My", "Mz", "x_filt", "velocity_im", "velocity_force",
    "force_curr_filt", "stiffness", "class_num", "Frame_Probability_sacrum", "X_sac", "Y_sac",
)  # fmt: skip
"""Header of the Polyu_navigation UR3 scan logger, pandas index first. Its headerless exports (such as
robot_frames_high_fps.csv) hold the first 20 or all 29 of these; no other headerless layout is guessed."""


class _Pick(NamedTuple):
    columns: Names
    candidates: Names
    reason: str


class _Clock(NamedTuple):
    t: Int64Array  # [ns], sorted, exact duplicate rows removed
    rows: npt.NDArray[np.intp]  # positions in the table of the rows kept, in time order
    valid: int  # rows with a valid time
    ordering: Ordering
    note: str


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _read_table(path: Path, options: OpenOptions) -> tuple[pd.DataFrame, str, list[str]]:
    """The file as strings, its delimiter and notes. A header row is required (see `POLYU_LAYOUT`)."""
    try:
        with path.open(encoding="utf-8-sig", newline="") as fh:
            first = next((line for line in fh if line.strip()), "")
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordingError(path, f"cannot read as a text CSV file: {exc}") from exc
    if not first:
        raise RecordingError(path, "empty file: expected a header row and at least 2 data rows")
    sep = max(_SEPARATORS, key=first.count)
    cells = next(stdcsv.reader([first], delimiter=sep))
    headerless = all(_is_number(c) for c in cells)
    try:
        frame = pd.read_csv(
            path, sep=sep, header=None if headerless else 0, dtype=str, na_filter=False, skipinitialspace=True
        )
    except (ValueError, UnicodeDecodeError) as exc:  # pandas' ParserError and EmptyDataError are ValueErrors
        raise RecordingError(path, f"cannot parse as a {_SEPARATORS[sep]}-separated CSV: {exc}") from exc
    notes: list[str] = []
    if headerless:
        index = pd.to_numeric(frame.iloc[:, 0], errors="coerce").to_numpy(np.float64, na_value=np.nan)
        if frame.shape[1] in (20, len(POLYU_LAYOUT)) and np.array_equal(index, np.arange(len(frame))):
            frame.columns = list(POLYU_LAYOUT[: frame.shape[1]])
            notes.append(
                f"no header row; assumed the {frame.shape[1]}-column layout of the Polyu_navigation scan "
                "logger (index, timestamp, X_im, ...); pass csv_columns to override"
            )
        elif options.csv_columns:
            frame.columns = [str(i) for i in range(frame.shape[1])]
            notes.append("no header row; columns are named by position ('0', '1', ...) for csv_columns")
        else:
            raise RecordingError(
                path,
                f"no header row: the first line is {len(cells)} numbers; add a header naming the columns, "
                "or map them by 0-based position in csv_columns",
            )
    frame.columns = [str(c).strip() for c in frame.columns]
    return frame, sep, notes


def _text(frame: pd.DataFrame, column: str, sep: str) -> pd.Series[str]:
    s = frame[column].astype(str).str.strip()
    return s.str.replace(",", ".", regex=False) if sep == ";" else s  # decimal commas go with semicolons


def _numeric(frame: pd.DataFrame, columns: Names, sep: str) -> FloatArray:
    """The columns as an n×k float64 array; cells that are not numbers become NaN."""
    out = np.empty((len(frame), len(columns)))
    for i, c in enumerate(columns):
        out[:, i] = pd.to_numeric(_text(frame, c, sep), errors="coerce").to_numpy(np.float64, na_value=np.nan)
    return out


def _check_mapping(mapping: dict[str, Any]) -> dict[str, Names]:
    out: dict[str, Names] = {}
    for key, value in mapping.items():
        if key not in GROUPS:
            raise ConfigError(f"csv_columns: unknown key {key!r}; known keys: {', '.join(GROUPS)}")
        names = (value,) if isinstance(value, str | int) else tuple(value)
        if len(names) != _SIZES[key]:
            raise ConfigError(f"csv_columns[{key!r}] needs {_SIZES[key]} column(s), got {list(names)}")
        out[key] = tuple(str(n) for n in names)
    if sum(k in out for k in ORIENTATION_KEYS) > 1:
        raise ConfigError("csv_columns: give at most one of 'orientation', 'rotvec' and 'rpy'")
    return out


def _looked(*keys: str) -> str:
    return "; ".join(",".join(g) for key in keys for g in GROUPS[key])


def _pick(
    key: str, frame: pd.DataFrame, sep: str, mapping: dict[str, Names], used: set[str], path: Path
) -> _Pick:
    """Columns for one `csv_columns` key: as mapped, else the first complete unused group of `GROUPS`."""
    lookup: dict[str, str] = {}
    for c in frame.columns:
        lookup.setdefault(c.lower(), c)
    if key in mapping:
        found = [n if n in frame.columns else lookup.get(n.lower(), "") for n in mapping[key]]
        if not all(found):
            name = mapping[key][found.index("")]
            raise RecordingError(
                path,
                f"csv_columns[{key!r}] names column {name!r}, which is not in the file; "
                f"found columns: {', '.join(frame.columns)}",
            )
        return _Pick(tuple(found), (), "mapped")
    groups = [tuple(lookup.get(n, "") for n in names) for names in GROUPS[key]]
    complete = [g for g in groups if all(g) and not used.intersection(g)]
    empty = [g for g in complete if key != "time" and not np.any(np.nan_to_num(_numeric(frame, g, sep)) != 0)]
    live = [g for g in complete if g not in empty] or complete[:1]
    if not live:
        return _Pick((), (), f"looked for columns named {_looked(key)}")
    skipped = [",".join(g) for g in empty if g != live[0]]
    note = f"; skipped {' and '.join(skipped)} (all zero or empty)" if skipped else ""
    note += _EMPTY if live[0] in empty else ""
    others = tuple(",".join(g) for g in complete if g != live[0])
    return _Pick(live[0], others, f"detected by name ({','.join(live[0])}){note}")


def _time_unit(column: str, values: FloatArray, option: str | None) -> tuple[str, str]:
    if option is not None:
        if option not in _TIME_SCALE:
            raise ConfigError(f"time_unit must be one of {', '.join(_TIME_SCALE)}, got {option!r}")
        return option, "time_unit option"
    for unit in _TIME_SCALE:
        if column.lower().endswith("_" + unit):
            return unit, f"name suffix _{unit}"
    finite = np.abs(values[np.isfinite(values)])
    m = float(np.median(finite)) if len(finite) else 0.0
    unit = "ns" if m >= 1e17 else "us" if m >= 1e14 else "ms" if m >= 1e11 else "s"
    return unit, f"inferred from magnitude (median {m:.3g})"


def _time_ns(text: pd.Series[str], unit: str) -> tuple[Int64Array, BoolArray]:
    """Times [ns] and which rows hold a finite time; integers convert exactly, fractions via whole µs."""
    nums = pd.to_numeric(text, errors="coerce", dtype_backend="numpy_nullable")
    valid = ~nums.isna().to_numpy(dtype=bool)
    scale = _TIME_SCALE[unit]
    if pd.api.types.is_integer_dtype(nums.dtype):
        return nums.to_numpy(dtype=np.int64, na_value=0) * np.int64(scale), valid
    f = nums.to_numpy(dtype=np.float64, na_value=np.nan)
    valid &= np.isfinite(f)
    f = np.where(valid, f, 0.0)
    if unit == "ns":
        return np.round(f).astype(np.int64), valid
    return np.round(f * (scale // 1000)).astype(np.int64) * np.int64(1000), valid


def _orientation(kind: str | None, values: FloatArray) -> FloatArray:
    """Unit quaternions x, y, z, w (n×4) from quaternion, rotation vector or rpy columns; identity if none."""
    n = len(values)
    if kind is None:
        return np.tile(np.array([0.0, 0.0, 0.0, 1.0]), (n, 1))
    out = np.full((n, 4), np.nan)
    ok = np.all(np.isfinite(values), axis=1)
    if kind == "orientation":
        norm = np.linalg.norm(values, axis=1)
        ok &= norm > 0
        out[ok] = values[ok] / norm[ok, None]
    elif ok.any():
        from scipy.spatial.transform import Rotation

        rot = Rotation.from_rotvec(values[ok]) if kind == "rotvec" else Rotation.from_euler("xyz", values[ok])
        out[ok] = rot.as_quat()
    return out


def _stream(topic: str, role: Role, clock: _Clock, *arrays: FloatArray) -> StreamInfo:
    t, o = clock.t, clock.ordering
    bad = int(np.count_nonzero(~np.all(np.isfinite(np.column_stack(arrays)), axis=1)))
    return StreamInfo(
        topic=f"csv:{topic}", msgtype="csv/columns", count=clock.valid, role=role, rate_hz=rate_hz(t),
        start_ns=int(t[0]), end_ns=int(t[-1]), gaps=find_gaps(t), duplicates=o.duplicates,
        conflicts=o.conflicts, out_of_order=o.out_of_order, nonfinite=bad,
    )  # fmt: skip


def _missing(role: Role, pick: _Pick, frame: pd.DataFrame) -> RoleChoice:
    return RoleChoice(role, None, (), f"{pick.reason}; found columns: {', '.join(frame.columns)}")


def _clock(frame: pd.DataFrame, sep: str, tcol: str, options: OpenOptions, warnings: list[str]) -> _Clock:
    """Row times [ns] of the rows that have one, in time order with exact duplicate rows removed."""
    unit, how = _time_unit(tcol, _numeric(frame, (tcol,), sep)[:, 0], options.time_unit)
    t, valid = _time_ns(_text(frame, tcol, sep), unit)
    if not valid.all():
        bad = int((~valid).sum())
        warnings.append(f"dropped {bad} row(s) whose time ({tcol!r}) is empty or not a number")
    row_key = pd.util.hash_pandas_object(frame.loc[valid], index=False).to_numpy().view(np.int64)
    ordering = order_samples(t[valid], row_key)
    rows = np.flatnonzero(valid)[ordering.keep]
    if how.startswith("inferred") and unit == "s" and (rate_hz(t[rows]) or 1.0) < 1.0:
        warnings.append(f"times in {tcol!r} were read as s but lie over 1 s apart: set time_unit if not s")
    return _Clock(t[rows], rows, int(valid.sum()), ordering, f"; time from {tcol!r} [{unit}, {how}]")


def open_csv(path: Path, options: OpenOptions) -> Session:
    """Read a CSV trace into a `Session` (format 'csv', no frames); the module docstring gives the rules."""
    path = Path(path)
    if options.position_unit not in (None, "m", "mm"):
        raise ConfigError(f"position_unit must be 'm' or 'mm', got {options.position_unit!r}")
    frame, sep, warnings = _read_table(path, options)
    mapping = _check_mapping(options.csv_columns)
    used: set[str] = set()
    picks: dict[str, _Pick] = {}
    for key in [*mapping, *(k for k in GROUPS if k not in mapping)]:  # mapped columns are taken first
        if key not in mapping and key in ORIENTATION_KEYS and any(k in mapping for k in ORIENTATION_KEYS):
            continue
        picks[key] = _pick(key, frame, sep, mapping, used, path)
        used.update(picks[key].columns)
        if picks[key].reason.endswith(_EMPTY):
            warnings.append(f"columns {','.join(picks[key].columns)} ({key}) hold only zeros or empty cells")
    if len(frame) < 2:
        raise RecordingError(path, f"{len(frame)} data row(s) below the header; a trace needs at least 2")
    if not picks["time"].columns:
        raise RecordingError(
            path,
            f"no time column: looked for a column named {', '.join(TIME_NAMES)} (any case); found "
            f"columns: {', '.join(frame.columns)}; name it with csv_columns={{'time': ...}}",
        )
    tcol = picks["time"].columns[0]
    clock = _clock(frame[sorted(used)], sep, tcol, options, warnings)
    if clock.valid < 2:
        raise RecordingError(path, f"only {clock.valid} row(s) with a valid time in {tcol!r}; need 2 or more")
    rows = frame.iloc[clock.rows]
    session = Session(source=path, format="csv", time_base=options.time_base, warnings=warnings)
    choices = {"frames": RoleChoice("frames", None, (), "a CSV trace holds no ultrasound frames")}
    streams: list[StreamInfo] = []

    pos = picks["position"]
    okey = next((k for k in ORIENTATION_KEYS if k in picks and picks[k].columns), None)
    if pos.columns:
        position = _numeric(rows, pos.columns, sep) * (1e-3 if options.position_unit == "mm" else 1.0)
        ocols = picks[okey].columns if okey else ()
        orientation = _orientation(okey, _numeric(rows, ocols, sep))
        finite = position[np.all(np.isfinite(position), axis=1)]
        span = float(np.max(np.ptp(finite, axis=0))) if len(finite) else 0.0
        if options.position_unit is None and span > 5:
            msg = f"positions in {','.join(pos.columns)} span {span:.4g} and were read as m"
            logger.info("%s: %s; they look like mm", path, msg)
            warnings.append(f"{msg}; if they are mm, open with position_unit='mm'")
        topic = ",".join(pos.columns + ocols)
        session.pose = PoseTrack(clock.t, position, orientation, topic=f"csv:{topic}")
        reason = f"{pos.reason}; position in {options.position_unit or 'm (default)'}; "
        if okey:
            reason += f"orientation as {okey} {picks[okey].reason}"
        else:
            reason += f"no orientation columns (looked for {_looked(*ORIENTATION_KEYS)}): identity quaternion"
        others = [*pos.candidates]
        for k in (k for k in ORIENTATION_KEYS if k in picks):
            others += picks[k].candidates
            if k != okey and picks[k].columns:
                others.append(",".join(picks[k].columns))
        choices["pose"] = RoleChoice("pose", topic, tuple(others), reason + clock.note)
        streams.append(_stream(topic, "pose", clock, position, orientation))
    else:
        choices["pose"] = _missing("pose", pos, frame)

    force, torque = picks["force"], picks["torque"]
    if force.columns:
        f = _numeric(rows, force.columns, sep)
        tq = _numeric(rows, torque.columns, sep) if torque.columns else np.zeros_like(f)
        topic = ",".join(force.columns + torque.columns)
        session.wrench = WrenchTrack(clock.t, f, tq, topic=f"csv:{topic}")
        tnote = f"torque {torque.reason}" if torque.columns else f"no torque columns ({torque.reason}): zeros"
        reason = f"{force.reason}; {tnote}{clock.note}"
        choices["wrench"] = RoleChoice("wrench", topic, force.candidates + torque.candidates, reason)
        streams.append(_stream(topic, "wrench", clock, f, tq))
    else:
        choices["wrench"] = _missing("wrench", force, frame)

    prob = picks["probability"]
    if prob.columns:
        name = prob.columns[0]
        p = _numeric(rows, prob.columns, sep)
        outside = int(np.count_nonzero((p < 0) | (p > 1)))
        if outside:
            warnings.append(f"{outside} value(s) of {name!r} lie outside [0, 1]; kept as they are")
        session.probability = ScalarTrack(clock.t, p[:, 0], name="probability", topic=f"csv:{name}")
        choices["probability"] = RoleChoice("probability", name, prob.candidates, prob.reason + clock.note)
        streams.append(_stream(name, "probability", clock, p))
    else:
        choices["probability"] = _missing("probability", prob, frame)
    session.roles = tuple(choices[r] for r in ROLES)
    session.streams = tuple(streams)
    attach_sidecars(session, options)
    return session
