"""Physics of simulated B-mode frames: shadows, echo depths, degradations, determinism, sagittal facets."""

from __future__ import annotations

import numpy as np
import pytest

from spinefuse.sim.anatomy import Subject, cross_section, sample_subject
from spinefuse.sim.bmode import BModeRenderer
from spinefuse.sim.bmode_config import BModeConfig
from spinefuse.sim.sagittal import SagittalRenderer, sagittal_config, sagittal_section

FAST = BModeConfig.preset("fast")  # 256×192: the physics is the same, the tests are quicker
SUBJECTS = [(0, 20.0), (1, 23.0), (2, 26.0), (3, 28.0), (4, 30.0)]


def _subject(k: int, bmi: float) -> Subject:
    return sample_subject(np.random.default_rng(k), f"t{k}", bmi=bmi)


def _rows(cfg: BModeConfig, d0_mm: float, d1_mm: float) -> slice:
    r0 = round(d0_mm * cfg.height_px / cfg.depth_mm)
    r1 = round(d1_mm * cfg.height_px / cfg.depth_mm)
    return slice(max(0, r0), min(cfg.height_px, max(r1, r0 + 1)))


def _cols(cfg: BModeConfig, x0_mm: float, x1_mm: float) -> slice:
    c0 = round((x0_mm + cfg.width_mm / 2) * cfg.width_px / cfg.width_mm)
    c1 = round((x1_mm + cfg.width_mm / 2) * cfg.width_px / cfg.width_mm)
    return slice(max(0, c0), min(cfg.width_px, max(c1, c0 + 1)))


def _gap_position(subject: Subject, i: int) -> float:
    """Midway between the spinous processes of levels i and i + 1 [mm]."""
    return 0.5 * (subject.vertebrae[i].end_mm + subject.vertebrae[i + 1].start_mm)


@pytest.mark.parametrize(("k", "bmi"), SUBJECTS)
def test_shadow_beneath_the_tip_is_darker_than_the_gap(k: int, bmi: float) -> None:
    subject = _subject(k, bmi)
    renderer = BModeRenderer(FAST, seed=10 + k)
    ratios = []
    for i in range(4):
        vert = cross_section(subject, subject.vertebrae[i].centre_mm, 2.0)
        gap = cross_section(subject, _gap_position(subject, i), 2.0)
        assert vert.kind == "vertebra" and gap.kind == "gap"
        window = (_rows(FAST, vert.tip_depth_mm + 3.0, vert.tip_depth_mm + 12.0), _cols(FAST, -2.0, 2.0))
        v_mean = float(renderer.render(vert)[window].mean())
        g_mean = float(renderer.render(gap)[window].mean())
        ratios.append(v_mean / g_mean)
    assert max(ratios) < 0.7, ratios


@pytest.mark.parametrize(("k", "bmi"), SUBJECTS)
def test_brightest_midline_row_is_the_tip(k: int, bmi: float) -> None:
    subject = _subject(k, bmi)
    renderer = BModeRenderer(FAST, seed=20 + k)
    mm_per_row = FAST.depth_mm / FAST.height_px
    for v in subject.vertebrae:
        sec = cross_section(subject, v.centre_mm, 1.0)
        frame = renderer.render(sec).astype(np.float64)
        profile = frame[:, _cols(FAST, -sec.tip_width_mm / 4, sec.tip_width_mm / 4)].mean(axis=1)
        # over the axial resolution (~0.6 mm): bright lines saturate, the thicker band is the brighter echo
        profile = np.convolve(profile, np.ones(3) / 3, mode="same")
        depth = (int(np.argmax(profile)) + 0.5) * mm_per_row
        assert abs(depth - sec.tip_depth_mm) <= 2.0, (v.level, depth, sec.tip_depth_mm)


def test_same_seed_same_bytes_and_different_seed_differs() -> None:
    subject = _subject(5, 24.0)
    positions = np.arange(0.0, subject.span_mm, 7.3)

    def sweep(seed: int) -> list[bytes]:
        r = BModeRenderer(FAST, seed=seed)
        return [r.render(cross_section(subject, float(s)), device_noise=0.3).tobytes() for s in positions]

    a, b, c = sweep(7), sweep(7), sweep(8)
    assert a == b
    assert all(x != y for x, y in zip(a, c, strict=True))


def _tip_contrast(frame: np.ndarray, cfg: BModeConfig, tip_mm: float) -> float:
    cols = _cols(cfg, -1.5, 1.5)
    tip = float(frame[_rows(cfg, tip_mm - 0.7, tip_mm + 0.7), cols].mean())
    shadow = float(frame[_rows(cfg, tip_mm + 3.0, tip_mm + 12.0), cols].mean())
    return tip - shadow


def test_low_visibility_reduces_tip_to_shadow_contrast() -> None:
    for k, bmi in SUBJECTS[:3]:
        subject = _subject(k, bmi)
        sec = cross_section(subject, subject.vertebrae[2].centre_mm, 2.0)
        clear = _tip_contrast(BModeRenderer(FAST, seed=3).render(sec), FAST, sec.tip_depth_mm)
        poor = _tip_contrast(BModeRenderer(FAST, seed=3).render(sec, visibility=0.2), FAST, sec.tip_depth_mm)
        assert clear > 100.0
        assert poor < 0.6 * clear, (clear, poor)


def test_poor_coupling_darkens_the_top() -> None:
    subject = _subject(6, 25.0)
    sec = cross_section(subject, _gap_position(subject, 1))
    top = (_rows(FAST, 0.0, 10.0), slice(None))
    good = float(BModeRenderer(FAST, seed=4).render(sec)[top].mean())
    poor = float(BModeRenderer(FAST, seed=4).render(sec, coupling=0.2)[top].mean())
    assert poor < good - 25.0, (good, poor)


