"""Both signals of a session, and what is reported when a stream is missing."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from spinefuse.errors import SignalError
from spinefuse.fusion.bundle import load_bundle
from spinefuse.io import open_session
from spinefuse.signals.session import session_signals
from spinefuse.signals.settings import SignalSettings


def test_both_signals_on_one_grid(labelled_session: Path, tiny_bundle: Path) -> None:
    bundle = load_bundle(tiny_bundle)
    signals = session_signals(open_session(labelled_session), bundle.frame_model, bundle.settings)
    assert signals.missing == {}
    assert signals.force is not None and signals.us is not None
    assert signals.force.grid is signals.grid and len(signals.us) == signals.grid.n
    assert signals.us.source == "frames" and signals.us.config["name"] == "spatial"
    assert np.nanmin(signals.force.values) == 0.0 and np.nanmax(signals.force.values) == 1.0
    assert set(signals.timings_s) == {"force_signal", "frame_scoring", "us_signal"}
    # the simulator's frames are all image: the region is the whole frame, the CNN reads them unchanged
    region = signals.frame_region
    assert region is not None and not region.applied and region.overlay is None
    assert signals.us.config["frame_region"] == region.to_dict()
    assert region.rows == (0, region.frame_shape[0]) and region.cols == (0, region.frame_shape[1])


def test_missing_streams_are_named_not_fatal(labelled_session: Path, tiny_bundle: Path) -> None:
    session = open_session(labelled_session)
    bundle = load_bundle(tiny_bundle)
    no_force = session_signals(replace(session, wrench=None), bundle.frame_model)
    assert no_force.force is None and "no wrench" in no_force.missing["force"]
    assert no_force.us is not None
    no_model = session_signals(session, None, SignalSettings())
    assert no_model.us is None and "no frame CNN" in no_model.missing["us"]
    no_frames = session_signals(replace(session, frames=None), bundle.frame_model)
    assert "no ultrasound frames" in no_frames.missing["us"] and no_frames.force is not None
    with pytest.raises(SignalError, match="no probe pose"):
        session_signals(replace(session, pose=None), None)
