"""The filter config of the force signal: cut-offs, domain, gaps, robustness, and the named presets.

`drift_cutoff` and `lowpass_cutoff` follow the semantics of `signals.filters` (shared with the ultrasound
signal); `signals.force` runs them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from ..checks import check_option
from ..config import Config
from ..errors import ConfigError
from ..paper import AUTHORS_FORCE_FILTER, AUTHORS_PAIRING_RATE_HZ, FORCE_FILTER
from .contact import SteadyContactConfig
from .filters import FilterDomain, check_filter_settings, cutoff_unit


@dataclass(frozen=True)
class ForceFilterConfig(Config):
    """How the force signal is filtered. Presets: `paper`, `paper-causal`, `authors-code`, `spatial`.

    `drift_cutoff` and `lowpass_cutoff` are in Hz for `domain='time'` and in cycles/mm for
    `domain='space'`; with `normalised=True` they are fractions of a Nyquist frequency (`butter`'s Wn):
    for 'time', of the wrench's own (uniformly resampled) rate, so Wn = 0.05 at 500 Hz is 12.5 Hz; for
    'space', of an equally spaced position grid with as many points as the recording has samples at
    `pairing_rate_hz` (the wrench's own sample count when None), i.e. step = scanned range / (n − 1).
    Recorded with tuples as lists and its `cutoff_unit`.
    """

    DICT_EXTRA: ClassVar[tuple[str, ...]] = ("cutoff_unit",)
    DICT_LISTS: ClassVar[bool] = True

    name: str = "paper"
    domain: FilterDomain = "time"
    drift_cutoff: float = FORCE_FILTER.drift_cutoff
    """Cut-off of the low-pass whose output is subtracted as drift [Hz | cycles/mm | × Nyquist]."""
    lowpass_cutoff: float = FORCE_FILTER.lowpass_cutoff
    """Cut-off of the smoothing low-pass [Hz | cycles/mm | × Nyquist]."""
    order: int = FORCE_FILTER.order
    zero_phase: bool = True
    """True: `sosfiltfilt` (offline, no shift, −6 dB at the cut-off); False: causal `sosfilt` (−3 dB, lag)."""
    normalised: bool = False
    pairing_rate_hz: float | None = None
    """For normalised spatial cut-offs: the rate [Hz] whose sample count sets the grid the Wn refer to."""
    max_bridge_s: float = 0.5
    """Wrench holes up to this long [s] are bridged by interpolation; longer ones are masked."""
    selection_band_mm: tuple[float, float] = (15.0, 80.0)
    """Spatial band [mm, wavelengths] in which force components are compared when the frame is in doubt,
    and in which the force convention's lag evidence is measured."""
    robust: bool = True
    """True: single spikes removed, the transients outside the steady-contact phase held at the phase's
    end values before filtering, normalisation by the `percentiles` of the steady phase, clipped to [0, 1].
    False: min-max normalisation over the whole grid, nothing removed (what the paper's text describes)."""
    percentiles: tuple[float, float] = (1.0, 99.0)
    """Robust normalisation: these percentiles [%] of the filtered force over the steady phase map to 0, 1."""
    despike_sigma: float | None = 5.0
    """Robust: a sample further than this many robust standard deviations (1.4826 × MAD) from the median of
    its `despike_window_s` neighbourhood is a spike and replaced by that median; None: no despiking."""
    despike_window_s: float = 0.1
    """Window [s] of the spike detector (at least 5 samples)."""
    steady: SteadyContactConfig = field(default_factory=SteadyContactConfig)
    """How the steady-contact phase is found (`signals.contact`)."""
    note: str = ""

    PRESETS: ClassVar[tuple[str, ...]] = ("paper", "paper-causal", "authors-code", "spatial")

    def __post_init__(self) -> None:
        check_filter_settings(
            "force",
            self.domain,
            self.normalised,
            self.order,
            drift_cutoff=self.drift_cutoff,
            lowpass_cutoff=self.lowpass_cutoff,
        )
        lo, hi = self.percentiles
        if not 0.0 <= lo < hi <= 100.0:
            raise ConfigError(f"force percentiles must be 0 <= low < high <= 100, got {lo}, {hi}")
        if self.despike_sigma is not None and not self.despike_sigma > 0:
            raise ConfigError(f"force despike_sigma must be positive or None, got {self.despike_sigma!r}")
        if not self.despike_window_s > 0:
            raise ConfigError(f"force despike_window_s must be positive, got {self.despike_window_s!r}")

    @property
    def cutoff_unit(self) -> str:
        return cutoff_unit(self.domain, self.normalised)

    @classmethod
    def preset(cls, name: str) -> ForceFilterConfig:
        """A named preset (see the module docstring and each preset's `note`)."""
        check_option("force filter preset", name, cls.PRESETS)
        if name == "paper":
            return cls(
                name="paper",
                note="Paper: drift = 2nd-order Butterworth low-pass 0.05 Hz, subtracted; low-pass 0.3 Hz; "
                "applied zero-phase offline (the paper does not say; a causal filter would shift the force "
                "by ~0.75 s, a speed-dependent distance along the spine).",
            )
        if name == "paper-causal":
            return cls(
                name="paper-causal",
                zero_phase=False,
                note="The paper's cut-offs applied causally (sosfilt), as an online system would.",
            )
        if name == "authors-code":
            return cls(
                name="authors-code",
                domain="space",
                drift_cutoff=AUTHORS_FORCE_FILTER.drift_cutoff,
                lowpass_cutoff=AUTHORS_FORCE_FILTER.lowpass_cutoff,
                order=AUTHORS_FORCE_FILTER.order,
                normalised=AUTHORS_FORCE_FILTER.normalised,
                pairing_rate_hz=AUTHORS_PAIRING_RATE_HZ,
                note="mariatirindelli/FacetJointNavigation: force paired with the 30 fps image stream, "
                "interpolated on an equally spaced position grid with as many points as samples, then "
                "butter(2, Wn) + filtfilt with Wn = 0.01 (drift, subtracted) and 0.05 (smoothing) of that "
                "grid's Nyquist.",
            )
        return cls(
            name="spatial",
            domain="space",
            drift_cutoff=1.0 / 150.0,
            lowpass_cutoff=1.0 / 15.0,
            note="Cut-offs fixed along the spine, so speed does not move them: levels are 30-45 mm "
            "apart (1/45-1/30 cycles/mm); the 1/150 cycles/mm drift high-pass keeps >= 0.99 of the "
            "level fundamental, the 1/15 cycles/mm low-pass >= 0.94 of it and some of the "
            "spinous-process flank shape (15-22 mm extents) while removing what is shorter.",
        )