def test_device_noise_fills_the_shadow() -> None:
    subject = _subject(7, 22.0)
    sec = cross_section(subject, subject.vertebrae[1].centre_mm)
    deep = (_rows(FAST, 32.0, 40.0), _cols(FAST, -2.0, 2.0))
    quiet = float(BModeRenderer(FAST, seed=5).render(sec)[deep].mean())
    noisy = float(BModeRenderer(FAST, seed=5).render(sec, device_noise=1.0)[deep].mean())
    assert noisy > quiet + 15.0, (quiet, noisy)


def test_speckle_is_tissue_fixed_along_the_spine() -> None:
    """Frames 0.5 mm apart share much of their speckle, frames 5 mm apart none (the same gap tissue)."""
    cfg = FAST
    subject = _subject(8, 22.0)
    s0 = _gap_position(subject, 1) - 2.5
    r = BModeRenderer(cfg, seed=6)
    window = (_rows(cfg, 2.0, 9.0), _cols(cfg, -15.0, -6.0))

    def patch(s: float) -> np.ndarray:
        p = r.render(cross_section(subject, s))[window].astype(np.float64)
        return (p - p.mean()) / p.std()

    near = float((patch(s0) * patch(s0 + 0.5)).mean())
    far = float((patch(s0) * patch(s0 + 5.0)).mean())
    assert near > 0.6 and abs(far) < 0.25, (near, far)


@pytest.mark.parametrize("size", [(800, 600), (256, 192), (640, 480), (321, 241), (64, 48)])
def test_shape_and_dtype(size: tuple[int, int]) -> None:
    cfg = BModeConfig().with_frame_size(*size)
    assert cfg.frame_size == size
    subject = _subject(9, 25.0)
    r = BModeRenderer(cfg, seed=1)
    for s in (5.0, subject.vertebrae[0].centre_mm, _gap_position(subject, 0)):
        frame = r.render(cross_section(subject, s), visibility=0.5, coupling=0.5, device_noise=0.5)
        assert frame.shape == (size[1], size[0])
        assert frame.dtype == np.uint8
        assert 10 < frame.mean() < 200


def test_sacrum_is_a_broad_plate_with_a_shadow() -> None:
    subject = _subject(10, 24.0)
    sec = cross_section(subject, 5.0)
    assert sec.kind == "sacrum"
    frame = BModeRenderer(FAST, seed=2).render(sec).astype(np.float64)
    d = sec.sacrum_depth_mm
    for x in (-10.0, 0.0, 10.0):  # bright plate and dark below it across the width, not only the midline
        cols = _cols(FAST, x - 2.0, x + 2.0)
        plate = frame[_rows(FAST, d - 1.5, d + 1.0), cols].mean()
        below = frame[_rows(FAST, d + 3.0, d + 10.0), cols].mean()
        assert plate > 2.5 * below, (x, plate, below)


def test_sagittal_facets_are_brightest_at_the_facet_offset() -> None:
    cfg = sagittal_config().with_frame_size(256, 192)
    for k, bmi in SUBJECTS[:3]:
        subject = _subject(k, bmi)
        centre = subject.vertebrae[2].centre_mm
        renderer = SagittalRenderer(cfg, seed=30 + k)
        offsets = np.arange(0.0, 32.0, 1.0)
        brightness = []
        for lat in offsets:
            sec = sagittal_section(subject, centre, float(lat))
            facet = next(v for v in sec.vertebrae if abs(v.centre_mm - centre) < 1.0)
            frame = renderer.render(sec).astype(np.float64)
            # the central vertebra's hump only: its neighbours have facets of their own offsets
            window = (
                _rows(cfg, facet.facet_depth_mm - 2.0, facet.facet_depth_mm + 2.0),
                _cols(cfg, -12.0, 12.0),
            )
            brightness.append(float(frame[window].mean()))
        best = float(offsets[int(np.argmax(brightness))])
        assert abs(best - facet.facet_offset_mm) <= 3.0, (best, facet.facet_offset_mm, np.round(brightness))


def test_sagittal_shape_determinism_and_sacrum() -> None:
    cfg = sagittal_config().with_frame_size(200, 160)
    subject = _subject(11, 27.0)
    sections = [
        sagittal_section(subject, subject.vertebrae[0].centre_mm, 18.0, compression_mm=3.0),
        sagittal_section(subject, 10.0, 5.0),  # over the sacrum
    ]
    a = [SagittalRenderer(cfg, seed=1).render(s, visibility=0.6, device_noise=0.4) for s in sections]
    b = [SagittalRenderer(cfg, seed=1).render(s, visibility=0.6, device_noise=0.4) for s in sections]
    for x, y in zip(a, b, strict=True):
        assert x.shape == (160, 200) and x.dtype == np.uint8
        assert x.tobytes() == y.tobytes()
    # over the sacrum: a bright plate (sloping 0.15 mm/mm deeper caudally) with a shadow beneath it
    sac = a[1].astype(np.float64)
    sec = sections[1]
    d = sec.sacrum_depth_mm + 0.15 * 9.0  # at 3–15 mm caudal of the sacrum's end, ±0.9 mm
    caudal = _cols(cfg, sec.sacrum_end_mm - 15.0 - sec.centre_mm, sec.sacrum_end_mm - 3.0 - sec.centre_mm)
    plate = sac[_rows(cfg, d - 1.5, d + 2.5), caudal].mean()
    below = sac[_rows(cfg, d + 6.0, d + 16.0), caudal].mean()
    assert plate > 2.0 * below, (plate, below)
