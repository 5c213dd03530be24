"""The training-free bone cue (`signals.bone_cue`): shallow bone with a shadow scores high, deep bone lower,
no bone ~0; per frame of a stream; and it tells process from gap frames of a simulated scan."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from spinefuse.errors import InputError
from spinefuse.io import open_session
from spinefuse.io.session import CallableFrameSource, FrameStream
from spinefuse.signals.bone_cue import BoneCueConfig, bone_cue_track, frame_cue


def _frame(depth: int | None, rng: np.random.Generator, width: int = 40) -> np.ndarray:
    """128 × 128 speckle at gray ~60 with, if `depth` is given, a bright reflector `width` px wide on the
    midline at row `depth` and a shadow (gray ~5) beneath it."""
    img = np.clip(rng.normal(60.0, 12.0, (128, 128)), 0, 255)
    if depth is not None:
        c0 = 64 - width // 2
        img[depth : depth + 3, c0 : c0 + width] = 250.0
        img[depth + 3 :, c0 : c0 + width] = np.clip(rng.normal(5.0, 2.0, (125 - depth, width)), 0, 255)
    return img.astype(np.uint8)


def test_shallow_bone_scores_higher_than_deep_bone_and_no_bone_scores_nothing() -> None:
    rng = np.random.default_rng(0)
    cues = [frame_cue(_frame(d, rng)) for d in (16, 48, 80)]
    assert cues[0].cue > cues[1].cue > cues[2].cue > 0.1
    assert [c.depth_fraction for c in cues] == pytest.approx([17.5 / 128, 49.5 / 128, 81.5 / 128], abs=0.03)
    assert cues[0].cue == pytest.approx((1 - cues[0].depth_fraction) * cues[0].evidence, abs=0.01)
    assert cues[0].evidence > 0.9  # white over a near-black shadow
    plain = frame_cue(_frame(None, rng))
    assert plain.cue < 0.15 < cues[2].cue


def test_bone_off_the_midline_band_is_not_read() -> None:
    rng = np.random.default_rng(1)
    img = _frame(None, rng)
    img[16:19, 4:20] = 250  # a shallow reflector at the left edge, outside the central half
    img[19:, 4:20] = 5
    assert frame_cue(img).cue < 0.15
    assert frame_cue(img, BoneCueConfig(midline_fraction=1.0, band_quantile=1.0)).cue > 0.7


def test_the_cue_track_has_one_value_per_frame_and_interpolates_the_stride() -> None:
    rng = np.random.default_rng(2)
    images = [_frame(d, rng) for d in (16, 32, 48, 64, 80)]
    t = np.arange(5, dtype=np.int64) * 1_000_000
    stream = FrameStream(CallableFrameSource(t, lambda i: images[i]))
    full = bone_cue_track(stream)
    assert full.name == "bone_cue" and np.array_equal(full.t_ns, t) and len(full.values) == 5
    assert np.all(np.diff(full.values) < 0)
    strided = bone_cue_track(stream, stride=2)  # frames 0, 2, 4 computed, 1 and 3 interpolated
    assert strided.values[[0, 2, 4]] == pytest.approx(full.values[[0, 2, 4]])
    assert strided.values[1] == pytest.approx((full.values[0] + full.values[2]) / 2)
    with pytest.raises(InputError):
        bone_cue_track(stream, stride=0)


def test_the_cue_tells_process_from_gap_frames_of_a_simulated_scan(tmp_path: Path) -> None:
    from spinefuse.sim.anatomy import sample_subject
    from spinefuse.sim.session import SimulationConfig, simulate_session
    from spinefuse.train.data import frame_classes

    subject = sample_subject(np.random.default_rng(7), "S1")
    simulate_session(subject, tmp_path / "s.mcap", config=SimulationConfig(frame_size=(128, 96)), seed=7)
    session = open_session(tmp_path / "s.mcap")
    assert session.frames is not None and session.labels is not None
    classes = frame_classes(session, session.labels)
    cue = bone_cue_track(session.frames).values
    process, gap = cue[classes == 1], cue[classes == 0]
    assert len(process) > 50 and len(gap) > 50
    auc = float(np.mean(process[:, None] > gap[None, :]))  # per-frame AUC of process against gap
    assert auc > 0.9
