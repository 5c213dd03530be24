"""The robust steps of the force signal: the numpy running median is scipy's."""

from __future__ import annotations

import numpy as np

from spinefuse.signals.robust import running_median


def test_running_median_equals_scipys() -> None:
    """`running_median` is ndimage's median_filter (mode 'nearest'), exactly."""
    from scipy.ndimage import median_filter

    rng = np.random.default_rng(5)
    x = rng.normal(size=9001)
    for window in (5, 51):
        assert np.array_equal(running_median(x, window), median_filter(x, size=window, mode="nearest"))
