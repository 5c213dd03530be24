"""Scan until a level is committed online, stop over it, sweep there (`capture_at_level`) on the simulated
robot with the shipped bundle; a target the scan never reaches ends it with the reason."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from spinefuse.errors import ConfigError, SignalError
from spinefuse.fusion.bundle import load_bundle
from spinefuse.fusion.streaming import CommittedLevel, Run
from spinefuse.io import open_session
from spinefuse.io.validate import validate_recording
from spinefuse.models import SHIPPED_BUNDLE
from spinefuse.replay import ReplayUpdate
from spinefuse.robot import SimBackend, SimBackendConfig
from spinefuse.robot.online import TargetWatcher, level_after_the_scan
from spinefuse.robot.target import capture_at_level


def _sim(seed: int) -> SimBackend:
    """A simulated robot over a BMI-24 subject, frames at the shipped bundle's size."""
    return SimBackend.for_bmi(
        24.0, seed=seed, config=SimBackendConfig(frame_size=(128, 96), home_clearance_mm=15.0)
    )


def test_the_robot_stops_over_the_level_found_online_and_sweeps_there(
    protocol_for: Any, tmp_path: Path
) -> None:
    sim = _sim(4)
    protocol = protocol_for(sim, length_mm=float(round(sim.scan_length_mm)))
    result = capture_at_level(
        sim,
        protocol,
        None,
        tmp_path / "scan.mcap",
        tmp_path / "sweep.mcap",
        SHIPPED_BUNDLE,
        "L3",
        report_dir=tmp_path / "report",
    )
    assert result.method == "Fusion" and result.level == "L3"
    assert [c.level for c in result.committed] == ["L5", "L4", "L3"]  # nothing past the target named
    scan = open_session(result.scan_path)
    assert scan.labels is not None and validate_recording(result.scan_path).ok
    l3 = next(s for s in scan.labels.levels if s.level == "L3")
    assert l3.start_mm is not None and l3.end_mm is not None
    # the scan ended once L3 was passed and committed, well short of the planned line
    assert l3.end_mm < result.scan_end_mm < l3.end_mm + 25.0 < protocol.length_mm - 40.0
    assert scan.metadata["extra"]["measured"]["stopped_early"] is True
    online = scan.metadata["extra"]["online"]
    assert online["outcome"] == "found" and online["level"]["level"] == "L3"
    # the probe stopped over L3's centre: within 5 mm of the simulator's labelled centre
    assert result.labelled_centre_mm == pytest.approx((l3.start_mm + l3.end_mm) / 2)
    assert result.stop_error_mm is not None and abs(result.stop_error_mm) < 5.0
    assert abs(result.stopped_mm - result.centre_mm) < 1.0
    assert (tmp_path / "report" / "report.html").is_file()
    assert validate_recording(result.sweep_path).ok
    sweep = open_session(result.sweep_path)
    assert sweep.metadata["extra"]["target"]["level"] == "L3"
    assert sweep.pose is not None and sweep.labels is not None
    # the sweep crosses the spine through the stop: its closest pose lies within 2 mm of it (in x, y)
    offsets = np.linalg.norm(sweep.pose.position_m[:, :2] - np.array(result.position_base_m)[:2], axis=1)
    assert offsets.min() < 2e-3
    assert {f.level for f in sweep.labels.facets} == {"L3"}


def test_a_target_the_scan_never_reaches_ends_it_with_the_reason(protocol_for: Any, tmp_path: Path) -> None:
    sim = _sim(4)
    protocol = protocol_for(sim, length_mm=90.0)
    with pytest.raises(SignalError, match=r"L1 was not committed by the end of the scan at 9\d mm"):
        capture_at_level(
            sim, protocol, None, tmp_path / "scan.mcap", tmp_path / "sweep.mcap", SHIPPED_BUNDLE, "L1"
        )
    assert (tmp_path / "scan.mcap").is_file() and not (tmp_path / "sweep.mcap").exists()
    meta = open_session(tmp_path / "scan.mcap").metadata
    assert meta["extra"]["online"]["outcome"] == "not reached"
    assert meta["extra"]["measured"]["stopped_early"] is False
    assert sim.state().contact_force_n < 0.5  # lifted off the skin


def _update(*levels: str) -> ReplayUpdate:
    committed = tuple(
        CommittedLevel(name, 30.0 + 35 * k, 50.0 + 35 * k, 0.9, 3.0 + k, 60.0 + 35 * k)
        for k, name in enumerate(levels)
    )
    return ReplayUpdate(5.0, 100, "Fusion", {}, 0.01, committed=committed)


def test_the_watcher_decides_on_the_committed_levels(tiny_bundle: Path) -> None:
    bundle = load_bundle(tiny_bundle)
    watcher = TargetWatcher(bundle, "L4", {})
    watcher._judge(_update("L5"))
    assert watcher.outcome == "scanning" and watcher.found is None
    watcher._judge(_update("L5", "L4"))
    assert watcher.outcome == "found" and watcher.found is not None and watcher.found.centre_mm == 75.0
    # a scan whose first committed level lies past the target cannot reach it: it ends at once
    late = TargetWatcher(bundle, "L5", {})
    late._judge(_update("L4"))
    assert late.outcome == "before the start" and "L5 lies before where the scan started" in late.reason
    assert late.should_stop()
    with pytest.raises(ConfigError, match="target"):
        TargetWatcher(bundle, "T12", {})


def test_a_target_found_only_by_the_whole_scan_s_decode_is_taken_from_the_last_update() -> None:
    last = replace(
        _update("L5", "L4"),
        probe_mm=230.0,
        runs=(
            Run("L5", 30.0, 50.0, 0.9),
            Run("L4", 65.0, 85.0, 0.9),
            Run("L3", 100.0, 129.0, 0.78),  # too long and too unsure to commit online
            Run("L2", 140.0, 160.0, 0.45),
        ),
    )
    found = level_after_the_scan(last, "L3", abstain_below=0.5)
    assert found is not None and found[:4] == ("L3", 100.0, 129.0, 0.78)
    assert found.committed_probe_mm == 230.0 and found.committed_t_s == 5.0
    assert level_after_the_scan(last, "L2", abstain_below=0.5) is None  # analyze abstains on it
    assert level_after_the_scan(last, "L1", abstain_below=0.5) is None  # not decoded at all
    # a decoded run lying inside the levels committed during the scan is not taken
    assert level_after_the_scan(replace(last, runs=(Run("L3", 70.0, 80.0, 0.9),)), "L3", 0.5) is None
    # the runs after the last committed level are counted on from it, as the stream names them ...
    shifted = replace(last, runs=(*last.runs[:2], Run("L2", 100.0, 121.0, 0.8), Run("L1", 140.0, 160.0, 0.7)))
    counted = level_after_the_scan(shifted, "L2", abstain_below=0.5)
    assert counted is not None and counted[:4] == ("L2", 140.0, 160.0, 0.7)
    assert level_after_the_scan(shifted, "L1", abstain_below=0.5) is None  # no third run after L4
    # ... or, where the stream reads the decode's names, by name
    named = level_after_the_scan(shifted, "L2", abstain_below=0.5, by_order=False)
    assert named is not None and named[:3] == ("L2", 100.0, 121.0)
