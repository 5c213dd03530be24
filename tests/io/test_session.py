"""The `Session`: `until` keeps what an online system has seen at a time, track by track."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from spinefuse.io.session import (
    CallableFrameSource,
    FrameStream,
    PoseTrack,
    ScalarTrack,
    Session,
    WrenchTrack,
)


def test_until_cuts_every_stream_at_the_time() -> None:
    t = np.arange(10, dtype=np.int64) * 100
    pose = PoseTrack(t, np.arange(30.0).reshape(10, 3), np.tile([0.0, 0.0, 0.0, 1.0], (10, 1)), topic="/pose")
    wrench = WrenchTrack(t + 50, np.ones((10, 3)), np.zeros((10, 3)), frame_id="ft")
    probability = ScalarTrack(t[::2], np.linspace(0.0, 1.0, 5), "p")
    image = np.zeros((4, 4), np.uint8)
    frames = FrameStream(CallableFrameSource(t[::3], lambda i: image), shape=(4, 4))
    session = Session(Path("s.mcap"), "mcap", "header", {"a": 1}, pose, wrench, frames, probability)
    cut = session.until(450)
    assert cut.pose is not None and cut.wrench is not None and cut.probability is not None
    assert cut.frames is not None
    np.testing.assert_array_equal(cut.pose.t_ns, t[:5])
    np.testing.assert_array_equal(cut.pose.position_m, pose.position_m[:5])
    assert cut.pose.orientation_xyzw.shape == (5, 4) and cut.pose.topic == "/pose"
    np.testing.assert_array_equal(cut.wrench.t_ns, t[:5] + 50)
    assert cut.wrench.force_n.shape == cut.wrench.torque_nm.shape == (5, 3) and cut.wrench.frame_id == "ft"
    np.testing.assert_array_equal(cut.probability.values, [0.0, 0.25, 0.5])
    assert len(cut.frames) == 2 and cut.metadata == {"a": 1}
    empty = Session(Path("e.mcap"), "mcap", "header").until(450)
    assert empty.pose is None and empty.wrench is None and empty.frames is None and empty.probability is None
