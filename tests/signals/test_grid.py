"""Spine axis, positions along the scan, the spatial grid and resampling."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest

from spinefuse.errors import ConfigError, SignalError
from spinefuse.io.session import PoseTrack
from spinefuse.signals.grid import (
    SpatialGrid,
    fit_spine_axis,
    make_grid,
    position_along_mm,
    resample,
)

FloatArray = npt.NDArray[np.float64]
RATE_HZ = 100.0
START_M = np.array([0.55, -0.10, 0.25])


def _direction(heading_deg: float, z_slope: float = 0.0) -> FloatArray:
    h = np.deg2rad(heading_deg)
    d = np.array([np.cos(h), np.sin(h), z_slope])
    return np.asarray(d / np.linalg.norm(d), dtype=np.float64)


def _track(along_mm: FloatArray, direction: FloatArray, lateral_mm: FloatArray | None = None) -> PoseTrack:
    """A pose track that moves `along_mm` along `direction` from START_M, `lateral_mm` across it."""
    across = np.cross([0.0, 0.0, 1.0], direction)
    across /= np.linalg.norm(across)
    lateral = np.zeros_like(along_mm) if lateral_mm is None else lateral_mm
    p = START_M + (np.outer(along_mm, direction) + np.outer(lateral, across)) * 1e-3
    t = (np.arange(len(along_mm)) * 1e9 / RATE_HZ).astype(np.int64) + 1_700_000_000_000_000_000
    return PoseTrack(t, p, np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1)))


def _scan(length_mm: float = 220.0, speed_mm_s: float = 20.0, hold_s: float = 1.0) -> FloatArray:
    """Along-scan position [mm] of a scan at constant speed with holds at both ends, sampled at RATE_HZ."""
    n_hold = int(hold_s * RATE_HZ)
    moving = np.arange(0.0, length_mm, speed_mm_s / RATE_HZ)
    return np.concatenate([np.zeros(n_hold), moving, np.full(n_hold, length_mm)])


def _angle_deg(a: FloatArray, b: FloatArray) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b), -1.0, 1.0))))


HEADINGS = [(0.0, 0.0), (90.0, 0.0), (45.0, 0.0), (135.0, 0.0), (200.0, 0.0), (300.0, 0.03), (90.0, -0.05)]


@pytest.mark.parametrize(("heading", "slope"), HEADINGS)
def test_axis_on_any_heading_with_noise(heading: float, slope: float) -> None:
    rng = np.random.default_rng(1)
    truth = _direction(heading, slope)
    along = _scan()
    track = _track(along, truth)
    noisy = PoseTrack(
        track.t_ns, track.position_m + rng.normal(0, 0.2e-3, track.position_m.shape), track.orientation_xyzw
    )
    axis = fit_spine_axis(noisy)
    assert _angle_deg(axis.direction, truth) < 1.0  # oriented from first to last position
    assert axis.lateral_rms_mm < 0.5
    assert axis.span_mm == pytest.approx(220.0, abs=2.0)  # noise extremes widen it a little
    s = position_along_mm(axis, noisy, noisy.t_ns)
    assert np.max(np.abs(s - along)) < 1.0


@pytest.mark.parametrize("phase", [0.0, np.pi / 2, np.pi, 1.2])
@pytest.mark.parametrize("heading", [90.0, 30.0])
def test_axis_with_slow_lateral_sway(phase: float, heading: float) -> None:
    along = _scan()
    truth = _direction(heading, 0.02)
    sway = 5.0 * np.sin(2 * np.pi * 3 * along / 220.0 + phase)  # ±5 mm, three periods over the scan
    track = _track(along, truth, sway)
    axis = fit_spine_axis(track)
    assert _angle_deg(axis.direction, truth) < 1.0
    assert axis.lateral_rms_mm == pytest.approx(5 / np.sqrt(2), rel=0.2)
    assert np.max(np.abs(position_along_mm(axis, track, track.t_ns) - along)) < 0.5


def test_sway_correlated_with_position_tilts_the_axis_within_its_bound() -> None:
    """One sway period (left in the first half, right in the second) is indistinguishable from a rotated
    line: the principal axis tilts by up to ~amplitude/span, but positions along the scan barely move."""
    along = _scan()
    truth = _direction(90.0)
    track = _track(along, truth, 5.0 * np.sin(2 * np.pi * along / 220.0))
    axis = fit_spine_axis(track)
    assert _angle_deg(axis.direction, truth) < 3.0
    assert np.max(np.abs(position_along_mm(axis, track, track.t_ns) - along)) < 0.5


def test_axis_ignores_long_pause_off_the_line() -> None:
    """A 10 s pause 6 mm off the line (1,000 samples at one spot) must not pull the axis."""
    along = _scan()
    lateral = np.zeros_like(along)
    mid = int(np.argmax(along > 110.0))
    along = np.concatenate([along[:mid], np.full(1000, along[mid]), along[mid:]])
    lateral = np.concatenate([lateral[:mid], np.full(1000, 6.0), lateral[mid:]])
    rng = np.random.default_rng(2)
    truth = _direction(60.0)
    track = _track(along + rng.normal(0, 0.03, len(along)), truth, lateral)
    axis = fit_spine_axis(track)
    assert _angle_deg(axis.direction, truth) < 1.0
    # without de-duplication the pause would weigh as ~20 mm of path: the plain SVD tilts
    p = track.position_m - track.position_m.mean(axis=0)
    naive = np.linalg.svd(p, full_matrices=False)[2][0]
    assert _angle_deg(np.sign(naive @ truth) * naive, truth) > _angle_deg(axis.direction, truth)


def test_axis_and_positions_with_small_reversals() -> None:
    rng = np.random.default_rng(3)
    forward = np.arange(0.0, 100.0, 0.2)
    back = np.arange(100.0, 94.0, -0.2)
    again = np.arange(94.0, 200.0, 0.2)
    along = np.concatenate([forward, back, again])
    truth = _direction(-20.0, 0.01)
    track = _track(along + rng.normal(0, 0.05, len(along)), truth)
    axis = fit_spine_axis(track)
    assert _angle_deg(axis.direction, truth) < 1.0
    s = position_along_mm(axis, track, track.t_ns)
    assert np.max(np.abs(s - along)) < 0.3
    assert np.any(np.diff(s) < -0.1)  # the reversal shows


def test_axis_orientation_follows_the_scan() -> None:
    along = _scan()[::-1].copy()  # from 220 mm down to 0: the first position is at the far end
    axis = fit_spine_axis(_track(along, _direction(90.0)))
    assert axis.direction @ _direction(90.0) < -0.999
    assert position_along_mm(axis, _track(along, _direction(90.0)), _track(along, _direction(90.0)).t_ns)[
        -1
    ] == (pytest.approx(220.0, abs=0.1))


def test_position_along_interpolates_in_time_and_gives_nan_far_outside() -> None:
    along = _scan(hold_s=0.0)
    track = _track(along, _direction(90.0))
    axis = fit_spine_axis(track)
    t0 = int(track.t_ns[0])
    halfway = t0 + int(0.5e9 / RATE_HZ)  # halfway between the first two samples
    s = position_along_mm(axis, track, np.array([halfway, t0 - int(0.2e9), t0 - int(2e9)], dtype=np.int64))
    assert s[0] == pytest.approx(0.1, abs=1e-6)  # 20 mm/s → 0.2 mm per sample
    assert s[1] == pytest.approx(0.0, abs=1e-6)  # held within 0.5 s of the first pose
    assert np.isnan(s[2])


def test_position_along_is_zero_at_the_first_sample() -> None:
    track = _track(_scan() + 3.0, _direction(10.0))
    axis = fit_spine_axis(track)
    assert position_along_mm(axis, track, track.t_ns[:1])[0] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(axis.origin_m, track.position_m[0])


def test_axis_errors() -> None:
    with pytest.raises(SignalError, match="no probe pose"):
        fit_spine_axis(None)
    rng = np.random.default_rng(4)
    still = _track(rng.normal(0, 0.05, 500), _direction(90.0))
    with pytest.raises(SignalError, match="does not move"):
        fit_spine_axis(still)
    short = _track(np.linspace(0.0, 3.0, 300), _direction(90.0))
    with pytest.raises(SignalError, match="does not move"):
        fit_spine_axis(short)
    nan = PoseTrack(still.t_ns, np.full_like(still.position_m, np.nan), still.orientation_xyzw)
    with pytest.raises(SignalError, match="finite"):
        fit_spine_axis(nan)


def test_make_grid_covers_the_range_on_multiples_of_the_step() -> None:
    grid = make_grid(np.array([-0.3, 12.0, 287.6, 100.0]), 1.0)
    assert grid.start_mm == 0.0
    assert grid.end_mm == 287.0
    assert grid.n == 288
    np.testing.assert_allclose(grid.positions_mm[:3], [0.0, 1.0, 2.0])
    half = make_grid(np.array([0.2, 10.0]), 0.5)
    assert (half.start_mm, half.end_mm, half.n) == (0.5, 10.0, 20)
    with pytest.raises(ConfigError):
        make_grid(np.array([0.0, 10.0]), 0.0)
    with pytest.raises(SignalError):
        make_grid(np.array([np.nan]), 1.0)


def _irregular_positions(rng: np.random.Generator, n: int = 4000) -> FloatArray:
    """Unsorted positions over 0-200 mm with a pile-up (a pause) and a small reversal."""
    s = np.concatenate([rng.uniform(0.0, 200.0, n), np.full(300, 57.3), np.linspace(120.0, 116.0, 40)])
    return rng.permutation(s)


def test_resample_reproduces_a_linear_function_exactly() -> None:
    rng = np.random.default_rng(5)
    s = _irregular_positions(rng)
    grid = SpatialGrid(0.0, 1.0, 201)
    out = resample(s, 3.0 - 0.25 * s, grid)
    np.testing.assert_allclose(out, 3.0 - 0.25 * grid.positions_mm, atol=1e-9)


def test_resample_reproduces_a_sinusoid_within_discretisation_error() -> None:
    rng = np.random.default_rng(6)
    s = _irregular_positions(rng)
    wavelength = 35.0
    grid = SpatialGrid(0.0, 1.0, 201)
    out = resample(s, np.sin(2 * np.pi * s / wavelength), grid)
    curvature = (2 * np.pi / wavelength) ** 2
    # linear interpolation over ~1 mm between cell means: error <= h^2/8 * max|f''|, doubled as margin
    assert np.max(np.abs(out - np.sin(2 * np.pi * grid.positions_mm / wavelength))) < 2 * curvature / 8


def test_resample_fills_empty_cells_linearly_and_ignores_nan() -> None:
    s = np.array([0.0, 0.0, 10.0, 10.0, 5.0])
    v = np.array([1.0, 1.0, 6.0, 6.0, np.nan])
    grid = SpatialGrid(0.0, 1.0, 11)
    np.testing.assert_allclose(resample(s, v, grid), 1.0 + 0.5 * np.arange(11), atol=1e-12)


def test_resample_averages_within_a_cell() -> None:
    s = np.array([0.0, 1.0, 1.0, 1.0, 2.0])
    v = np.array([0.0, 1.0, 2.0, 3.0, 4.0])  # the mean (2) sits at the cell centre
    np.testing.assert_allclose(resample(s, v, SpatialGrid(0.0, 1.0, 3)), [0.0, 2.0, 4.0])


def test_resample_is_nan_beyond_the_data_and_refuses_no_data() -> None:
    out = resample(np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0, 2.0]), SpatialGrid(0.0, 1.0, 6))
    assert np.isfinite(out[:4]).all()  # one step of extrapolation
    assert np.isnan(out[4:]).all()
    with pytest.raises(SignalError):
        resample(np.array([np.nan, 1.0]), np.array([1.0, np.nan]), SpatialGrid(0.0, 1.0, 3))
