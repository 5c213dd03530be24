"""The `Session`: one recording, whatever its format, as plain arrays and a lazy frame stream.

Conventions: timestamps are int64 nanoseconds; positions in metres, forces in newtons, torques in newton
metres (ROS REP 103). Pose and wrench tracks are sorted by time with exact duplicates removed; what was
removed is counted in the stream's `StreamInfo`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, NamedTuple, TypeVar, overload

import numpy as np
import numpy.typing as npt

from spinefuse.errors import InputError

from ..arrays import BoolArray, FloatArray, Int64Array

TimeBase = Literal["log", "header"]
Role = Literal["pose", "wrench", "frames", "probability"]
ROLES: tuple[Role, ...] = ("pose", "wrench", "frames", "probability")


class Frame(NamedTuple):
    """One ultrasound frame: time [ns] and the image (H×W uint8/uint16, or H×W×3 RGB)."""

    t_ns: int
    image: npt.NDArray[Any]


class Gap(NamedTuple):
    """A hole in a stream: it starts at `start_ns` (the last sample before it) and lasts `duration_ns`."""

    start_ns: int
    duration_ns: int


@dataclass(frozen=True)
class PoseTrack:
    """Probe pose in the robot base frame: position [m] (n×3) and orientation quaternion x, y, z, w (n×4)."""

    t_ns: Int64Array
    position_m: FloatArray
    orientation_xyzw: FloatArray
    topic: str = ""
    frame_id: str = ""
    child_frame_id: str = ""

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def path_length_m(self) -> float:
        """Length of the travelled path [m], ignoring non-finite samples."""
        p = self.position_m[np.all(np.isfinite(self.position_m), axis=1)]
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


@dataclass(frozen=True)
class WrenchTrack:
    """Force [N] (n×3) and torque [N·m] (n×3) as the sensor reports them, in `frame_id`."""

    t_ns: Int64Array
    force_n: FloatArray
    torque_nm: FloatArray
    topic: str = ""
    frame_id: str = ""

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def finite(self) -> BoolArray:
        """True where all six components are finite."""
        finite: BoolArray = np.all(np.isfinite(self.force_n), axis=1) & np.all(
            np.isfinite(self.torque_nm), axis=1
        )
        return finite


@dataclass(frozen=True)
class ScalarTrack:
    """A scalar per time stamp, e.g. a precomputed per-frame vertebra probability in [0, 1]."""

    t_ns: Int64Array
    values: FloatArray
    name: str
    topic: str = ""

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


class FrameSource:
    """Backend of a `FrameStream`: knows how many frames there are and how to fetch them.

    Readers subclass this. `read(i)` fetches one frame; `iter_range(start, stop)` streams frames in order and
    may be much faster than repeated `read` (one pass over the file).
    """

    def __init__(self, t_ns: Int64Array) -> None:
        self.t_ns = t_ns

    def read(self, index: int) -> npt.NDArray[Any]:
        raise NotImplementedError

    def iter_range(self, start: int, stop: int) -> Iterator[npt.NDArray[Any]]:
        for i in range(start, stop):
            yield self.read(i)

    def iter_indices(self, indices: Sequence[int]) -> Iterator[npt.NDArray[Any]]:
        """The frames at increasing `indices`, each decoded once. This default makes one pass over their
        span with `iter_range` (skipped frames are fetched too); random-access sources fetch only these."""
        if len(indices) == 0:
            return
        wanted = iter(indices)
        target: int | None = next(wanted)
        for i, image in enumerate(self.iter_range(indices[0], indices[-1] + 1), start=indices[0]):
            if i == target:
                yield image
                target = next(wanted, None)
                if target is None:
                    return


class CallableFrameSource(FrameSource):
    """A frame source over a function `index -> image`, for readers whose files allow random access."""

    def __init__(self, t_ns: Int64Array, fetch: Callable[[int], npt.NDArray[Any]]) -> None:
        super().__init__(t_ns)
        self._fetch = fetch

    def read(self, index: int) -> npt.NDArray[Any]:
        return self._fetch(index)

    def iter_indices(self, indices: Sequence[int]) -> Iterator[npt.NDArray[Any]]:
        for i in indices:
            yield self._fetch(i)


class FrameStream(Sequence[Frame]):
    """Lazy, indexable ultrasound frames. Nothing is decoded until asked for; iteration streams.

    `frames[i]` returns one `Frame`; `frames[a:b]` a lazy view; `for f in frames` and `iter_batches(n)` stream
    without holding more than one batch.
    """

    def __init__(
        self,
        source: FrameSource,
        *,
        topic: str = "",
        encoding: str = "",
        shape: tuple[int, ...] | None = None,
        start: int = 0,
        stop: int | None = None,
        pixel_spacing_mm: tuple[float, float] | None = None,
    ) -> None:
        self._source = source
        self.topic = topic
        self.encoding = encoding
        self.shape = shape
        self.pixel_spacing_mm = pixel_spacing_mm
        """(row, column) pixel spacing [mm/px] the recording gives for its frames (PLUS ``ElementSpacing``);
        None where it gives none. Taken as the recording says it; `models.frame_region` checks it."""
        self._start = start
        self._stop = len(source.t_ns) if stop is None else stop

    @property
    def t_ns(self) -> Int64Array:
        return self._source.t_ns[self._start : self._stop]

    def __len__(self) -> int:
        return max(0, self._stop - self._start)

    @overload
    def __getitem__(self, index: int) -> Frame: ...

    @overload
    def __getitem__(self, index: slice) -> FrameStream: ...

    def __getitem__(self, index: int | slice) -> Frame | FrameStream:
        if isinstance(index, slice):
            start, stop, step = index.indices(len(self))
            if step != 1:
                raise InputError("frame streams support contiguous slices only (step 1)")
            return FrameStream(
                self._source,
                topic=self.topic,
                encoding=self.encoding,
                shape=self.shape,
                start=self._start + start,
                stop=self._start + max(start, stop),
                pixel_spacing_mm=self.pixel_spacing_mm,
            )
        n = len(self)
        i = index + n if index < 0 else index
        if not 0 <= i < n:
            raise IndexError(f"frame index {index} out of range for {n} frames")
        j = self._start + i
        return Frame(int(self._source.t_ns[j]), self._source.read(j))

    def __iter__(self) -> Iterator[Frame]:
        times = self._source.t_ns
        for j, image in enumerate(self._source.iter_range(self._start, self._stop), start=self._start):
            yield Frame(int(times[j]), image)

    def iter_indices(self, indices: Sequence[int]) -> Iterator[Frame]:
        """The frames at increasing `indices` of this stream (e.g. every k-th), streaming, each decoded once
        and none of the others decoded where the source allows random access (MCAP, callables)."""
        n = len(self)
        if len(indices) and not (indices[0] >= 0 and indices[-1] < n):
            raise IndexError(f"frame indices {indices[0]}..{indices[-1]} out of range for {n} frames")
        times = self._source.t_ns
        absolute = [self._start + int(i) for i in indices]
        for j, image in zip(absolute, self._source.iter_indices(absolute), strict=False):
            yield Frame(int(times[j]), image)

    def iter_batches(self, batch_size: int) -> Iterator[list[Frame]]:
        """Yield lists of at most `batch_size` consecutive frames."""
        batch: list[Frame] = []
        for frame in self:
            batch.append(frame)
            if len(batch) == batch_size:
                yield batch
                batch = []
        if batch:
            yield batch


@dataclass(frozen=True)
class StreamInfo:
    """What a reader found on one topic (or CSV column group), whether or not a role uses it."""

    topic: str
    msgtype: str
    count: int
    role: Role | None = None
    declared_count: int | None = None
    encoding: str = ""
    rate_hz: float | None = None
    start_ns: int | None = None
    end_ns: int | None = None
    gaps: tuple[Gap, ...] = ()
    duplicates: int = 0
    conflicts: int = 0
    out_of_order: int = 0
    nonfinite: int = 0
    frame_shape: tuple[int, ...] | None = None
    error: str | None = None
    roles: tuple[Role, ...] = ()
    """Every role the topic fills (`role` is the first; one message type can carry a pose and a wrench)."""
    fields: dict[str, str] = field(default_factory=dict)
    """Per role the topic can fill, the field read (found by structure) and the type found there."""

    def to_dict(self) -> dict[str, Any]:
        out = {k: v for k, v in self.__dict__.items()}
        out["roles"] = list(self.roles)
        out["gaps"] = [{"start_ns": g.start_ns, "duration_s": g.duration_ns / 1e9} for g in self.gaps]
        out["frame_shape"] = list(self.frame_shape) if self.frame_shape else None
        return out


@dataclass(frozen=True)
class RoleChoice:
    """Which stream fills a role, the other candidates, and why."""

    role: Role
    topic: str | None
    candidates: tuple[str, ...]
    reason: str
    field: str | None = None
    """The field of the chosen topic's messages that is read, with the type found there."""
    passed_over: tuple[str, ...] = ()
    """Other fields of the same messages that could fill the role, each with the rule that passed it over."""
    field_rule: str | None = None
    """The rule that chose `field` over the runner-up: 'name hint', 'depth', 'definition order' (weak: the
    message gave no other clue) or 'requested'; None when the messages have only one candidate."""


