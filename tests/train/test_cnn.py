"""Frame-CNN training: labels from sessions, subject-level folds, balancing, the study, resume, weights."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from spinefuse.errors import ConfigError
from spinefuse.io import open_session
from spinefuse.io.manifest import read_manifest
from spinefuse.models.checkpoint import load_state, save_tensors
from spinefuse.models.frames import build_frame_model
from spinefuse.sim.cohort import CohortSpec, simulate_cohort
from spinefuse.studies.cnn import cross_validate_fold, inner_split, run_cnn_study, study_folds
from spinefuse.train.cnn import CNNTrainConfig, train_model
from spinefuse.train.data import GAP, VERTEBRA, FrameSet, balanced, frame_classes, load_frames, subject_folds

TINY = CNNTrainConfig(
    mode="random",
    epochs=2,
    lr_step_epochs=1,
    input_size=(32, 32),
    max_frames_per_class=40,
    batch_size=16,
    threads=2,
)


@pytest.fixture(scope="module")
def cohort(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cohort")
    # 5 subjects: 3 train, 1 val, 1 test; 2-fold CV over 4 leaves each fold 2 training subjects (one
    # of them held back to choose the epoch on)
    return simulate_cohort(out, spec=CohortSpec(datasets=(1,), subjects={1: 5}), seed=4, frame_size=(64, 48))


def test_frame_classes_follow_the_labels(cohort: Path) -> None:
    manifest = read_manifest(cohort)
    session = open_session(manifest.sessions[0].path)
    assert session.labels is not None and session.frames is not None
    classes = frame_classes(session, session.labels, margin_mm=1.0)
    t = session.frames.t_ns
    for seg in session.labels.levels:
        assert seg.start_ns is not None and seg.end_ns is not None
        inside = (t > seg.start_ns + 0.1e9) & (t < seg.end_ns - 0.1e9)  # well inside: 2 mm at 20 mm/s
        assert np.all(classes[inside] == VERTEBRA)
    first = session.labels.levels[0]
    assert first.start_ns is not None
    assert np.all(classes[t < first.start_ns] == -1)  # sacrum frames are left out
    assert np.sum(classes == GAP) > 20 and np.sum(classes == VERTEBRA) > 20


def test_subject_folds_are_disjoint_and_complete() -> None:
    subjects = [f"S{i}" for i in range(11)]
    folds = subject_folds(subjects, 5, seed=3)
    assert sorted(s for f in folds for s in f) == sorted(subjects)
    assert sorted(len(f) for f in folds) == [2, 2, 2, 2, 3]
    with pytest.raises(ConfigError, match="needs at least 5 subjects, found 3"):
        subject_folds(subjects[:3], 5, seed=0)


def test_balancing_equalises_the_classes(cohort: Path) -> None:
    frames = load_frames(read_manifest(cohort).sessions, (32, 32))
    assert frames.simulated and frames.images.dtype == np.uint8 and frames.images.shape[1:] == (32, 32)
    even = balanced(frames, seed=0)
    counts = even.counts()
    assert counts["gap"] == counts["vertebra"] == min(frames.counts().values())
    assert balanced(frames, seed=0, max_per_class=25).counts() == {"gap": 25, "vertebra": 25}


def test_study_writes_tables_and_a_loadable_checkpoint(cohort: Path, tmp_path: Path) -> None:
    result = run_cnn_study(
        cohort, tmp_path / "study", architectures=["resnet18"], modes=["random"], folds=2, base=TINY
    )
    accs = result.folds["resnet18"]["random"]
    assert len(accs) == 2 and all(0.0 <= a <= 1.0 for a in accs)
    assert result.test is not None and result.best == ("resnet18", "random")
    (gg, gv), (vg, vv) = result.test["confusion"]
    assert gg + gv == vg + vv == result.test["n"] // 2  # the test frames are class-balanced
    assert result.test["accuracy"] == pytest.approx((gg + vv) / result.test["n"])
    tables = (tmp_path / "study" / "tables.md").read_text()
    ours = f"{np.mean(accs):.3f} ± {np.std(accs):.3f}"  # our folds' accuracy, beside the paper's
    assert "SIMULATED" in tables and f"| resnet18 | {ours} | 0.817 ± 0.118 |" in tables
    (gg, gv), (vg, vv) = result.test["confusion"]
    assert f"| gap | {gg} | {gv} |" in tables and f"| vertebra | {vg} | {vv} |" in tables
    assert f"accuracy {result.test['accuracy']:.3f} (paper: 0.938" in tables
    doc = json.loads((tmp_path / "study" / "study.json").read_text())
    assert doc["simulated"] is True and doc["table_ii"][0]["random"]["folds"] == accs
    details = doc["fold_details"]["resnet18"]["random"]
    assert [d["heldout_accuracy"] for d in details] == accs
    for d in details:  # the epoch is chosen on subjects of the training folds, never on the held-out one
        assert set(d["inner_val"]) and not set(d["inner_val"]) & set(d["heldout"])
        assert not set(d["inner_train"]) & (set(d["inner_val"]) | set(d["heldout"]))
        assert 1 <= d["best_epoch"] <= TINY.epochs
    heldout = [s for d in details for s in d["heldout"]]
    assert sorted(heldout) == sorted(set(heldout)) and not set(heldout) & set(result.test["subjects"])
    assert result.checkpoint is not None
    state, sidecar = load_state(result.checkpoint)
    assert sidecar["architecture"] == "resnet18" and sidecar["classes"] == ["gap", "vertebra"]
    assert sidecar["preprocessing"]["input_size"] == [32, 32]
    assert set(sidecar["training"]["train_subjects"]).isdisjoint(result.test["subjects"])
    model = build_frame_model("resnet18")
    model.load_state_dict(state)


def _synthetic_frames(subjects: int, seed: int, per_class: int = 12, prefix: str = "P") -> FrameSet:
    """Noise frames where vertebra frames carry a bright bar: learnable in a couple of epochs."""
    rng = np.random.default_rng(seed)
    images, classes, names = [], [], []
    for k in range(subjects):
        for cls in (GAP, VERTEBRA):
            for _ in range(per_class):
                img = rng.integers(0, 90, size=(32, 32))
                if cls == VERTEBRA:
                    img[10:14, 4:28] += 150
                images.append(img.astype(np.uint8))
                classes.append(cls)
                names.append(f"{prefix}{k}")
    return FrameSet(np.stack(images), np.array(classes, dtype=np.int64), np.array(names))


def test_the_fold_epoch_is_chosen_without_the_heldout_fold(tmp_path: Path) -> None:
    train = _synthetic_frames(4, seed=1)
    heldout = _synthetic_frames(1, seed=2, prefix="H")
    config = replace(TINY, epochs=3, architecture="small_resnet")
    first = cross_validate_fold(train, heldout, config, tmp_path / "a", seed=3)
    # the held-out frames turned upside down in brightness: its accuracy may change, the choice may not
    flipped = FrameSet(255 - heldout.images, heldout.classes, heldout.subjects)
    second = cross_validate_fold(train, flipped, config, tmp_path / "b", seed=3)
    assert first.best_epoch == second.best_epoch and 1 <= first.best_epoch <= 3
    assert first.inner_val_accuracy == second.inner_val_accuracy
    assert (first.inner_train, first.inner_val) == (second.inner_train, second.inner_val)
    assert len(first.inner_val) == 1 and len(first.inner_train) == 3 and first.heldout == ("H0",)
    assert first.heldout_accuracy != second.heldout_accuracy


def test_inner_split_holds_back_subjects_and_refuses_one() -> None:
    train, val = inner_split(["a", "b", "c", "d", "e", "f", "g", "h"], seed=0)
    assert len(val) == 2 and len(train) == 6 and not set(train) & set(val)
    assert inner_split(["a", "b"], seed=5)[1] in (["a"], ["b"])
    with pytest.raises(ConfigError, match="at least 2 training subjects"):
        inner_split(["a"], seed=0)


class _StopError(Exception):
    pass


def _stop_after_first(label: str, done: int, total: int) -> None:
    """A progress callback that interrupts a run after its first epoch."""
    if done == 1:
        raise _StopError


def test_an_interrupted_run_resumes(cohort: Path, tmp_path: Path) -> None:
    frames = balanced(load_frames(read_manifest(cohort).sessions, (32, 32)), seed=0, max_per_class=30)
    config = replace(TINY, epochs=3)

    with pytest.raises(_StopError):
        train_model(frames, frames, config, tmp_path / "run", progress=_stop_after_first)
    resumed = train_model(frames, frames, config, tmp_path / "run")
    assert resumed.resumed_from == 1
    assert [h["epoch"] for h in resumed.history] == [1, 2, 3]
    fresh = train_model(frames, frames, replace(config, lr=1e-3), tmp_path / "run")  # other settings: restart
    assert fresh.resumed_from == 0


def test_a_resume_state_with_an_invalid_sidecar_starts_again(
    cohort: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    frames = balanced(load_frames(read_manifest(cohort).sessions, (32, 32)), seed=0, max_per_class=30)
    config = replace(TINY, epochs=2)

    with pytest.raises(_StopError):
        train_model(frames, frames, config, tmp_path / "run", progress=_stop_after_first)
    last = tmp_path / "run" / "last.json"
    state = json.loads(last.read_text())
    assert state["kind"] == "training-state" and state["epoch"] == 1
    last.write_text(json.dumps({k: v for k, v in state.items() if k != "epoch"}))
    with caplog.at_level("WARNING", logger="spinefuse"):
        again = train_model(frames, frames, config, tmp_path / "run")
    assert again.resumed_from == 0 and [h["epoch"] for h in again.history] == [1, 2]
    assert f"{last}: not a valid checkpoint sidecar" in caplog.text and "'epoch'" in caplog.text


def test_imagenet_modes_need_weights_and_say_how(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ConfigError, match=r"--imagenet-weights PATH .* or --imagenet-weights download"):
        build_frame_model("resnet18", mode="finetune")
    from torchvision.models import ResNet18_Weights

    def offline(*args: object, **kwargs: object) -> None:
        raise OSError("network is unreachable")

    monkeypatch.setattr(ResNet18_Weights.IMAGENET1K_V1.__class__, "get_state_dict", offline)
    with pytest.raises(ConfigError, match=r"could not be downloaded .*--imagenet-weights PATH"):
        build_frame_model("resnet18", mode="finetune", imagenet="download")
    with pytest.raises(ConfigError, match="not found"):
        build_frame_model("resnet18", mode="finetune", imagenet=str(tmp_path / "missing.safetensors"))


def test_local_imagenet_file_and_last_layer_mode(tmp_path: Path) -> None:
    backbone = build_frame_model("resnet18", num_classes=1000)
    path = save_tensors(tmp_path / "imagenet", backbone.state_dict(), {"note": "stand-in ImageNet weights"})
    model = build_frame_model("resnet18", mode="last-layer", imagenet=str(path))
    trainable = [name for name, p in model.named_parameters() if p.requires_grad]
    assert trainable == ["fc.weight", "fc.bias"]
    assert model.fc.out_features == 2
    import torch

    assert torch.equal(model.conv1.weight, backbone.conv1.weight)


def test_boundary_frames_within_the_margin_are_left_out(cohort: Path) -> None:
    session = open_session(read_manifest(cohort).sessions[0].path)
    assert session.labels is not None and session.frames is not None
    none = frame_classes(session, session.labels, margin_mm=0.0)
    wide = frame_classes(session, session.labels, margin_mm=3.0)
    dropped = int(np.sum((none >= 0) & (wide < 0)))
    # 10 boundaries, ±3 mm at 20 mm/s and 30 fps: about 9 frames each
    assert 60 <= dropped <= 110, dropped


def test_mismatched_imagenet_weights_are_a_clear_error(tmp_path: Path) -> None:
    wrong = save_tensors(
        tmp_path / "resnet", build_frame_model("resnet18", num_classes=1000).state_dict(), {}
    )
    with pytest.raises(ConfigError, match="do not fit vgg11_bn"):
        build_frame_model("vgg11_bn", mode="finetune", imagenet=str(wrong))


def test_torchvisions_legacy_densenet_names_are_mapped() -> None:
    from spinefuse.models.frames import _legacy_densenet_keys

    mapped = _legacy_densenet_keys(
        {
            "features.denseblock1.denselayer1.norm.1.weight": 1,
            "features.denseblock2.denselayer3.conv.2.weight": 2,
            "features.norm5.bias": 3,
        }
    )
    assert mapped == {
        "features.denseblock1.denselayer1.norm1.weight": 1,
        "features.denseblock2.denselayer3.conv2.weight": 2,
        "features.norm5.bias": 3,
    }


def test_a_manifest_with_malformed_splits_is_a_schema_error(tmp_path: Path) -> None:
    from spinefuse.errors import SchemaError

    path = tmp_path / "m.json"
    path.write_text(json.dumps({"schema_version": 1, "sessions": [], "splits": []}))
    with pytest.raises(SchemaError, match="splits"):
        read_manifest(path)


def test_training_refuses_an_empty_validation_set(cohort: Path, tmp_path: Path) -> None:
    frames = balanced(load_frames(read_manifest(cohort).sessions, (32, 32)), seed=0, max_per_class=10)
    empty = frames.subset(np.zeros(len(frames), dtype=bool))
    with pytest.raises(ConfigError, match="validation subjects have no frames of one class"):
        train_model(frames, empty, TINY, tmp_path / "run")
    with pytest.raises(ConfigError, match="at least 1 epoch"):
        train_model(frames, frames, replace(TINY, epochs=0), tmp_path / "run")


def test_study_folds_quick_means_two_unless_given() -> None:
    assert study_folds(None) == 5 and study_folds(None, quick=True) == 2
    assert study_folds(5, quick=True) == 5 and study_folds(3) == 3
    with pytest.raises(ConfigError, match="at least 2 folds, not 1"):
        study_folds(1, quick=True)
