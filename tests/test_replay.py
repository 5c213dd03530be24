"""`replay_session`: causal online updates, latency measured, the final result equal to offline."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from spinefuse.analyze import AnalyzeOptions
from spinefuse.errors import ConfigError
from spinefuse.fusion.bundle import load_bundle
from spinefuse.io import open_session
from spinefuse.replay import FINAL_TOLERANCE_MM, ReplayOptions, replay_session
from spinefuse.signals.quality import SignalCheckConfig
from spinefuse_cli.main import app

OFF = SignalCheckConfig.preset("off")


class FakeClock:
    """A clock that only moves when the replay sleeps or 'computes' (1 ms per reading)."""

    def __init__(self) -> None:
        self.now = 0.0
        self.slept = 0.0

    def __call__(self) -> float:
        self.now += 1e-3
        return self.now

    def sleep(self, seconds: float) -> None:
        self.slept += seconds
        self.now += seconds


def test_online_updates_see_only_the_past_and_end_as_offline(
    labelled_session: Path, tiny_bundle: Path
) -> None:
    bundle = load_bundle(tiny_bundle)
    clock = FakeClock()
    result = replay_session(
        labelled_session,
        bundle,
        # the tiny bundle's weak CNN may fail the signal check, which this test is not about
        ReplayOptions(rate=1.0, update_every_s=2.0, analyze=AnalyzeOptions(reliance=False, signal_check=OFF)),
        clock=clock,
        sleep=clock.sleep,
    )
    # paced at acquisition rate: the replay waited for the frames (nearly the whole stream's duration)
    assert clock.slept > 0.8 * result.duration_s and result.wall_s >= result.duration_s
    times = [u.t_s for u in result.updates]
    assert times == sorted(times) and times[0] >= 2.0 and len(times) >= int(result.duration_s / 2.0)
    frames = [u.frames for u in result.updates]
    session = open_session(labelled_session)
    assert session.frames is not None
    assert frames == sorted(frames) and frames[-1] == len(session.frames)  # the last update sees every frame
    # each scored frame: every 3rd (default stride); the fake clock makes latency a few 1 ms ticks, but
    # the frames of the first `region_after_s` wait for the image region to be decided (then in order)
    lat = result.frame_latency_ms
    assert lat.size >= frames[-1] // 3 and np.all(lat > 0)
    waited = lat > 50
    assert waited.sum() <= 3.1 * 30 / 3 and np.all(waited[: int(waited.sum())])  # 3 s of 30 fps, every 3rd
    assert np.all(lat[waited] < 3200) and np.all(lat[~waited] < 50)
    assert result.same_levels and result.agrees_with_offline
    assert result.max_centre_difference_mm is None or result.max_centre_difference_mm <= FINAL_TOLERANCE_MM
    for variant, method in result.offline.items():
        online = result.final[variant]
        assert method.localisation is not None and online.localisation is not None
        assert np.mean(method.localisation.classes == online.localisation.classes) > 0.99, variant
    doc = result.to_dict()
    assert doc["keeps_up"] == (result.busy_s < result.duration_s) and doc["agrees_with_offline"]


def test_early_updates_report_what_is_missing(labelled_session: Path, tiny_bundle: Path) -> None:
    clock = FakeClock()
    result = replay_session(
        labelled_session,
        load_bundle(tiny_bundle),
        ReplayOptions(rate=0.0, update_every_s=0.5),
        clock=clock,
        sleep=clock.sleep,
    )
    assert clock.slept == 0.0
    first = result.updates[0]
    assert first.t_s < 0.6 and (first.note or first.levels_mm == {})


def test_bad_options_and_cli(labelled_session: Path, tiny_bundle: Path) -> None:
    with pytest.raises(ConfigError, match="rate"):
        ReplayOptions(rate=-1.0)
    with pytest.raises(ConfigError, match="update interval"):
        ReplayOptions(update_every_s=0.0)
    runner = CliRunner()
    ok = runner.invoke(app, ["replay", str(labelled_session), "--rate", "0", "--models", str(tiny_bundle)])
    assert ok.exit_code == 0, ok.output
    assert "offline analyze" in ok.output and "frame latency p50" in ok.output
    bad = runner.invoke(app, ["replay", str(labelled_session), "--rate", "-2", "--models", str(tiny_bundle)])
    assert bad.exit_code == 1 and bad.output.count("Error:") == 1


def test_json_gives_probe_committed_and_pending_per_update(labelled_session: Path, tiny_bundle: Path) -> None:
    import json

    runner = CliRunner()
    out = runner.invoke(
        app,
        [
            *("replay", str(labelled_session), "--rate", "0", "--update-every", "0.5", "--json"),
            *("--models", str(tiny_bundle)),
        ],
    )
    assert out.exit_code == 0, out.output
    doc = json.loads(out.stdout)
    updates = doc["updates"]
    assert len(updates) >= 2 and doc["update_compute_ms"]["p50_ms"] > 0
    levels = ("L5", "L4", "L3", "L2", "L1")
    for u in updates:
        assert {"t_s", "probe_mm", "committed", "pending", "levels_mm", "runs", "fallback"} <= u.keys()
        names = [c["level"] for c in u["committed"]]
        if names:  # consecutive levels in anatomical order
            first = levels.index(names[0])
            assert names == list(levels[first : first + len(names)])
        for c in u["committed"]:  # never ahead of the probe
            assert c["end_mm"] <= u["probe_mm"] and c["committed_probe_mm"] <= u["probe_mm"] + 1e-9
        if names and names[-1] != "L1":
            assert u["pending"] == levels[levels.index(names[-1]) + 1]


def test_letterboxed_frames_are_prepared_online_as_offline(tmp_path: Path, tiny_bundle: Path) -> None:
    """A grabber capture beside a side panel: the online pipeline crops the frames to the image region it
    decided from the first seconds, the one `analyze` finds on the whole stream, so the end is offline's."""
    from spinefuse.sim.anatomy import sample_subject
    from spinefuse.sim.display import DisplayConfig
    from spinefuse.sim.session import SimulationConfig, simulate_session

    path = tmp_path / "boxed.mcap"
    config = SimulationConfig(frame_size=(96, 72), display=DisplayConfig(image_box=(0.3, 0.0, 1.0, 1.0)))
    simulate_session(sample_subject(np.random.default_rng(8), "S-box"), path, config=config, seed=8)
    options = ReplayOptions(
        rate=0.0, update_every_s=1.0, analyze=AnalyzeOptions(reliance=False, signal_check=OFF)
    )
    result = replay_session(path, load_bundle(tiny_bundle), options)
    assert result.region is not None and result.region["applied"]
    assert result.region["cols"][0] >= 0.3 * 96 - 3 and result.region["cols"][1] == 96  # the panel is cut off
    assert not result.region_rescored and result.agrees_with_offline
    assert result.to_dict()["region"] == result.region
