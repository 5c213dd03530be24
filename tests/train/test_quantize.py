"""int8 quantisation of a bundle's frame CNN (`train.quantize`) and scoring with it (`precision='int8'`)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from spinefuse.analyze import AnalyzeOptions, analyze_session
from spinefuse.errors import ConfigError, RecordingError
from spinefuse.fusion.bundle import bundle_files, load_bundle, read_bundle_document
from spinefuse.io import open_session
from spinefuse.io.fingerprint import input_sha256
from spinefuse.models.checkpoint import file_sha256
from spinefuse.models.scoring import score_frames
from spinefuse.models.scoring_config import ScoringConfig
from spinefuse.schema import validate_document
from spinefuse.train.quantize import (
    INT8_FILE,
    QuantizeConfig,
    _quotas,
    calibration_frames,
    quantize_bundle,
)

pytest.importorskip("onnxruntime")

MAX_ABS_DP = 0.05
"""Bound on |p_int8 − p_fp32| for the tiny bundle on the labelled session (measured 0.010, OpenVINO)."""
SHIPPED_MAX_ABS_DP = 0.3
SHIPPED_MEAN_ABS_DP = 0.05
"""Bounds on |p_int8 − p_fp32| of the shipped bundle on a clean 128×96 session (measured on the bundle
retrained with filters in cycles per mm: max 0.234, mean 0.025, 99th percentile 0.135 with ONNX Runtime;
0.122, 0.014 with OpenVINO; the bundle before it: max 0.130, mean 0.027). What must not move is below: the
same levels, all found."""


def _simulate(path: Path, seed: int, *, frames: bool = True, frame_size: tuple[int, int] = (48, 36)) -> Path:
    from spinefuse.sim.anatomy import sample_subject
    from spinefuse.sim.session import SimulationConfig, simulate_session

    subject = sample_subject(np.random.default_rng(seed), f"S-{seed}")
    config = SimulationConfig(frame_size=frame_size, frames=frames)
    simulate_session(subject, path, config=config, seed=seed, session_id=path.stem)
    return path


def _unlabelled(source: Path, target: Path) -> Path:
    """`source`'s pose and frames, without its labels and metadata."""
    from spinefuse.io import open_session
    from spinefuse.io.writer import SessionWriter

    session = open_session(source)
    assert session.pose is not None and session.frames is not None
    with SessionWriter(target) as writer:
        writer.write_pose(session.pose.t_ns, session.pose.position_m, session.pose.orientation_xyzw)
        writer.write_frames((f.t_ns, np.asarray(f.image)) for f in session.frames)
    return target


