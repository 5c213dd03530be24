"""Levels found while the robot scans: the scan's samples and frames go to the online pipeline as they are
recorded, and the scan ends once the target level is committed.

`LiveSession` keeps what the recorder has written so far as a `Session` (poses and wrenches with their own
stamps, the header time base; frames in memory). `TargetWatcher` is the `LineWatcher` of
`robot.capture.scan_line`: it offers each frame to `replay.OnlinePipeline` as it arrives (scored once,
prepared as `analyze` prepares frames) and every `update_every_s` of capture time runs the streaming
localiser (`fusion.streaming`: a level is committed only once the probe has passed its end, never
renamed) on the session so far. The scan ends as soon as

* the target is committed (`outcome` 'found'), or
* the first committed level lies past the target (a scan that began beyond it: 'before the start');

a scan that reaches its planned end first gets one last update on the whole scan (as offline). If the target
is still not committed (a level before it could not be committed during the scan, e.g. its confidence stayed
below the streaming threshold), that update's decode is `analyze`'s: the target's run there (named as the
streaming rule names levels), found by `analyze`'s rule (confidence at least its abstain threshold) and lying
after the last committed level, is the level ('found after the scan'); otherwise the scan ends 'not reached'.
Positions are along the scan [mm] from the first recorded pose (the label coordinate); times [s] from the
recording's start.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray, Int64Array
from ..errors import ConfigError
from ..fusion.bundle import ModelBundle
from ..fusion.streaming import CommittedLevel, runs_after
from ..io.session import CallableFrameSource, Frame, FrameStream, PoseTrack, Session, WrenchTrack
from ..levels.scheme import LEVELS
from ..replay import OnlinePipeline, ReplayOptions, ReplayUpdate
from ..signals.grid import fit_spine_axis, position_along_mm
from .backend import CapturedFrame, Samples

Outcome = Literal["scanning", "found", "found after the scan", "before the start", "not reached"]


class LiveSession:
    """The recorded part of a capture so far, as a `Session` (module docstring)."""

    def __init__(self, source: Path, metadata: dict[str, Any]) -> None:
        self.source = source
        self.metadata = metadata
        self._pose: list[tuple[Int64Array, FloatArray, FloatArray]] = []
        self._wrench: list[tuple[Int64Array, FloatArray, FloatArray]] = []
        self.frame_t_ns: list[int] = []
        self.images: list[npt.NDArray[Any]] = []
        self.first_ns: int | None = None
        self.last_ns: int | None = None

    def __call__(self, samples: Samples, frames: Sequence[CapturedFrame]) -> None:
        """Keep what the driver delivered (the same samples the recorder writes)."""
        if samples.poses:
            p = samples.poses
            t = np.array([s.t_ns for s in p], dtype=np.int64)
            self._pose.append(
                (t, np.array([s.position_m for s in p]), np.array([s.orientation_xyzw for s in p]))
            )
            self._seen(int(t[0]), int(t[-1]))
        if samples.wrenches:
            w = samples.wrenches
            t = np.array([s.t_ns for s in w], dtype=np.int64)
            self._wrench.append((t, np.array([s.force_n for s in w]), np.array([s.torque_nm for s in w])))
            self._seen(int(t[0]), int(t[-1]))
        for frame in frames:
            self.frame_t_ns.append(int(frame.t_ns))
            self.images.append(frame.image)
            self._seen(int(frame.t_ns), int(frame.t_ns))

    def _seen(self, first: int, last: int) -> None:
        self.first_ns = first if self.first_ns is None else min(self.first_ns, first)
        self.last_ns = last if self.last_ns is None else max(self.last_ns, last)

    def session(self) -> Session:
        """Everything kept so far, as a session (streams in time order, as the recorder wrote them)."""
        pose = wrench = frames = None
        if self._pose:
            t, pos, quat = (np.concatenate(parts) for parts in zip(*self._pose, strict=True))
            self._pose = [(t, pos, quat)]
            pose = PoseTrack(t, pos, quat, frame_id="base")
        if self._wrench:
            t, force, torque = (np.concatenate(parts) for parts in zip(*self._wrench, strict=True))
            self._wrench = [(t, force, torque)]
            wrench = WrenchTrack(t, force, torque, frame_id="ft_sensor")
        if self.images:
            images = self.images
            source = CallableFrameSource(np.asarray(self.frame_t_ns, dtype=np.int64), lambda i: images[i])
            frames = FrameStream(source, shape=tuple(images[0].shape))
        return Session(self.source, "live", "header", self.metadata, pose, wrench, frames)


def level_after_the_scan(
    update: ReplayUpdate, target: str, abstain_below: float, *, by_order: bool = True
) -> CommittedLevel | None:
    """The `target` run of a stream's last update (the whole scan decoded as `analyze` decodes it) as a
    level committed at the scan's end, when `analyze` finds it (confidence ≥ `abstain_below`) and it lies
    after the last level committed during the scan; else None. The runs after that level are named as the
    streaming rule names them: counted on from it (`by_order`, `StreamingConfig.name_by_order`), or by
    the decode."""
    committed = update.committed
    later = runs_after(committed, update.runs)
    if committed and by_order:
        k = LEVELS.index(target) - LEVELS.index(committed[-1].level) - 1
        run = later[k] if 0 <= k < len(later) else None
    else:
        run = next((r for r in later if r.level == target), None)
    if run is None or run.confidence < abstain_below:
        return None
    probe = update.probe_mm if update.probe_mm is not None else run.end_mm
    return CommittedLevel(target, run.start_mm, run.end_mm, run.confidence, update.t_s, probe)


class TargetWatcher:
    """Stops a scan once `target` (L5 … L1) is committed online (module docstring); a `LineWatcher`."""

    def __init__(
        self,
        bundle: ModelBundle,
        target: str,
        metadata: dict[str, Any],
        options: ReplayOptions | None = None,
        *,
        source: str | Path = "capture",
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        if target not in LEVELS:
            raise ConfigError(f"the target must be one of {', '.join(LEVELS)}, not {target!r}")
        self.target = target
        self.options = options or ReplayOptions(rate=0.0)
        self.live = LiveSession(Path(source), metadata)
        self.pipeline = OnlinePipeline(bundle, self.options, clock)
        self.clock = clock
        self.updates: list[ReplayUpdate] = []
        self.frame_latency_ms: list[float] = []
        self.outcome: Outcome = "scanning"
        self.reason = ""
        self.found: CommittedLevel | None = None
        self._next_update_s = self.options.update_every_s

    def __call__(self, samples: Samples, frames: Sequence[CapturedFrame]) -> None:
        start = len(self.live.images)
        self.live(samples, frames)
        for k, frame in enumerate(frames, start=start):
            self.frame_latency_ms += self.pipeline.offer(
                Frame(int(frame.t_ns), frame.image), k, self.clock(), self.live.session
            )

    @property
    def t_s(self) -> float:
        """Capture time [s] of the last sample or frame, from the recording's start."""
        first, last = self.live.first_ns, self.live.last_ns
        return 0.0 if first is None or last is None else (last - first) / 1e9

    def should_stop(self) -> bool:
        if self.outcome != "scanning":
            return True
        if self.t_s < self._next_update_s:
            return False
        self._next_update_s = self.t_s + self.options.update_every_s
        self._judge(self._update(final=False))
        return self.outcome != "scanning"

    def _update(self, *, final: bool) -> ReplayUpdate:
        update = self.pipeline.update(self.live.session(), self.t_s, len(self.live.images), final=final)
        self.updates.append(update)
        return update

    def _judge(self, update: ReplayUpdate) -> None:
        names = [c.level for c in update.committed]
        if self.target in names:
            self.found = update.committed[names.index(self.target)]
            self.outcome = "found"
            where = f"{self.found.committed_probe_mm:.0f} mm"
            self.reason = f"{self.target} committed by {update.method} with the probe at {where}"
        elif names and LEVELS.index(names[0]) > LEVELS.index(self.target):
            self.outcome = "before the start"
            self.reason = (
                f"the scan's first committed level is {names[0]}: {self.target} lies before where the scan "
                "started"
            )

    def finish(self) -> None:
        """The scan has ended: one last update on the whole scan when the target is not decided yet."""
        if self.outcome != "scanning":
            return
        self.frame_latency_ms += self.pipeline.flush(self.live.session)
        update = self._update(final=True)
        self._judge(update)
        if self.outcome != "scanning":
            return
        self.found = level_after_the_scan(
            update,
            self.target,
            self.options.analyze.levels.abstain_below,
            by_order=self.options.streaming.name_by_order,
        )
        if self.found is not None:
            self.outcome = "found after the scan"
            self.reason = (
                f"{self.target} was not committed during the scan; the whole scan's decode ({update.method}) "
                f"finds it at {self.found.start_mm:.0f}–{self.found.end_mm:.0f} mm "
                f"(confidence {self.found.confidence:.2f})"
            )
            return
        self.outcome = "not reached"
        names = ", ".join(c.level for c in update.committed) or "none"
        reach = f"{update.probe_mm:.0f} mm" if update.probe_mm is not None else "its end"
        why = f"; {update.note}" if update.note else ""
        self.reason = (
            f"{self.target} was not committed by the end of the scan at {reach} (committed: {names}{why})"
        )

    def base_position_m(self, s_mm: float) -> FloatArray:
        """Where the probe was [m, base frame] when it passed `s_mm` along the scan (the nearest pose)."""
        pose = self.live.session().pose
        if pose is None:
            raise ConfigError("no pose was recorded")
        s = position_along_mm(fit_spine_axis(pose), pose, pose.t_ns)
        return np.asarray(pose.position_m[int(np.nanargmin(np.abs(s - s_mm)))], dtype=np.float64)

    def describe(self) -> dict[str, Any]:
        times = [u.compute_s * 1e3 for u in self.updates]
        last = self.updates[-1] if self.updates else None
        return {
            "target": self.target,
            "outcome": self.outcome,
            "reason": self.reason,
            "level": self.found.to_dict() if self.found is not None else None,
            "committed": [c.to_dict() for c in last.committed] if last is not None else [],
            "method": last.method if last is not None else None,
            "updates": len(self.updates),
            "update_every_s": self.options.update_every_s,
            "update_compute_ms": {
                "p50": float(np.median(times)) if times else None,
                "max": max(times, default=None),
            },
            "streaming": self.options.streaming.to_dict(),
        }
