"""`replay`: a recording streamed at its acquisition rate through the pipeline run online.

As the paper did to mimic the clinic, frames are released at the times they were recorded (× `rate`;
`rate=0`: as fast as possible). Online means causal and incremental (`OnlinePipeline`): each frame is
scored once as it arrives (every `stride`-th, as offline), prepared as `analyze` prepares frames (cropped
to the image region, `models.frame_region`, which online is decided from the frames of the first
`region_after_s` of the stream; the frames before wait for it), and every `update_every_s` of session time
the signals and the streaming localiser are run on what has arrived so far — nothing from the future.
Measured: the latency of each scored frame (its arrival to its probability), the compute time of each
update, whether the pipeline keeps up, and at the end the result on the whole stream against offline
`analyze_session`.

Each update's levels come from the streaming localiser (`fusion.streaming`): a level is named only once the
probe has passed its end, a committed level keeps its name (its extent may refine), and a level not yet
reached is never named. It streams the method `analyze` acts on, fused as the bundle's design says. The
offline result (`final`) is what `analyze` reports on the whole stream; the last update's decoded runs are
compared with the levels of the method `analyze` acts on (`stream_agrees_with_offline`). A recording
without frames but with a recorded probability stream (e.g. the authors' CSV) is streamed on its pose
samples' times.

The final online result uses the same frames, filters and models as offline, so it equals offline up to
float rounding of single-frame vs batched scoring (`FINAL_TOLERANCE_MM`); where the image region of the
whole stream differs from the one decided online, the final result scores the frames again with it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from .analyze import AnalyzeOptions, analyze_session, locate_levels
from .arrays import FloatArray
from .config import Config
from .errors import ConfigError, SignalError
from .fusion.bundle import ModelBundle
from .fusion.streaming import CommittedLevel, Run, StreamingConfig, StreamingLocaliser
from .io import OpenOptions, Session, open_session
from .io.session import Frame
from .levels.scheme import METHOD_NAMES, Method
from .models.frame_region import FrameRegion, session_frame_region
from .models.scoring import FrameScores, IncrementalScorer
from .progress import CountProgress
from .results import MethodResult, by_trust
from .signals.session import check_signals, session_signals, signals_agreement

FINAL_TOLERANCE_MM = 1.0
"""Online and offline level centres may differ by at most this [mm] (one grid step) at the end."""


@dataclass(frozen=True)
class ReplayOptions(Config):
    """`rate`: playback speed (1 = acquisition rate, 0 = no waiting); updates every `update_every_s` of
    session time [s]; the image region of the frames decided from the first `region_after_s` [s]."""

    rate: float = 1.0
    update_every_s: float = 0.25
    analyze: AnalyzeOptions = field(default_factory=lambda: AnalyzeOptions(reliance=False))
    streaming: StreamingConfig = field(default_factory=StreamingConfig)
    region_after_s: float = 3.0

    def __post_init__(self) -> None:
        if not self.rate >= 0:
            raise ConfigError(f"replay rate must be ≥ 0, not {self.rate!r}")
        if not self.update_every_s > 0:
            raise ConfigError(f"update interval must be positive, not {self.update_every_s!r} s")
        if not self.region_after_s >= 0:
            raise ConfigError(f"region_after_s must be ≥ 0 s, not {self.region_after_s!r}")


@dataclass(frozen=True)
class ReplayUpdate:
    """The online estimate at session time `t_s` [s]: the probe's position along the scan [mm], the levels
    committed so far by the streaming localiser (`levels_mm`: their centres [mm]; `committed`: extent,
    confidence, when committed), the level expected next (`pending`), the method that streamed, this
    update's decoded runs, and what computing the update took [s]."""

    t_s: float
    frames: int
    method: str | None
    levels_mm: dict[str, float]
    compute_s: float
    note: str = ""
    probe_mm: float | None = None
    committed: tuple[CommittedLevel, ...] = ()
    pending: str | None = None
    runs: tuple[Run, ...] = ()
    fallback: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "t_s": self.t_s,
            "frames": self.frames,
            "probe_mm": self.probe_mm,
            "method": self.method,
            "fallback": self.fallback,
            "levels_mm": self.levels_mm,
            "committed": [c.to_dict() for c in self.committed],
            "pending": self.pending,
            "runs": [r.to_dict() for r in self.runs],
            "compute_s": self.compute_s,
            "note": self.note,
        }


