"""The force filter config: its presets and their record."""

from __future__ import annotations

import pytest

from spinefuse.errors import ConfigError
from spinefuse.signals.force_config import ForceFilterConfig


def test_presets_and_their_record() -> None:
    paper = ForceFilterConfig.preset("paper")
    assert (paper.domain, paper.drift_cutoff, paper.lowpass_cutoff, paper.order) == ("time", 0.05, 0.3, 2)
    assert paper.zero_phase
    assert not ForceFilterConfig.preset("paper-causal").zero_phase
    authors = ForceFilterConfig.preset("authors-code")
    assert (authors.drift_cutoff, authors.lowpass_cutoff, authors.normalised) == (0.01, 0.05, True)
    spatial = ForceFilterConfig.preset("spatial")
    assert spatial.domain == "space"
    assert spatial.drift_cutoff < 1 / 45 and spatial.lowpass_cutoff > 1 / 30  # passes the level band
    record = authors.to_dict()
    assert record["name"] == "authors-code" and record["cutoff_unit"] == "fraction of Nyquist"
    with pytest.raises(ConfigError, match="unknown force filter preset"):
        ForceFilterConfig.preset("nope")
    with pytest.raises(ConfigError):
        ForceFilterConfig(normalised=True, drift_cutoff=0.01, lowpass_cutoff=1.5)
    with pytest.raises(ConfigError):
        ForceFilterConfig(domain="frequency")  # type: ignore[arg-type]