@pytest.fixture(scope="module")
def calibration(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Two simulated sessions of other subjects than the labelled test session, the second unlabelled."""
    folder = tmp_path_factory.mktemp("calibration")
    labelled = _simulate(folder / "labelled-b.mcap", 32)
    return [_simulate(folder / "cal-a.mcap", 31), _unlabelled(labelled, folder / "cal-b.mcap")]


@pytest.fixture(scope="module")
def quantised(
    tmp_path_factory: pytest.TempPathFactory,
    tiny_bundle: Path,
    calibration: list[Path],
    labelled_session: Path,
) -> tuple[Path, object]:
    """A copy of the tiny bundle quantised on 40 calibration frames, its cost measured on the labelled
    session."""
    bundle = tmp_path_factory.mktemp("q") / "bundle"
    shutil.copytree(tiny_bundle, bundle)
    result = quantize_bundle(bundle, calibration, QuantizeConfig(frames=40), test=[labelled_session])
    return bundle, result


def test_quotas_share_evenly_and_pass_on_what_a_recording_lacks() -> None:
    assert _quotas([100, 100], 40) == [20, 20]
    assert _quotas([5, 100, 100], 30) == [5, 13, 12]
    assert _quotas([3, 4], 128) == [3, 4]
    assert sum(_quotas([7, 9, 50], 41)) == 41


def test_calibration_frames_are_spread_over_the_strided_frames(calibration: list[Path]) -> None:
    images, sources = calibration_frames(calibration, QuantizeConfig(frames=21, stride=3))
    assert len(images) == 21 and [len(s.frame_indices) for s in sources] == [11, 10]
    for source in sources:
        idx = np.asarray(source.frame_indices)
        assert np.all(idx % 3 == 0) or idx[-1] == idx.max()  # the stride's frames (and the last)
        assert np.all(np.diff(idx) > 0) and idx[0] == 0
    assert sources[0].input_sha256 == input_sha256(calibration[0])
    assert images[0].ndim >= 2


def test_quantize_writes_the_int8_model_its_sidecar_and_bundle_json(
    quantised: tuple[Path, object], tiny_bundle: Path, calibration: list[Path]
) -> None:
    bundle = quantised[0]
    model = bundle / INT8_FILE
    assert model.is_file() and model.stat().st_size > 1000
    side = json.loads((bundle / "frame_cnn.int8.json").read_text())
    assert validate_document(side, "int8") == []
    fp32 = json.loads((bundle / "frame_cnn.json").read_text())
    assert side["fp32_weights_sha256"] == load_bundle(bundle).frame_model.weights_sha256  # type: ignore[union-attr]
    assert side["input_size"] == fp32["preprocessing"]["input_size"]
    assert side["calibration_frames"] == 40 and side["calibration_stride"] == 3
    assert [r["name"] for r in side["calibration_recordings"]] == ["cal-a.mcap", "cal-b.mcap"]
    assert [r["frames"] for r in side["calibration_recordings"]] == [20, 20]
    assert side["calibration_recordings"][1]["input_sha256"] == input_sha256(calibration[1])
    assert len(side["calibration_sha256"]) == 64 and "QDQ" in side["method"]
    assert side["model_sha256"] == file_sha256(model)
    assert side["software"]["onnxruntime"] and side["created"].startswith("20")
    assert read_bundle_document(bundle).frame_cnn_int8 == INT8_FILE
    assert load_bundle(bundle).frame_model.int8_model == bundle / INT8_FILE  # type: ignore[union-attr]
    assert {INT8_FILE, "frame_cnn.int8.json"} <= (bundle_files(bundle) or set())
    assert not (bundle / "openvino-cache").exists()  # runtime caches stay in the export cache
    # a bundle without an int8 model loads as before, and its bundle.json has no int8 entry
    assert load_bundle(tiny_bundle).frame_model.int8_model is None  # type: ignore[union-attr]
    assert "frame_cnn_int8" not in json.loads((tiny_bundle / "bundle.json").read_text())


def test_cost_is_measured_and_recorded(quantised: tuple[Path, object]) -> None:
    bundle, result = quantised
    evaluation = json.loads((bundle / "frame_cnn.int8.json").read_text())["evaluation"]
    assert evaluation["simulated"] is True and evaluation["recordings"] == ["scan.mcap"]
    assert evaluation["frames"] > 20
    accuracy = evaluation["frame_accuracy"]
    assert 0.0 <= accuracy["int8"] <= 1.0 and abs(accuracy["int8"] - accuracy["fp32"]) <= 0.1
    assert 0.0 < evaluation["max_abs_dp"] <= MAX_ABS_DP
    assert evaluation["mean_abs_dp"] <= evaluation["max_abs_dp"]
    assert set(evaluation["levels"]) == {"Force", "US", "Fusion"}
    mine = evaluation["per_recording"]["scan.mcap"]  # one test recording: its figures are the totals
    assert mine["frames"] == evaluation["frames"] and mine["max_abs_dp"] == evaluation["max_abs_dp"]
    assert mine["frames_correct_int8"] == round(accuracy["int8"] * evaluation["frames"])
    assert {k: v["correct_int8"] for k, v in mine["levels"].items()} == {
        k: v["correct_int8"] for k, v in evaluation["levels"].items()
    }
    for counts in evaluation["levels"].values():
        assert counts["levels"] == 5 and 0 <= counts["correct_int8"] <= 5
        if counts["no_result_fp32"]:  # a method that abstained counts no level as correct
            assert counts["correct_fp32"] == 0
    assert result.cost is not None and result.cost.max_abs_dp == evaluation["max_abs_dp"]  # type: ignore[attr-defined]


def test_analyze_int8_runs_the_bundles_model(quantised: tuple[Path, object], labelled_session: Path) -> None:
    bundle = load_bundle(quantised[0])
    runs = {}
    for precision in ("fp32", "int8"):
        options = AnalyzeOptions(
            scoring=ScoringConfig(precision=precision, backend="onnxruntime"),  # type: ignore[arg-type]
            reliance=False,
        )
        runs[precision] = analyze_session(labelled_session, bundle, options)
    int8 = runs["int8"]
    assert int8.frame_scoring == "onnxruntime int8 on cpu"
    scoring = int8.signals.us.config["scoring"]  # type: ignore[union-attr]
    assert scoring["precision"] == "int8" and scoring["export"] == str(quantised[0] / INT8_FILE)
    assert runs["fp32"].frame_scoring == "onnxruntime fp32 on cpu"
    assert runs["fp32"].signals.us.config["scoring"]["precision"] == "fp32"  # type: ignore[union-attr]


@pytest.fixture(scope="module")
def shipped_int8(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A copy of the shipped bundle quantised on a 128×96 simulated session, and a clean labelled 128×96
    session of another subject (SIMULATED)."""
    from spinefuse.fusion.bundle import SHIPPED_BUNDLE

    folder = tmp_path_factory.mktemp("shipped")
    bundle = folder / "bundle"
    shutil.copytree(SHIPPED_BUNDLE, bundle)
    calibration = _simulate(folder / "cal.mcap", 41, frame_size=(128, 96))
    quantize_bundle(bundle, [calibration])
    return bundle, _simulate(folder / "test.mcap", 42, frame_size=(128, 96))


@pytest.mark.parametrize("backend", ["onnxruntime", "openvino"])
def test_int8_of_the_shipped_bundle_is_close_to_fp32_and_finds_the_same_levels(
    shipped_int8: tuple[Path, Path], backend: str
) -> None:
    if backend == "openvino":
        pytest.importorskip("openvino")
    bundle, session_path = shipped_int8
    loaded = load_bundle(bundle)
    session = open_session(session_path)
    assert session.frames is not None and loaded.frame_model is not None
    p = {}
    for precision in ("fp32", "int8"):
        config = ScoringConfig(precision=precision, backend=backend)  # type: ignore[arg-type]
        scores = score_frames(loaded.frame_model, session.frames, config)
        assert scores.config["precision"] == precision
        p[precision] = scores.probability
    dp = np.abs(p["int8"] - p["fp32"])
    assert 0.0 < float(np.max(dp)) <= SHIPPED_MAX_ABS_DP and float(np.mean(dp)) <= SHIPPED_MEAN_ABS_DP
    runs = {
        precision: analyze_session(
            session_path,
            loaded,
            AnalyzeOptions(
                scoring=ScoringConfig(precision=precision, backend=backend),  # type: ignore[arg-type]
                reliance=False,
            ),
        )
        for precision in ("fp32", "int8")
    }
    for variant, method in runs["fp32"].methods.items():
        other = runs["int8"].methods[variant]
        assert method.scores is not None and other.scores is not None, (method.reason, other.reason)
        assert method.scores.n_correct == other.scores.n_correct == 5
        assert [lv.level for lv in method.levels] == [lv.level for lv in other.levels]


def test_int8_model_of_other_weights_falls_back_with_the_reason(
    quantised: tuple[Path, object], labelled_session: Path, tmp_path: Path
) -> None:
    bundle = tmp_path / "bundle"
    shutil.copytree(quantised[0], bundle)
    side_path = bundle / "frame_cnn.int8.json"
    side = json.loads(side_path.read_text())
    side["fp32_weights_sha256"] = "0" * 64
    side_path.write_text(json.dumps(side))
    options = AnalyzeOptions(
        scoring=ScoringConfig(precision="int8", backend="onnxruntime", export_root=str(tmp_path / "cache")),
        reliance=False,
    )
    analysis = analyze_session(labelled_session, load_bundle(bundle), options)
    line = analysis.frame_scoring or ""
    assert line.startswith("onnxruntime fp32 on cpu (")
    assert "quantised from other weights" in line and "spinefuse train quantize" in line


def test_an_int8_file_that_is_not_the_one_its_sidecar_describes_falls_back(
    quantised: tuple[Path, object], labelled_session: Path, tmp_path: Path
) -> None:
    bundle = tmp_path / "bundle"
    shutil.copytree(quantised[0], bundle)
    source = quantised[0] / INT8_FILE
    (bundle / INT8_FILE).write_bytes(source.read_bytes()[:-1] + bytes([source.read_bytes()[-1] ^ 1]))
    options = AnalyzeOptions(
        scoring=ScoringConfig(precision="int8", backend="onnxruntime", export_root=str(tmp_path / "cache")),
        reliance=False,
    )
    line = analyze_session(labelled_session, load_bundle(bundle), options).frame_scoring or ""
    assert line.startswith("onnxruntime fp32 on cpu (")
    assert "is not the one its sidecar describes" in line
    # the untouched copy still runs in int8
    line = analyze_session(labelled_session, load_bundle(quantised[0]), options).frame_scoring or ""
    assert line.startswith("onnxruntime int8 on cpu")


def test_refusals(tiny_bundle: Path, calibration: list[Path], tmp_path: Path) -> None:
    bundle = tmp_path / "bundle"
    shutil.copytree(tiny_bundle, bundle)
    frameless = _simulate(tmp_path / "no-frames.mcap", 33, frames=False)
    with pytest.raises(RecordingError, match=r"no-frames\.mcap: no ultrasound frames"):
        quantize_bundle(bundle, [calibration[0], frameless])
    with pytest.raises(ConfigError, match="frames must be at least 1"):
        QuantizeConfig(frames=0)
    with pytest.raises(ConfigError, match="at least one recording"):
        quantize_bundle(bundle, [])
    with pytest.raises(RecordingError, match=r"cal-b\.mcap: no level labels"):
        quantize_bundle(bundle, calibration[:1], QuantizeConfig(frames=4), test=calibration[1:])
    assert not (bundle / INT8_FILE).exists()  # refused before quantising: nothing written
    doc = json.loads((bundle / "bundle.json").read_text())
    doc["frame_cnn"] = None
    (bundle / "bundle.json").write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match=r"bundle\.json: the bundle has no frame CNN"):
        quantize_bundle(bundle, calibration)


