"""Frame preparation (`models.frame_region`): the image region of recorded frames, on synthetic captures,
the simulator's frame grabber, the real AVI capture and the real PLUS sweep."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from spinefuse.io import open_session
from spinefuse.io.plus import element_spacing_mm
from spinefuse.io.session import CallableFrameSource, FrameStream
from spinefuse.models.frame_region import (
    FrameRegionConfig,
    find_frame_region,
    resolve_spacing,
    session_frame_region,
)

EXTERNAL = Path(__file__).resolve().parents[2].parent / "shared" / "external" / "spine-us"


def _speckle(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    return np.clip(rng.rayleigh(40.0, (h, w)), 0, 255)


def _capture(rng: np.random.Generator, glyphs: bool = True) -> np.ndarray:
    """A 120 × 160 capture: rows 10–110, columns 40–150 image, a black side panel with white glyphs."""
    frame = np.zeros((120, 160))
    frame[10:110, 40:150] = _speckle(rng, 100, 110)
    if glyphs:
        frame[20:26, 4:16] = 255  # a readout in the side panel
        frame[40:42, 4:30] = 255
        frame[30:31, 60:72] = 250  # text drawn on the image
    return frame.astype(np.uint8)


def test_letterbox_and_side_panel_are_cropped_and_drawn_text_masked() -> None:
    rng = np.random.default_rng(0)
    frames = [_capture(rng) for _ in range(12)]
    region = find_frame_region(frames)
    assert (region.rows, region.cols, region.shape, region.applied) == ((10, 110), (40, 150), "linear", True)
    assert region.overlay is not None and region.overlay[20, 20:32].all()  # text at row 30, columns 60–72
    prepared = region.prepare(frames[0])
    assert prepared.shape == (100, 110) and prepared.dtype == np.uint8
    assert prepared[20, 20:32].max() < 250  # the text was replaced by the frame's median
    assert np.array_equal(prepared[60:80, 60:80], frames[0][70:90, 100:120])  # tissue is untouched


def test_a_frame_that_is_all_image_passes_unchanged() -> None:
    rng = np.random.default_rng(1)
    frames = [_speckle(rng, 60, 80).astype(np.uint8) for _ in range(6)]
    region = find_frame_region(frames)
    assert not region.applied and region.overlay is None and region.rows == (0, 60) and region.cols == (0, 80)
    assert region.prepare(frames[0]) is frames[0]
    stream = FrameStream(CallableFrameSource(np.arange(6, dtype=np.int64), lambda i: frames[i]))
    assert region.prepared_stream(stream) is stream


def test_a_curvilinear_sector_is_recognised_and_the_outside_of_the_fan_blanked() -> None:
    rng = np.random.default_rng(2)
    h, w = 120, 200
    r, c = np.mgrid[0:h, 0:w]
    angle = np.degrees(np.arctan2(c - 100.0, r + 20.0))  # apex 20 px above the frame, ±30°, radius 130 px
    fan = (np.abs(angle) <= 30.0) & (np.hypot(c - 100.0, r + 20.0) <= 130.0)
    frames = [np.where(fan, _speckle(rng, h, w), 0).astype(np.uint8) for _ in range(8)]
    region = find_frame_region(frames)
    assert region.shape == "sector" and region.sector_edges is not None
    (_, bl), (_, br) = region.sector_edges
    assert bl == pytest.approx(-np.tan(np.radians(30.0)), abs=0.08)
    assert br == pytest.approx(np.tan(np.radians(30.0)), abs=0.08)
    prepared = region.prepare(frames[0])
    assert prepared[0, 0] == 0 and prepared[0, -1] == 0 and prepared[region.height - 5, region.width // 2] > 0


def test_pixel_spacing_is_believed_only_when_plausible() -> None:
    assert element_spacing_mm({"ElementSpacing": "0.1 0.2 1"}) == (0.2, 0.1)
    assert element_spacing_mm({"ElementSpacing": "x"}) is None and element_spacing_mm({}) is None
    spacing, source, note = resolve_spacing(616, 820, (1.0, 1.0))  # PLUS's "1 1 1": 616 mm deep
    assert spacing == (None, None) and source == "none" and "616 × 820 mm" in note
    assert resolve_spacing(400, 500, (0.1, 0.08))[:2] == ((0.1, 0.08), "recording")
    spacing, source, _ = resolve_spacing(400, 500, (1.0, 1.0), depth_mm=40.0)
    assert spacing == (0.1, None) and source == "depth"


def test_frames_with_both_spacings_are_resampled_to_square_pixels() -> None:
    rng = np.random.default_rng(3)
    frames = [_capture(rng, glyphs=False) for _ in range(6)]
    region = find_frame_region(frames, pixel_spacing_mm=(0.4, 0.2))  # rows 0.4 mm, columns 0.2 mm
    assert region.output_shape == (200, 110)  # 100 rows × 0.4 mm = 40 mm = 200 px of 0.2 mm
    assert region.size_mm == pytest.approx((40.0, 22.0))
    assert region.prepared_spacing_mm == pytest.approx((0.2, 0.2))
    assert region.prepare(frames[0]).shape == (200, 110)
    assert (
        find_frame_region(frames, FrameRegionConfig(resample=False), pixel_spacing_mm=(0.4, 0.2)).output_shape
        is None
    )


GRABBERS = [
    # (image box, overlay, JPEG quality, resolution scale): the grabber family's artefacts (sim.families)
    # and how far [px] the box found may lie from the drawn one: JPEG at quality 20 rings ~4 px into a bar
    ((0.0839, 0.0585, 0.9839, 0.9787), True, 40, 0.6, 0),
    ((0.0, 0.02, 0.8, 0.97), True, None, 1.0, 0),
    ((0.1, 0.0, 0.9, 1.0), False, 20, 0.4, 4),
]


@pytest.mark.parametrize(("box", "overlay", "quality", "scale", "tolerance"), GRABBERS)
def test_the_simulated_grabbers_image_box_is_found(
    tmp_path: Path,
    box: tuple[float, float, float, float],
    overlay: bool,
    quality: int | None,
    scale: float,
    tolerance: int,
) -> None:
    from spinefuse.sim.anatomy import sample_subject
    from spinefuse.sim.display import DisplayConfig
    from spinefuse.sim.dynamics import ScanProtocol
    from spinefuse.sim.session import SimulationConfig, simulate_session

    display = DisplayConfig(image_box=box, overlay=overlay, jpeg_quality=quality, resolution_scale=scale)
    config = SimulationConfig(frame_size=(128, 96), display=display, protocol=ScanProtocol(length_mm=60.0))
    subject = sample_subject(np.random.default_rng(5), "S1")
    simulate_session(subject, tmp_path / "s.mcap", config=config, seed=5)
    session = open_session(tmp_path / "s.mcap")
    left, top, right, bottom = box
    region = session_frame_region(session)
    assert region is not None and region.applied and region.shape == "linear"
    truth = (round(top * 96), round(bottom * 96), round(left * 128), round(right * 128))
    found = (*region.rows, *region.cols)
    assert max(abs(a - b) for a, b in zip(found, truth, strict=True)) <= tolerance, (found, truth)
    assert region.spacing_source == "depth"
    assert region.size_mm[0] == pytest.approx(session.metadata["probe"]["depth_mm"])
    if overlay and quality is None:  # drawn pixels that stay exactly put are masked
        assert region.overlay_pixels > 0


def _avi_frames() -> np.ndarray:
    av = pytest.importorskip("av")
    path = EXTERNAL / "output_original.avi"
    if not path.is_file():
        pytest.skip(f"{path} is not here")
    with av.open(str(path)) as container:
        return np.stack([f.to_ndarray(format="gray") for f in container.decode(video=0)])


def test_the_real_avi_region_excludes_the_side_bar_and_its_overlay_in_every_frame() -> None:
    frames = _avi_frames()
    assert frames.shape == (36, 640, 640)
    # independent of the method: the black bar is the columns no pixel of any frame exceeds 50 in (the
    # glyphs of the overlay lie left of it); the image starts where the bar ends
    dark = np.flatnonzero((frames <= 50).all(axis=(0, 1)))
    bar_end = int(dark.max()) + 1
    assert 110 < bar_end < 130 and (frames[:, :, : dark.min()] > 100).any()  # glyphs left of the bar
    region = find_frame_region(list(frames))
    assert region.shape == "linear" and region.cols[0] >= bar_end
    assert region.cols[0] <= bar_end + 3 and region.cols[1] == 640  # the image is kept whole
    assert region.rows[0] <= 3 and region.rows[1] >= 637
    for i, frame in enumerate(frames):
        crop = region.prepare(frame)
        glyphs = (frame[:, :bar_end] > 0).sum()
        assert crop.shape == (region.height, region.width), i
        assert (frame[:, region.cols[0] : region.cols[1]] <= 50).all(axis=0).sum() == 0, i  # no bar column
        assert glyphs == (frame[:, : region.cols[0]] > 0).sum(), i  # every overlay pixel is outside


def test_the_real_plus_sweep_region_and_its_unbelievable_spacing() -> None:
    path = EXTERNAL / "SpinePhantomFreehand.igs.mha"
    if not path.is_file():
        pytest.skip(f"{path} is not here")
    session = open_session(path)
    assert session.frames is not None and session.frames.pixel_spacing_mm == (1.0, 1.0)
    region = session_frame_region(session)
    assert region is not None and region.shape == "linear" and region.applied
    assert region.spacing_source == "none" and "not used" in region.spacing_note
    images = np.stack([f.image for f in session.frames])
    outside = np.ones(images.shape[1:], dtype=bool)
    outside[region.rows[0] : region.rows[1], region.cols[0] : region.cols[1]] = False
    inside = images[:, region.rows[0] : region.rows[1], region.cols[0] : region.cols[1]]
    assert images[:, outside].mean() < 2.0 < 20.0 < inside.mean()  # black surround out, the image in
    assert 400 < region.width < 460 and region.height > 560


@pytest.mark.parametrize(("shape", "k"), [((48, 64), 5), ((48, 64), 7), ((7, 5), 7), ((120, 90), 5)])
def test_box_mean_and_dilation_equal_scipy(shape: tuple[int, int], k: int) -> None:
    from scipy.ndimage import binary_dilation, uniform_filter

    from spinefuse.models.frame_region import _box_mean, _dilate

    rng = np.random.default_rng(k)
    x = rng.normal(size=shape) * 50.0
    np.testing.assert_allclose(_box_mean(x, k), uniform_filter(x, size=k, mode="nearest"), atol=1e-9)
    mask = rng.random(shape) > 0.9
    np.testing.assert_array_equal(_dilate(mask), binary_dilation(mask, iterations=1))


def test_integer_texture_and_counted_quantile_equal_their_float_definitions() -> None:
    from spinefuse.models.frame_region import _quantile_reaches, texture

    rng = np.random.default_rng(4)
    frame = rng.integers(0, 256, (37, 53)).astype(np.uint8)
    frame[:, :6] = 0  # a bar: flat and edged
    assert np.array_equal(texture(frame), texture(frame.astype(np.float64)))
    stack = rng.choice([0.0, 0.5, 0.98, 1.0, 1.02, 3.0], size=(10, 30, 40))
    for q in (0.9, 0.5, 0.75, 1.0, 0.0):
        assert np.array_equal(_quantile_reaches(stack, q, 1.0), np.quantile(stack, q, axis=0) >= 1.0), q