def same_preparation(a: FrameRegion | None, b: FrameRegion | None) -> bool:
    """Whether two image regions prepare frames alike (crop, fan, overlay, output size)."""
    if a is None or b is None:
        return a is b
    overlays = (a.overlay is None and b.overlay is None) or (
        a.overlay is not None and b.overlay is not None and np.array_equal(a.overlay, b.overlay)
    )
    keys = ("frame_shape", "rows", "cols", "shape", "applied", "sector_edges", "output_shape")
    return overlays and all(getattr(a, k) == getattr(b, k) for k in keys)


class OnlinePipeline:
    """The pipeline run online over one growing session (module docstring): `offer` each frame as it
    arrives, `update` with the session as known then."""

    def __init__(
        self, bundle: ModelBundle, options: ReplayOptions, clock: Callable[[], float] = time.perf_counter
    ) -> None:
        self.bundle = bundle
        self.options = options
        self.clock = clock
        analyze = options.analyze
        self.stream = StreamingLocaliser(bundle, options.streaming, analyze.levels, analyze.signal_check)
        self.scorer = None
        if bundle.frame_model is not None:
            self.scorer = IncrementalScorer(bundle.frame_model, analyze.scoring)
        self.region: FrameRegion | None = None
        self.region_decided = False
        self._waiting: list[tuple[Frame, int, bool, float]] = []
        self._first_ns: int | None = None

    def offer(
        self, frame: Frame, index: int, arrival: float, known: Callable[[], Session], *, last: bool = False
    ) -> list[float]:
        """Frame `index` of the stream, arrived at `arrival` (clock [s]): scored when the stride asks for
        it, once the image region is decided (here, from `known()`, the session as known now, when the
        frames span `region_after_s` or at the `last` frame). The latencies [ms] of the frames scored now
        (arrival to probability)."""
        if self.scorer is None:
            return []
        if self._first_ns is None:
            self._first_ns = frame.t_ns
        self._waiting.append((frame, index, last, arrival))
        waited_s = (frame.t_ns - self._first_ns) / 1e9
        if not self.region_decided and waited_s < self.options.region_after_s and not last:
            return []
        return self.flush(known)

    def flush(self, known: Callable[[], Session]) -> list[float]:
        """Score the frames waiting for the image region (deciding it from `known()` now if it is not yet);
        their latencies [ms]."""
        if self.scorer is None or not self._waiting:
            return []
        if not self.region_decided:
            self.region = session_frame_region(known())
            self.region_decided = True
        out: list[float] = []
        waiting, self._waiting = self._waiting, []
        for f, i, is_last, came in waiting:
            image = self.region.prepare(f.image) if self.region is not None else f.image
            if self.scorer.offer(Frame(f.t_ns, image), i, last=is_last) is not None:
                out.append((self.clock() - came) * 1e3)
        return out

    def scores(self, seen: Session) -> FrameScores | None:
        """The frames scored so far over the frames of `seen` (None without a frame CNN or frames)."""
        if self.scorer is None or seen.frames is None or len(seen.frames) == 0:
            return None
        return self.scorer.scores(seen.frames.t_ns)

    def update(self, seen: Session, t_s: float, count: int, *, final: bool = False) -> ReplayUpdate:
        """One online update at `t_s` [s] from `seen` (`count` frames or samples so far): the signals of
        what has arrived, the streaming localiser on them. A recording whose signals cannot be made yet
        gives an update with the reason as its note."""
        start = self.clock()
        stream = self.stream
        try:
            signals = session_signals(
                seen,
                self.bundle.frame_model,
                self.bundle.settings,
                scores=self.scores(seen),
                force_convention=self.options.analyze.force_convention,
            )
            out = stream.update(t_s, seen, signals, final=final)
            method = METHOD_NAMES[out.method] if out.method else None
            note, probe, runs, fallback = out.note, out.probe_mm, out.runs, out.fallback
        except SignalError as exc:
            method, note, probe, runs, fallback = None, str(exc), None, (), None
        committed = stream.committed
        return ReplayUpdate(
            t_s,
            count,
            method,
            {c.level: c.centre_mm for c in committed},
            self.clock() - start,
            note,
            probe,
            committed,
            stream.rule.pending,
            runs,
            METHOD_NAMES[fallback] if fallback else None,
        )