def test_the_shipped_bundle_is_not_quantised_in_place_and_the_fallback_says_to_copy_it(
    calibration: list[Path], tmp_path: Path
) -> None:
    from spinefuse.fusion.bundle import SHIPPED_BUNDLE

    before = sorted(p.name for p in SHIPPED_BUNDLE.iterdir())
    with pytest.raises(ConfigError, match=r"shipped with spinefuse and is not changed in place: copy it"):
        quantize_bundle(SHIPPED_BUNDLE, calibration, QuantizeConfig(frames=4))
    assert sorted(p.name for p in SHIPPED_BUNDLE.iterdir()) == before
    model = load_bundle(SHIPPED_BUNDLE).frame_model
    assert model is not None
    frames = open_session(calibration[0]).frames
    assert frames is not None
    config = ScoringConfig(stride=1, backend="onnxruntime", precision="int8", export_root=str(tmp_path))
    scores = score_frames(model, frames[:4], config)
    assert scores.config["precision"] == "fp32"
    assert f"a copy of the shipped bundle (cp -r {SHIPPED_BUNDLE} MODELS)" in scores.config["backend_note"]


def test_int8_sidecar_schema_is_valid_and_refuses_a_sidecar_without_the_weights_hash(
    quantised: tuple[Path, object],
) -> None:
    import jsonschema

    from spinefuse.schema import load_schema

    jsonschema.Draft202012Validator.check_schema(load_schema("int8"))
    side = json.loads((quantised[0] / "frame_cnn.int8.json").read_text())
    del side["fp32_weights_sha256"]
    assert any("fp32_weights_sha256" in p for p in validate_document(side, "int8"))
    assert any("input_size" in p for p in validate_document(side | {"input_size": [48]}, "int8"))


def test_bundle_json_round_trips_with_and_without_the_int8_entry(
    quantised: tuple[Path, object], tiny_bundle: Path
) -> None:
    from spinefuse.fusion.bundle import BundleDocument

    for folder in (quantised[0], tiny_bundle):
        doc = json.loads((folder / "bundle.json").read_text())
        assert BundleDocument.from_dict(doc).to_dict() == doc
    bad = json.loads((quantised[0] / "bundle.json").read_text()) | {"frame_cnn_int8": ""}
    assert validate_document(bad, "bundle")
