"""`train adapt`: force pseudo-labels → a fine-tuned frame CNN kept only when validation prefers it;
refused with the reason when the force is not informative; resumable and atomic like `train bundle`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from spinefuse.errors import ConfigError
from spinefuse.fusion.bundle import load_bundle
from spinefuse.io import open_session
from spinefuse.io.writer import SessionWriter
from spinefuse.models import SHIPPED_BUNDLE
from spinefuse.models.checkpoint import file_sha256
from spinefuse.sim.cohort import CohortSpec, simulate_cohort
from spinefuse.train.adapt.choice import CANDIDATES, choose
from spinefuse.train.adapt.config import AdaptConfig
from spinefuse.train.adapt.run import adapt_bundle
from spinefuse_cli.main import app

TINY = AdaptConfig(epochs=2, localiser_epochs=2, max_frames_per_class=60, seed=1)


@pytest.fixture(scope="module")
def scans(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Three simulated subjects, one scan each; their labels are never read by `train adapt`."""
    spec = CohortSpec(datasets=(2,), subjects={2: 3}, setpoints_n=(15.0,), speeds_mm_s=(20.0,))
    manifest = simulate_cohort(tmp_path_factory.mktemp("lab"), spec=spec, seed=7, frame_size=(48, 36))
    return sorted(manifest.parent.rglob("*.mcap"))


def _flat_force(source: Path, target: Path) -> Path:
    """`source` with its wrench replaced by a steady 15 N push (no vertebral pattern) and no labels."""
    session = open_session(source)
    assert session.pose is not None and session.wrench is not None and session.frames is not None
    meta = dict(session.metadata)
    t = session.wrench.t_ns
    noise = np.random.default_rng(0).normal(0.0, 0.02, (len(t), 3))
    force = np.array([0.0, 0.0, 15.0]) + noise
    with SessionWriter(target, metadata=meta) as writer:
        writer.write_pose(session.pose.t_ns, session.pose.position_m, session.pose.orientation_xyzw)
        writer.write_wrench(t, force, np.zeros((len(t), 3)))
        writer.write_frames((f.t_ns, np.asarray(f.image)) for f in session.frames)
    return target


def test_refused_with_the_reason_when_force_is_not_informative(scans: list[Path], tmp_path: Path) -> None:
    flat = [_flat_force(p, tmp_path / f"flat{i}.mcap") for i, p in enumerate(scans[:2])]
    out = tmp_path / "adapted"
    with pytest.raises(ConfigError) as info:
        adapt_bundle(SHIPPED_BUNDLE, flat, out, TINY)
    text = str(info.value)
    assert "0 of 2 recording(s) give force pseudo-labels" in text
    assert text.count("force signal check failed") == 2 and str(flat[0]) in text
    assert not out.exists() and not (tmp_path / ".adapted.building").exists()
    result = CliRunner().invoke(
        app, ["train", "adapt", str(SHIPPED_BUNDLE), *map(str, flat), "--out", str(out)]
    )
    assert result.exit_code == 1 and "force is not informative" in result.output


def test_refuses_an_out_folder_that_is_not_a_bundle(scans: list[Path], tmp_path: Path) -> None:
    out = tmp_path / "important"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    with pytest.raises(ConfigError, match="not a spinefuse model bundle"):
        adapt_bundle(SHIPPED_BUNDLE, scans, out, TINY)
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


def test_adapts_validates_records_and_resumes(scans: list[Path], tmp_path: Path) -> None:
    out = tmp_path / "lab-models"

    class StopTrainingError(Exception):
        pass

    def interrupting(stage: str, done: int, total: int) -> None:
        if stage.startswith("fine-tuning the frame CNN"):
            raise StopTrainingError

    with pytest.raises(StopTrainingError):
        adapt_bundle(SHIPPED_BUNDLE, scans, out, TINY, progress=interrupting)
    work = tmp_path / ".lab-models.building"
    stages = json.loads((work / "stages.json").read_text())["stages"]
    assert set(stages) == {"pseudo_labels"} and not out.exists()

    rerun: list[str] = []
    path = adapt_bundle(SHIPPED_BUNDLE, scans, out, TINY, progress=lambda s, d, t: rerun.append(s))
    assert not any(s.startswith("force pseudo-labels") for s in rerun)  # the finished stage is kept
    assert any(s.startswith("fine-tuning the frame CNN") for s in rerun) and not work.exists()

    doc = json.loads(path.read_text())
    trained = doc["trained_on"]
    assert doc["created_by"] == "spinefuse train adapt" and trained["simulated"] is True
    recs = trained["recordings"]
    assert len(recs) == 3 and all(r["reason"] is None for r in recs)
    # the shipped force localiser is right on these simulated scans: 5 levels each, all 5 correct
    assert [len(r["levels"]) for r in recs] == [5, 5, 5]
    assert all(r["own_labels"] == {"levels": 5, "force_correct": 5} for r in recs)
    roles = sorted(r["role"] for r in recs)
    assert roles == ["adapt", "adapt", "validate"] and trained["split_by"] == "subject"
    assert (
        trained["frame_cnn"]["adapt_frames"]["gap"] == trained["frame_cnn"]["adapt_frames"]["vertebra"] == 60
    )
    figures = trained["validation"]["candidates"]
    assert list(figures) == list(CANDIDATES)
    assert all(f["pseudo_levels"] == 5 and f["recordings"] == 1 for f in figures.values())
    chosen = trained["chosen"]
    assert chosen == choose(figures)[0] and trained["validation"]["why"].startswith(chosen)
    shipped = json.loads((SHIPPED_BUNDLE / "bundle.json").read_text())
    assert doc.get("fusion_design") == shipped.get("fusion_design")  # the source's design record, kept

    bundle = load_bundle(out)  # loads and keeps the source's force localiser, fusion and design
    for name in ("force.safetensors", "fusion.safetensors"):
        assert file_sha256(out / name) == file_sha256(SHIPPED_BUNDLE / name)
    cnn_same = file_sha256(out / "frame_cnn.safetensors") == file_sha256(
        SHIPPED_BUNDLE / "frame_cnn.safetensors"
    )
    assert cnn_same == (chosen == "source") and trained["kept"]["frame_cnn"] == (
        "source" if cnn_same else "adapted"
    )
    us_same = file_sha256(out / "us.safetensors") == file_sha256(SHIPPED_BUNDLE / "us.safetensors")
    assert us_same == (chosen != "frame CNN + US localiser")
    assert bundle.trained_ranges == load_bundle(SHIPPED_BUNDLE).trained_ranges
