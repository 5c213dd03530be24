"""The signal settings a level localiser was trained with, kept with its weights and reused at analysis.

A localiser only makes sense on signals made the way its training signals were: the same force and
ultrasound filters and grid step. `SignalSettings` travels in checkpoint sidecars and model bundles.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

from ..checks import check_option
from ..config import Config
from ..errors import ConfigError
from .contact import SteadyContactConfig
from .force_config import ForceFilterConfig
from .ultrasound import UltrasoundFilterConfig

DEFAULT_PRESET = "spatial"
"""Filter preset of the default models: cut-offs fixed in cycles per mm along the spine, so scan speed and
frame rate do not move them (examples/results/filter_presets_simulated.md). The paper's variants stay
presets: `PAPER_PRESET`, and 'paper' (its text values, 0.3 Hz on the time axis, which erase the vertebral
pattern above ~10 mm/s)."""
PAPER_PRESET = "authors-code"
"""What the paper's authors' code runs (see `signals.force_config`): cut-offs as fractions of the Nyquist of
a grid with one point per sample, so the spatial cut-off moves with speed and frame rate. Used to reproduce
the paper's Table IV (`spinefuse reproduce`, `spinefuse train fusion`)."""


_STEADY_FIELDS = {f.name for f in fields(SteadyContactConfig)}


def _from_dict(cls: type[Any], doc: dict[str, Any], what: str) -> Any:
    known = {f.name for f in fields(cls)}
    values = {k: v for k, v in doc.items() if k in known}
    for name in ("selection_band_mm", "percentiles"):
        if name in values:
            values[name] = tuple(values[name])
    try:
        if isinstance(values.get("steady"), dict):
            steady = {k: v for k, v in values["steady"].items() if k in _STEADY_FIELDS}
            for name in ("speed_band", "normal_band"):
                if name in steady:
                    steady[name] = tuple(steady[name])
            values["steady"] = SteadyContactConfig(**steady)
        return cls(**values)
    except (TypeError, ConfigError) as exc:
        raise ConfigError(f"unusable {what} filter settings {doc!r}: {exc}") from exc


@dataclass(frozen=True)
class SignalSettings(Config):
    """Force filter, ultrasound filter and grid step [mm] of the signals along the spine.

    Settings recorded before the robust force signal existed (no `robust` key) load with today's
    defaults (robust on): the filters they name run as recorded, and the normalisation is the robust one.
    """

    force: ForceFilterConfig = field(default_factory=lambda: ForceFilterConfig.preset(DEFAULT_PRESET))
    us: UltrasoundFilterConfig = field(default_factory=lambda: UltrasoundFilterConfig.preset(DEFAULT_PRESET))
    step_mm: float = 1.0

    def __post_init__(self) -> None:
        if not self.step_mm > 0:
            raise ConfigError(f"grid step must be positive, got {self.step_mm!r} mm")

    PRESETS: ClassVar[tuple[str, ...]] = ForceFilterConfig.PRESETS
    """The filter presets both signals have (`paper`, `paper-causal`, `authors-code`, `spatial`)."""

    @classmethod
    def preset(cls, name: str, step_mm: float = 1.0) -> SignalSettings:
        """Both filters from the same named preset (`PRESETS`), on a grid of `step_mm` [mm]."""
        check_option("signal preset", name, cls.PRESETS)
        return cls(ForceFilterConfig.preset(name), UltrasoundFilterConfig.preset(name), step_mm)

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> SignalSettings:
        try:
            return cls(
                _from_dict(ForceFilterConfig, doc["force"], "force"),
                _from_dict(UltrasoundFilterConfig, doc["us"], "ultrasound"),
                float(doc.get("step_mm", 1.0)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"unusable signal settings {doc!r}: {exc}") from exc
