"""Signal settings travel in bundle sidecars: today's round-trip, and settings recorded before the robust
force signal existed still load."""

from __future__ import annotations

import json

import pytest

from spinefuse.errors import ConfigError
from spinefuse.signals.contact import SteadyContactConfig
from spinefuse.signals.force_config import ForceFilterConfig
from spinefuse.signals.settings import SignalSettings


def test_round_trip_keeps_the_robust_settings() -> None:
    force = ForceFilterConfig(
        percentiles=(2.0, 98.0), despike_sigma=None, steady=SteadyContactConfig(speed_band=(0.6, 1.4))
    )
    settings = SignalSettings(force=force)
    doc = json.loads(json.dumps(settings.to_dict()))
    assert doc["force"]["percentiles"] == [2.0, 98.0] and doc["force"]["steady"]["speed_band"] == [0.6, 1.4]
    assert SignalSettings.from_dict(doc) == settings


def test_settings_recorded_before_the_robust_signal_load() -> None:
    old = SignalSettings.preset("authors-code").to_dict()
    for key in ("robust", "percentiles", "despike_sigma", "despike_window_s", "steady"):
        del old["force"][key]
    loaded = SignalSettings.from_dict(old)
    assert loaded.force.name == "authors-code" and loaded.force.drift_cutoff == 0.01
    assert loaded.force.robust and loaded.force.percentiles == (1.0, 99.0)
    legacy = SignalSettings.from_dict(old | {"force": old["force"] | {"robust": False}})
    assert not legacy.force.robust


def test_bad_robust_settings_are_refused() -> None:
    with pytest.raises(ConfigError, match="percentiles"):
        ForceFilterConfig(percentiles=(99.0, 1.0))
    doc = SignalSettings().to_dict()
    doc["force"]["steady"]["normal_band"] = [2.0, 1.0]
    with pytest.raises(ConfigError, match="normal_band"):
        SignalSettings.from_dict(doc)
