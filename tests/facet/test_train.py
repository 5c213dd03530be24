"""Facet classifier: frame labels from facet planes, training on a tiny simulated Dataset 3, the table."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from spinefuse.errors import ConfigError
from spinefuse.facet.evaluate import facet_table
from spinefuse.facet.train import (
    FACET,
    NON_FACET,
    facet_frame_classes,
    facet_train_config,
    train_facet,
)
from spinefuse.io import FacetPlane, Labels, open_session
from spinefuse.io.manifest import read_manifest
from spinefuse.models.checkpoint import load_state
from spinefuse.models.loading import load_frame_model
from spinefuse.sim.cohort import CohortSpec, simulate_cohort

QUICK = facet_train_config(
    quick=True, input_size=(32, 32), max_frames_per_class=100, batch_size=16, threads=1
)
"""`--quick` (ResNet18, random init, 3 epochs, lr ×0.1 after 2) at 32×32 px, ≤ 100 frames a class, batch 16"""


@pytest.fixture(scope="module")
def cohort(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """5 simulated subjects × 5 sweeps: 3 train, 1 val, 1 test (10 facet planes)."""
    out = tmp_path_factory.mktemp("d3")
    return simulate_cohort(out, spec=CohortSpec(datasets=(3,), subjects={3: 5}), frame_size=(48, 36), seed=2)


def test_facet_frames_lie_within_the_margin_of_a_plane(cohort: Path) -> None:
    session = open_session(read_manifest(cohort).sessions[0].path)
    assert session.labels is not None and session.frames is not None and session.pose is not None
    from spinefuse.signals.grid import fit_spine_axis, position_along_mm

    position = position_along_mm(fit_spine_axis(session.pose), session.pose, session.frames.t_ns)
    planes = np.array([f.position_mm for f in session.labels.facets], dtype=float)
    d = np.min(np.abs(position[:, None] - planes[None, :]), axis=1)
    classes = facet_frame_classes(session, session.labels)
    assert np.array_equal(classes == FACET, d <= 2.0)
    assert np.array_equal(classes == NON_FACET, d > 6.0)
    assert np.all(classes[(d > 2.0) & (d <= 6.0)] == -1)
    # 2 planes, ±2 mm at 5 mm/s and 30 fps: about 24 frames each
    assert 36 <= int(np.sum(classes == FACET)) <= 64
    # labels that give only the time of each plane place it where the probe was then
    timed = Labels(facets=tuple(FacetPlane(f.level, f.side, t_ns=f.t_ns) for f in session.labels.facets))
    agree = np.mean(facet_frame_classes(session, timed) == classes)
    assert agree > 0.97
    with pytest.raises(ConfigError, match="facet margins"):
        facet_frame_classes(session, session.labels, facet_margin_mm=3.0, non_facet_margin_mm=1.0)


def test_imagenet_mode_needs_weights(cohort: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="ImageNet weights"):
        train_facet(cohort, tmp_path, replace(QUICK, mode="finetune"))


def test_training_beats_chance_and_writes_a_consistent_table(cohort: Path, tmp_path: Path) -> None:
    out = tmp_path / "facet"
    result = train_facet(cohort, out, QUICK)
    # the checkpoint: a facet classifier the scorer loads for its 'facet' class
    state, sidecar = load_state(out / "facet.safetensors")
    assert sidecar["kind"] == "facet-classifier" and sidecar["classes"] == ["non-facet", "facet"]
    assert result.run.checkpoint == out / "run-facet2mm-nonfacet6mm" / "best.safetensors"
    best, _ = load_state(result.run.checkpoint)  # the weights of the epoch chosen on val
    assert state.keys() == best.keys() and all(bool((state[k] == best[k]).all()) for k in state)
    assert sidecar["metrics"]["best_epoch"] == result.run.best_epoch
    assert sidecar["training"]["config"]["mode"] == "random"
    assert sidecar["training"]["train_subjects"] == ["D3-S01", "D3-S04", "D3-S05"]
    assert sidecar["training"]["val_subjects"] == ["D3-S02"]
    assert sidecar["training"]["train_frames"] == {"non-facet": 100, "facet": 100}
    assert load_frame_model(result.checkpoint, positive_class="facet").positive_index == 1
    # the table: every test plane once, counts and means recomputed from the detections
    doc = json.loads((out / "facets.json").read_text())
    assert doc["simulated"] is True and doc["subjects"]["d3-test"] == ["D3-S03"]
    errors = [d["error_mm"] for d in doc["detections"]]
    assert len(errors) == 10 and {d["side"] for d in doc["detections"]} == {"left", "right"}
    for d in doc["detections"]:
        assert d["error_mm"] == pytest.approx(abs(d["detected_mm"] - d["labelled_mm"]), abs=1e-9)
    assert doc["table"] == facet_table(errors).to_dict()
    assert doc["table"]["within"] == sum(e < 5.0 for e in errors)
    text = (out / "facets.md").read_text()
    assert "SIMULATED" in text
    for name, group, paper in (
        ("within", [e for e in errors if e < 5.0], "37/40 | 2.08 ± 2.63"),
        ("beyond", [e for e in errors if e >= 5.0], "3/40 | 8.43 ± 8.98"),
    ):  # our planes and errors, recomputed from the detections, beside the paper's
        ours = f"{np.mean(group):.2f} ± {np.std(group):.2f}" if group else "–"
        assert f"| {name} 5 mm | {len(group)}/10 | {ours} | {paper} |" in text, name
    assert not list(out.glob(".*.partial"))
    # learned something: better than the chance detector (random frame probabilities, same plane picking)
    # on the same sweeps: ~21 % of planes within 5 mm, mean error ~12 mm. Training seeds 0–4 gave 6–9 of
    # 10 within, mean 2.1–5.8 mm, test frame accuracy 0.69–0.83
    chance_share = result.chance.within / result.chance.n
    assert 0.1 < chance_share < 0.35 and result.chance_mean_error_mm > 9.0
    assert result.table.within / result.table.n >= 2 * chance_share, doc["table"]
    assert result.mean_error_mm < 0.6 * result.chance_mean_error_mm, doc["detections"]
    assert result.test_frames["accuracy"] > 0.6  # class-balanced facet / non-facet test frames (chance 0.5)
