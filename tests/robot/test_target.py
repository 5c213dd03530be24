"""Scan, locate a level with `analyze`, go there and sweep (`capture_at_level`) on the simulated robot."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import spinefuse.analyze as analyze_module
from spinefuse.errors import SignalError
from spinefuse.io import open_session
from spinefuse.io.validate import validate_recording
from spinefuse.levels.scheme import lumbar_extents
from spinefuse.results import LevelResult
from spinefuse.robot.target import capture_at_level


def _with_fusion_levels(monkeypatch: pytest.MonkeyPatch, levels: str) -> None:
    """Let the real analysis run, then make fusion predict exactly `levels` at their labelled centres."""
    real = analyze_module.analyze_session

    def patched(*args: Any, **kwargs: Any) -> Any:
        analysis = real(*args, **kwargs)
        pose = open_session(analysis.source).pose
        assert pose is not None and analysis.labels is not None
        from spinefuse.signals.grid import position_along_mm

        s = position_along_mm(analysis.signals.axis, pose, pose.t_ns)
        chosen = []
        for name, start, end in lumbar_extents(analysis.labels):
            if name in levels:
                centre = (start + end) / 2
                p = pose.position_m[int(np.argmin(np.abs(s - centre)))]
                chosen.append(LevelResult(name, start, end, centre, 0.9, 1, tuple(map(float, p)), None))  # type: ignore[arg-type]
        fusion = replace(analysis.methods["fusion"], levels=tuple(chosen))
        return replace(analysis, methods={**analysis.methods, "fusion": fusion})

    monkeypatch.setattr(analyze_module, "analyze_session", patched)


def test_sweep_is_recorded_over_the_found_level(
    make_sim: Any, protocol_for: Any, tiny_bundle: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _with_fusion_levels(monkeypatch, "L3")
    sim = make_sim(seed=4)
    protocol = protocol_for(sim, length_mm=float(round(sim.scan_length_mm)))
    result = capture_at_level(
        sim,
        protocol,
        None,
        tmp_path / "scan.mcap",
        tmp_path / "sweep.mcap",
        tiny_bundle,
        "L3",
        report_dir=tmp_path / "report",
    )
    assert result.method == "Fusion" and result.level == "L3"
    assert (tmp_path / "report" / "report.html").is_file()
    assert validate_recording(result.sweep_path).ok
    sweep = open_session(result.sweep_path)
    assert sweep.metadata["extra"]["target"]["level"] == "L3"
    assert sweep.pose is not None and sweep.labels is not None
    # the sweep crosses the spine through the target: its closest pose lies within 2 mm of it (in x, y)
    offsets = np.linalg.norm(sweep.pose.position_m[:, :2] - np.array(result.position_base_m)[:2], axis=1)
    assert offsets.min() < 2e-3
    assert {f.level for f in sweep.labels.facets} == {"L3"}


def test_no_sweep_when_the_level_is_not_found(
    make_sim: Any, protocol_for: Any, tiny_bundle: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _with_fusion_levels(monkeypatch, "")
    monkeypatch.setattr(
        analyze_module,
        "analyze_session",
        _none_found(analyze_module.analyze_session),
    )
    sim = make_sim(seed=4)
    protocol = protocol_for(sim, length_mm=80.0)
    with pytest.raises(SignalError, match="L2 was not found"):
        capture_at_level(
            sim, protocol, None, tmp_path / "scan.mcap", tmp_path / "sweep.mcap", tiny_bundle, "L2"
        )
    assert (tmp_path / "scan.mcap").is_file() and not (tmp_path / "sweep.mcap").exists()


def _none_found(inner: Any) -> Any:
    def patched(*args: Any, **kwargs: Any) -> Any:
        analysis = inner(*args, **kwargs)
        return replace(analysis, methods={v: replace(m, levels=()) for v, m in analysis.methods.items()})

    return patched
