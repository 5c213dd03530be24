"""`replay`: a recording streamed at its acquisition rate through the pipeline run online.

As the paper did to mimic the clinic, frames are released at the times they were recorded (× `rate`;
`rate=0`: as fast as possible). Online means causal and incremental: each frame is scored once as it
arrives (every `stride`-th, as offline), and every `update_every_s` of session time the signals and the
localisers are run on what has arrived so far — nothing from the future. Measured: the latency of each
scored frame (its arrival to its probability), the compute time of each update, whether the pipeline keeps
up, and at the end the result on the whole stream against offline `analyze_session`.

Each update's levels come from the streaming localiser (`fusion.streaming`): a level is named only once the
probe has passed its end, a committed level keeps its name (its extent may refine), and a level not yet
reached is never named. The offline result (`final`) is what `analyze` reports on the whole stream. A
recording without frames but with a recorded probability stream (e.g. the authors' CSV) is streamed on its
pose samples' times.

The final online result uses the same frames, filters and models as offline, so it equals offline up to
float rounding of single-frame vs batched scoring (`FINAL_TOLERANCE`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from .analyze import AnalyzeOptions, analyze_session, locate_levels
from .config import Config
from .errors import ConfigError, SignalError
from .fusion.bundle import ModelBundle
from .fusion.streaming import CommittedLevel, StreamingConfig, StreamingLocaliser
from .io import OpenOptions, Session, open_session
from .levels.scheme import METHOD_NAMES, Method
from .models.scoring import FrameScores, IncrementalScorer
from .progress import CountProgress
from .results import MethodResult
from .signals.session import check_signals, session_signals

FloatArray = npt.NDArray[np.float64]
FINAL_TOLERANCE_MM = 1.0
"""Online and offline level centres may differ by at most this [mm] (one grid step) at the end."""


@dataclass(frozen=True)
class ReplayOptions(Config):
    """`rate`: playback speed (1 = acquisition rate, 0 = no waiting); updates every `update_every_s` of
    session time [s]."""

    rate: float = 1.0
    update_every_s: float = 0.25
    analyze: AnalyzeOptions = field(default_factory=lambda: AnalyzeOptions(reliance=False))
    streaming: StreamingConfig = field(default_factory=StreamingConfig)

    def __post_init__(self) -> None:
        if not self.rate >= 0:
            raise ConfigError(f"replay rate must be ≥ 0, not {self.rate!r}")
        if not self.update_every_s > 0:
            raise ConfigError(f"update interval must be positive, not {self.update_every_s!r} s")


@dataclass(frozen=True)
class ReplayUpdate:
    """The online estimate at session time `t_s` [s]: the probe's position along the scan [mm], the levels
    committed so far by the streaming localiser (`levels_mm`: their centres [mm]; `committed`: extent,
    confidence, when committed), the level expected next (`pending`), the method that streamed, and what
    computing the update took [s]."""

    t_s: float
    frames: int
    method: str | None
    levels_mm: dict[str, float]
    compute_s: float
    note: str = ""
    probe_mm: float | None = None
    committed: tuple[CommittedLevel, ...] = ()
    pending: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "t_s": self.t_s,
            "frames": self.frames,
            "probe_mm": self.probe_mm,
            "method": self.method,
            "levels_mm": self.levels_mm,
            "committed": [c.to_dict() for c in self.committed],
            "pending": self.pending,
            "compute_s": self.compute_s,
            "note": self.note,
        }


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

    @property
    def keeps_up(self) -> bool:
        """Whether the compute fits in the stream's time at acquisition rate (busy < duration)."""
        return self.busy_s < self.duration_s

    @property
    def agrees_with_offline(self) -> bool:
        d = self.max_centre_difference_mm
        return self.same_levels and (d is None or d <= FINAL_TOLERANCE_MM)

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


def _update(
    seen: Session,
    t_s: float,
    count: int,
    bundle: ModelBundle,
    stream: StreamingLocaliser,
    options: ReplayOptions,
    scores: FrameScores | None,
    clock: Callable[[], float],
    final: bool = False,
) -> ReplayUpdate:
    """One online update: signals of what has arrived, the streaming localiser on them."""
    start = clock()
    try:
        signals = session_signals(
            seen,
            bundle.frame_model,
            bundle.settings,
            scores=scores,
            force_convention=options.analyze.force_convention,
        )
        out = stream.update(t_s, seen, signals, final=final)
        method = METHOD_NAMES[out.method] if out.method else None
        note, probe = out.note, out.probe_mm
    except SignalError as exc:
        method, note, probe = None, str(exc), None
    committed = stream.committed
    return ReplayUpdate(
        t_s,
        count,
        method,
        {c.level: c.centre_mm for c in committed},
        clock() - start,
        note,
        probe,
        committed,
        stream.rule.pending,
    )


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
    stream = StreamingLocaliser(bundle, options.streaming, options.analyze.levels)
    scorer = None
    if has_frames and bundle.frame_model is not None:
        scorer = IncrementalScorer(bundle.frame_model, options.analyze.scoring)
    frames = session.frames if scorer is not None else None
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
        start = clock()
        if (
            scorer is not None
            and frames is not None
            and scorer.offer(frames[index], index, last=index == n - 1) is not None
        ):
            done = clock()
            latencies.append((done - arrival) * 1e3)
            busy += done - start
        if t_s >= next_update_s or index == n - 1:
            next_update_s += options.update_every_s
            seen = session.until(t_ns)
            scores = None
            if scorer is not None:
                assert seen.frames is not None
                scores = scorer.scores(seen.frames.t_ns)
            update = _update(
                seen, t_s, index + 1, bundle, stream, options, scores, clock, final=index == n - 1
            )
            busy += update.compute_s
            updates.append(update)
        if progress:
            progress(index + 1, n)
    start = clock()
    final_scores = scorer.finish(frames) if scorer is not None and frames is not None else None
    signals = session_signals(
        session,
        bundle.frame_model,
        bundle.settings,
        scores=final_scores,
        force_convention=options.analyze.force_convention,
    )
    check = options.analyze.signal_check  # the whole stream is checked as `analyze` checks it
    quality = check_signals(signals, check) if check.enabled else None
    final = locate_levels(session, signals, bundle, session_id, reliance=False, quality=quality)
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
    )