@dataclass(frozen=True)
class LevelSegment:
    """A labelled vertebral level: its extent along the scan [mm] and/or in time [ns]."""

    level: str
    start_mm: float | None = None
    end_mm: float | None = None
    start_ns: int | None = None
    end_ns: int | None = None


@dataclass(frozen=True)
class FacetPlane:
    """A labelled facet plane of a paramedian sweep: side ('left'/'right') at a position [mm] or time [ns]."""

    level: str
    side: str
    position_mm: float | None = None
    t_ns: int | None = None


@dataclass(frozen=True)
class Labels:
    """Vertebral level segments and facet planes (data_schema/labels.schema.json)."""

    levels: tuple[LevelSegment, ...] = ()
    facets: tuple[FacetPlane, ...] = ()
    source: str = ""

    @classmethod
    def from_dict(cls, doc: dict[str, Any], source: str = "") -> Labels:
        levels = tuple(
            LevelSegment(
                level=str(s["level"]),
                start_mm=s.get("start_mm"),
                end_mm=s.get("end_mm"),
                start_ns=s.get("start_ns"),
                end_ns=s.get("end_ns"),
            )
            for s in doc.get("levels", [])
        )
        facets = tuple(
            FacetPlane(
                level=str(f["level"]),
                side=str(f["side"]),
                position_mm=f.get("position_mm"),
                t_ns=f.get("t_ns"),
            )
            for f in doc.get("facets", [])
        )
        return cls(levels=levels, facets=facets, source=source)

    def to_dict(self) -> dict[str, Any]:
        def strip(d: dict[str, Any]) -> dict[str, Any]:
            return {k: v for k, v in d.items() if v is not None}

        return {
            "levels": [strip(dict(s.__dict__)) for s in self.levels],
            "facets": [strip(dict(f.__dict__)) for f in self.facets],
        }


