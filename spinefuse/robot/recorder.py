"""Recording a capture into one MCAP file per data_schema, through `spinefuse.io.writer.SessionWriter`.

Streams go to the default topics (`/spinefuse/pose` PoseStamped in the base frame, `/spinefuse/wrench`
WrenchStamped in the sensor frame, `/spinefuse/frames` Image mono8/mono16), with each sample's own stamp in
the header and the time the driver received it as the MCAP log time. Samples are written as they arrive
(nothing is held in memory) while the recorder is started; the driver feeds it everything, the capture
phases decide with `start()` / `pause()` which part of the motion belongs in the recording.

The metadata document (and the labels, when they are known: the simulator's truth) is completed at the end
and checked against data_schema before the file is committed; SessionWriter writes the documents it was
handed when it closes, under a temporary name renamed into place, so a failed capture leaves nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..arrays import FloatArray
from ..errors import InputError, SchemaError
from ..fsutil import WholeOrNothing
from ..io.writer import SessionWriter
from ..schema import validate_document
from .backend import CapturedFrame, Samples


class Recorder(WholeOrNothing):
    """Streams pose, wrench and frames into `path`; `close()` checks the documents and commits the file.

    `expect_labels`: the backend knows the ground truth and `set_labels` will be called before `close`
    (without it, labels are left out, as for a real subject).
    """

    def __init__(
        self,
        path: str | Path,
        metadata: dict[str, Any],
        *,
        expect_labels: bool = False,
        base_frame_id: str = "base",
        sensor_frame_id: str = "ft_sensor",
    ) -> None:
        self.path = Path(path)
        self._metadata: dict[str, Any] = dict(metadata)
        self._labels: dict[str, Any] | None = {} if expect_labels else None
        self._writer = SessionWriter(
            self.path,
            frame_id=base_frame_id,
            sensor_frame_id=sensor_frame_id,
        )
        self.recording = False
        self.n_poses = self.n_wrenches = self.n_frames = 0
        self.first_position_m: FloatArray | None = None
        self.last_position_m: FloatArray | None = None
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self._done = False

    # ------------------------------------------------------------------ control
    def start(self) -> None:
        """Write what arrives from now on."""
        self.recording = True

    def pause(self) -> None:
        """Stop writing (the file stays open)."""
        self.recording = False

    def __call__(self, samples: Samples, frames: Sequence[CapturedFrame]) -> None:
        """The driver's sink: write the samples and frames while recording."""
        if not self.recording or self._done:
            return
        if samples.poses:
            t = np.array([p.t_ns for p in samples.poses], dtype=np.int64)
            position = np.array([p.position_m for p in samples.poses], dtype=np.float64)
            self._writer.write_pose(
                t,
                position,
                np.array([p.orientation_xyzw for p in samples.poses], dtype=np.float64),
                log_t_ns=np.array([p.recv_ns for p in samples.poses], dtype=np.int64),
            )
            if self.first_position_m is None:
                self.first_position_m = position[0].copy()
            self.last_position_m = position[-1].copy()
            self.n_poses += len(t)
            self._span(int(t[0]), int(t[-1]))
        if samples.wrenches:
            t = np.array([w.t_ns for w in samples.wrenches], dtype=np.int64)
            self._writer.write_wrench(
                t,
                np.array([w.force_n for w in samples.wrenches], dtype=np.float64),
                np.array([w.torque_nm for w in samples.wrenches], dtype=np.float64),
                log_t_ns=np.array([w.recv_ns for w in samples.wrenches], dtype=np.int64),
            )
            self.n_wrenches += len(t)
            self._span(int(t[0]), int(t[-1]))
        for frame in frames:
            self._writer.write_frame(int(frame.t_ns), frame.image, log_t_ns=int(frame.recv_ns))
            self.n_frames += 1
            self._span(int(frame.t_ns), int(frame.t_ns))

    def _span(self, first: int, last: int) -> None:
        self.start_ns = first if self.start_ns is None else min(self.start_ns, first)
        self.end_ns = last if self.end_ns is None else max(self.end_ns, last)

    # ------------------------------------------------------------------ documents
    def update_metadata(self, **fields: Any) -> None:
        """Add or replace top-level metadata fields (data_schema session_metadata)."""
        self._metadata.update(fields)

    def update_extra(self, **fields: Any) -> None:
        """Add fields to the metadata's free-form `extra` object."""
        extra = self._metadata.setdefault("extra", {})
        extra.update(fields)

    @property
    def metadata(self) -> dict[str, Any]:
        return self._metadata

    @property
    def expects_labels(self) -> bool:
        return self._labels is not None

    def set_labels(self, labels: dict[str, Any]) -> None:
        """The labels document (data_schema labels); only for a recorder created with `expect_labels`."""
        if self._labels is None:
            raise InputError("this recorder was created without expect_labels: labels cannot be added")
        self._labels.clear()
        self._labels.update(labels)

    # ------------------------------------------------------------------ end
    def close(self) -> Path:
        """Check metadata and labels against data_schema, finish the file and move it into place."""
        if self._done:
            return self.path
        problems = validate_document(self._metadata, "metadata")
        if self._labels is not None:
            if not self._labels:
                self._labels.update({"schema_version": 1, "levels": [], "facets": []})
            problems += [f"labels: {p}" for p in validate_document(self._labels, "labels")]
        if problems:
            self.abort()
            raise SchemaError(self.path, problems)
        self._done = True
        self.recording = False
        self._writer.set_metadata(self._metadata)
        self._writer.set_labels(self._labels)
        self._writer.close()
        return self.path

    def abort(self) -> None:
        """Drop the partial file: nothing is left at `path`."""
        if self._done:
            return
        self._done = True
        self.recording = False
        self._writer.abort()