@dataclass(frozen=True)
class ReplayResult:
    source: Path
    duration_s: float
    rate: float
    frame_latency_ms: FloatArray
    updates: tuple[ReplayUpdate, ...]
    busy_s: float
    """Compute time of all scoring and updates [s]."""
    wall_s: float
    final: dict[Method, MethodResult]
    offline: dict[Method, MethodResult]
    max_centre_difference_mm: float | None
    same_levels: bool
    region_rescored: bool = False
    """The image region of the whole stream differs from the one decided online: the final result scored
    the frames again with it."""
    region: dict[str, Any] | None = None
    """The image region decided online (`FrameRegion.to_dict`); None without frames scored."""

    @property
    def keeps_up(self) -> bool:
        """Whether the compute fits in the stream's time at acquisition rate (busy < duration)."""
        return self.busy_s < self.duration_s

    @property
    def agrees_with_offline(self) -> bool:
        d = self.max_centre_difference_mm
        return self.same_levels and (d is None or d <= FINAL_TOLERANCE_MM)

    @property
    def offline_method(self) -> MethodResult | None:
        """The method whose levels `analyze` acts on (fusion when it ran, else force, else US)."""
        trusted = by_trust(self.offline)
        return trusted[0] if trusted else None

    def stream_difference(self) -> tuple[bool, float | None]:
        """Whether the last update decoded the levels of `offline_method` (the same names, abstained
        ones included), and the largest centre difference [mm]."""
        offline = self.offline_method
        runs = self.updates[-1].runs if self.updates else ()
        a = {lv.level: lv.centre_mm for lv in offline.levels} if offline is not None else {}
        b = {r.level: (r.start_mm + r.end_mm) / 2.0 for r in runs}
        worst = max((abs(a[k] - b[k]) for k in a.keys() & b.keys()), default=None)
        return a.keys() == b.keys(), worst

    @property
    def stream_agrees_with_offline(self) -> bool:
        same, worst = self.stream_difference()
        return same and (worst is None or worst <= FINAL_TOLERANCE_MM)

    def latency_summary(self) -> dict[str, float | None]:
        lat = self.frame_latency_ms
        if lat.size == 0:
            return {"p50_ms": None, "p95_ms": None, "max_ms": None}
        return {
            "p50_ms": float(np.percentile(lat, 50)),
            "p95_ms": float(np.percentile(lat, 95)),
            "max_ms": float(lat.max()),
        }

    def update_summary(self) -> dict[str, float | None]:
        """Compute time per update [ms]: median and maximum."""
        times = [u.compute_s * 1e3 for u in self.updates]
        if not times:
            return {"p50_ms": None, "max_ms": None}
        return {"p50_ms": float(np.median(times)), "max_ms": float(max(times))}

    def to_dict(self) -> dict[str, Any]:
        same, worst = self.stream_difference()
        offline = self.offline_method
        return {
            "source": str(self.source),
            "duration_s": self.duration_s,
            "rate": self.rate,
            "scored_frames": int(self.frame_latency_ms.size),
            "latency": self.latency_summary(),
            "busy_s": self.busy_s,
            "wall_s": self.wall_s,
            "keeps_up": self.keeps_up,
            "updates": [u.to_dict() for u in self.updates],
            "update_compute_ms": self.update_summary(),
            "final_levels": {v: [lv.to_dict() for lv in m.levels] for v, m in self.final.items()},
            "max_centre_difference_mm": self.max_centre_difference_mm,
            "same_levels": self.same_levels,
            "agrees_with_offline": self.agrees_with_offline,
            "offline_method": offline.variant if offline is not None else None,
            "stream_same_levels": same,
            "stream_max_centre_difference_mm": worst,
            "stream_agrees_with_offline": self.stream_agrees_with_offline,
            "region_rescored": self.region_rescored,
            "region": self.region,
            "tolerance_mm": FINAL_TOLERANCE_MM,
        }