_Track = TypeVar("_Track", PoseTrack, WrenchTrack, ScalarTrack)


def _count_until(times: Int64Array, t_ns: int) -> int:
    """How many of the sorted `times` [ns] are at or before `t_ns` [ns]."""
    return int(np.searchsorted(times, t_ns, side="right"))


def _until(track: _Track, t_ns: int, *per_sample: str) -> _Track:
    """`track` cut to its samples stamped at or before `t_ns` [ns]: `t_ns` and the `per_sample` arrays."""
    k = _count_until(track.t_ns, t_ns)
    return replace(track, **{name: getattr(track, name)[:k] for name in ("t_ns", *per_sample)})


@dataclass
class Session:
    """One recording: metadata, pose, wrench, lazy frames, optional probability stream and labels."""

    source: Path
    format: str
    time_base: TimeBase
    metadata: dict[str, Any] = field(default_factory=dict)
    pose: PoseTrack | None = None
    wrench: WrenchTrack | None = None
    frames: FrameStream | None = None
    probability: ScalarTrack | None = None
    labels: Labels | None = None
    streams: tuple[StreamInfo, ...] = ()
    roles: tuple[RoleChoice, ...] = ()
    warnings: list[str] = field(default_factory=list)

    @property
    def start_ns(self) -> int | None:
        starts = [s.start_ns for s in self.streams if s.start_ns is not None and s.role is not None]
        return min(starts) if starts else None

    @property
    def end_ns(self) -> int | None:
        ends = [s.end_ns for s in self.streams if s.end_ns is not None and s.role is not None]
        return max(ends) if ends else None

    @property
    def duration_s(self) -> float:
        start, end = self.start_ns, self.end_ns
        return 0.0 if start is None or end is None else (end - start) / 1e9

    def until(self, t_ns: int) -> Session:
        """The session as it was known at time `t_ns` [ns]: every sample and frame stamped at or before it
        (what an online system has seen). Metadata, labels and stream descriptions are kept."""
        pose = None if self.pose is None else _until(self.pose, t_ns, "position_m", "orientation_xyzw")
        wrench = None if self.wrench is None else _until(self.wrench, t_ns, "force_n", "torque_nm")
        probability = None if self.probability is None else _until(self.probability, t_ns, "values")
        frames = self.frames[: _count_until(self.frames.t_ns, t_ns)] if self.frames is not None else None
        return replace(self, pose=pose, wrench=wrench, probability=probability, frames=frames)

    def stream(self, role: Role) -> StreamInfo | None:
        """The `StreamInfo` that fills `role`, if any."""
        return next((s for s in self.streams if s.role == role or role in s.roles), None)

    def summary(self) -> dict[str, Any]:
        """A JSON-ready description (what `spinefuse inspect --json` prints)."""
        return {
            "source": str(self.source),
            "format": self.format,
            "time_base": self.time_base,
            "duration_s": self.duration_s,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "metadata": self.metadata,
            "labels": self.labels.to_dict() if self.labels else None,
            "roles": [
                r.__dict__ | {"candidates": list(r.candidates), "passed_over": list(r.passed_over)}
                for r in sorted(self.roles, key=lambda r: ROLES.index(r.role))
            ],
            "streams": [s.to_dict() for s in self.streams],
            "frames": None
            if self.frames is None
            else {
                "count": len(self.frames),
                "shape": list(self.frames.shape or ()),
                "encoding": self.frames.encoding,
            },
            "warnings": list(self.warnings),
        }