def compare(
    online: dict[Method, MethodResult], offline: dict[Method, MethodResult]
) -> tuple[bool, float | None]:
    """Whether both found the same levels per method, and the largest centre difference [mm]."""
    same, worst = True, None
    for variant, off in offline.items():
        on = online.get(variant)
        a = {lv.level: lv.centre_mm for lv in off.levels}
        b = {lv.level: lv.centre_mm for lv in on.levels} if on is not None else {}
        same &= a.keys() == b.keys()
        for level in a.keys() & b.keys():
            d = abs(a[level] - b[level])
            worst = d if worst is None else max(worst, d)
    return same, worst


def replay_session(
    path: str | Path,
    bundle: ModelBundle,
    options: ReplayOptions | None = None,
    *,
    open_options: OpenOptions | None = None,
    clock: Callable[[], float] = time.perf_counter,
    sleep: Callable[[float], None] = time.sleep,
    progress: CountProgress | None = None,
) -> ReplayResult:
    """Stream `path` through the online pipeline (see the module docstring); compare with offline."""
    options = options or ReplayOptions()
    path = Path(path)
    session = open_session(path, open_options)
    has_frames = session.frames is not None and len(session.frames) > 0
    if not (has_frames and bundle.frame_model is not None) and not (
        session.probability is not None and session.pose is not None and len(session.pose.t_ns) > 1
    ):
        raise ConfigError(
            f"{path}: replay needs ultrasound frames and a frame CNN in the model bundle, or a recorded "
            "probability stream with the probe pose"
        )
    session_id = str(session.metadata.get("session_id") or path.stem)
    pipeline = OnlinePipeline(bundle, options, clock)
    frames = session.frames if has_frames and pipeline.scorer is not None else None
    clock_t_ns = frames.t_ns if frames is not None else session.pose.t_ns  # type: ignore[union-attr]
    t0 = int(clock_t_ns[0])
    latencies: list[float] = []
    updates: list[ReplayUpdate] = []
    busy = 0.0
    wall_start = clock()
    next_update_s = options.update_every_s
    n = len(clock_t_ns)
    for index in range(n):
        t_ns = int(clock_t_ns[index])
        t_s = (t_ns - t0) / 1e9
        if options.rate > 0:
            due = wall_start + t_s / options.rate
            wait = due - clock()
            if wait > 0:
                sleep(wait)
            arrival = max(due, wall_start)
        else:
            arrival = clock()
        if frames is not None:
            start = clock()
            last = index == n - 1
            latencies += pipeline.offer(
                frames[index], index, arrival, partial(session.until, t_ns), last=last
            )
            busy += clock() - start
        if t_s >= next_update_s or index == n - 1:
            next_update_s += options.update_every_s
            update = pipeline.update(session.until(t_ns), t_s, index + 1, final=index == n - 1)
            busy += update.compute_s
            updates.append(update)
        if progress:
            progress(index + 1, n)
    start = clock()
    final_scores = None
    region_rescored = False
    if pipeline.scorer is not None and frames is not None:
        region_rescored = not same_preparation(pipeline.region, session_frame_region(session))
        final_scores = None if region_rescored else pipeline.scorer.finish(frames)
    signals = session_signals(
        session,
        bundle.frame_model,
        bundle.settings,
        scores=final_scores,
        scoring=options.analyze.scoring,
        force_convention=options.analyze.force_convention,
    )
    check = options.analyze.signal_check  # the whole stream is checked as `analyze` checks it
    quality = check_signals(signals, check) if check.enabled else None
    agreement = signals_agreement(signals, check) if check.enabled else None
    final = locate_levels(
        session,
        signals,
        bundle,
        session_id,
        reliance=False,
        config=options.analyze.levels,
        quality=quality,
        agreement=agreement,
    )
    busy += clock() - start
    wall = clock() - wall_start
    offline = analyze_session(path, bundle, options.analyze, open_options=open_options).methods
    same, worst = compare(final, offline)
    return ReplayResult(
        source=path,
        duration_s=(int(clock_t_ns[-1]) - t0) / 1e9,
        rate=options.rate,
        frame_latency_ms=np.asarray(latencies, dtype=np.float64),
        updates=tuple(updates),
        busy_s=busy,
        wall_s=wall,
        final=final,
        offline=offline,
        max_centre_difference_mm=worst,
        same_levels=same,
        region_rescored=region_rescored,
        region=pipeline.region.to_dict() if pipeline.region is not None else None,
    )
