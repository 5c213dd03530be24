"""int8 post-training quantisation of a bundle's frame CNN (`spinefuse train quantize`).

`quantize_bundle(bundle, calibration, config, test=...)`:

1. calibration frames: the scoring stride's frames (`QuantizeConfig.stride`, the default scoring stride) of
   the given recordings (any format `io.open_session` reads; labels not needed), at most
   `QuantizeConfig.frames` in all, shared evenly between the recordings (a recording with fewer frames
   gives all it has and the rest go to the others) and spread evenly over each recording's length;
2. `models.backends.quantize_frame_model` quantises the fp32 ONNX export of the frame CNN (static QDQ,
   per-channel int8 weights, uint8 activations) into `frame_cnn.int8.onnx` in the bundle folder, its
   sidecar `frame_cnn.int8.json` (data_schema/int8_model.schema.json: the fp32 weights' SHA-256 it derives
   from, the input size, the calibration recordings and frames, method, date, software) beside it, and
   bundle.json names it (`frame_cnn_int8`); every file is written whole (temporary name, then renamed);
3. with `test` recordings (level labels needed): the cost, fp32 against int8 on the same runtime — frame
   accuracy on the scored frames that carry a frame label (`train.data.frame_classes`, the frame CNN
   training's labels; probability > 0.5 is 'vertebra'), the largest and mean |Δp| of the vertebra
   probability, and the levels each method of `analyze` finds correctly; recorded in the sidecar
   (`evaluation`).

`spinefuse analyze --precision int8` then runs that model (`models.runners.make_runner`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray, Int64Array
from ..checks import check_at_least
from ..config import Config
from ..errors import ConfigError, RecordingError
from ..evaluate.levels import SessionScores
from ..fsutil import read_json, write_json
from ..fusion.bundle import BUNDLE_FILE, existing_bundle_document, load_bundle, read_bundle_document
from ..io import OpenOptions, open_session
from ..io.fingerprint import input_sha256
from ..io.session import FrameStream, Labels, Session
from ..log import logger
from ..models import SHIPPED_BUNDLE
from ..models.frame_model import FrameModel
from ..models.loading import load_frame_model
from ..models.scoring import score_frames
from ..models.scoring_config import DEFAULT_STRIDE, ScoringConfig
from ..progress import StageProgress
from ..schema import require_valid
from ..versions import software_versions
from .data import VERTEBRA, frame_classes

INT8_FILE = "frame_cnn.int8.onnx"
"""The int8 model's name in the bundle folder (its sidecar: `frame_cnn.int8.json`)."""
INT8_KIND = "spinefuse-int8-frame-model"


@dataclass(frozen=True)
class QuantizeConfig(Config):
    """How the calibration frames are chosen and the cost measured."""

    frames: int = 128
    """Calibration frames in all (at most; fewer when the recordings have fewer scored frames)."""
    stride: int = DEFAULT_STRIDE
    """Calibration (and test) frames are those scoring visits: every `stride`-th frame."""
    batch_size: int = 8
    """Calibration frames per batch given to the quantiser."""
    backend: str = "auto"
    """Runtime of the fp32-vs-int8 comparison ('auto', 'openvino' or 'onnxruntime'): both run on it."""

    def __post_init__(self) -> None:
        check_at_least("frames", self.frames, 1)
        check_at_least("stride", self.stride, 1)
        check_at_least("batch_size", self.batch_size, 1)
        if self.backend not in ("auto", "openvino", "onnxruntime"):
            raise ConfigError(
                f"int8 runs with openvino or onnxruntime; backend {self.backend!r} cannot compare it"
            )


@dataclass(frozen=True)
class CalibrationSource(Config):
    """One recording's share of the calibration frames (recorded with their count, not their indices)."""

    DICT_OMIT: ClassVar[tuple[str, ...]] = ("frame_indices",)
    DICT_EXTRA: ClassVar[tuple[str, ...]] = ("frames",)

    name: str
    input_sha256: str
    frame_indices: tuple[int, ...]

    @property
    def frames(self) -> int:
        """How many calibration frames the recording gives."""
        return len(self.frame_indices)


@dataclass(frozen=True)
class MethodCost:
    """Levels one method of `analyze` found correctly with fp32 and with int8, over the test recordings."""

    levels: int
    correct_fp32: int
    correct_int8: int
    same_outcomes: bool
    """Whether int8 was correct at exactly the labelled levels where fp32 was (and abstained alike)."""
    max_shift_mm: float
    """Largest move [mm] of a level's predicted centre from fp32 to int8 (levels both predicted; 0: none)."""
    no_result_fp32: int = 0
    no_result_int8: int = 0
    """Test recordings where the method gave no levels (abstained or could not run): counted as 0 correct."""


@dataclass
class _MethodTally:
    """`MethodCost` being summed over the test recordings."""

    levels: int = 0
    correct_fp32: int = 0
    correct_int8: int = 0
    same: bool = True
    shift_mm: float = 0.0
    no_result_fp32: int = 0
    no_result_int8: int = 0

    def cost(self) -> MethodCost:
        return MethodCost(
            self.levels,
            self.correct_fp32,
            self.correct_int8,
            self.same,
            self.shift_mm,
            self.no_result_fp32,
            self.no_result_int8,
        )


@dataclass(frozen=True)
class Int8Cost:
    """What int8 costs on the test recordings (SIMULATED when `simulated`)."""

    recordings: tuple[str, ...]
    frames: int
    """Scored frames with a frame label (the accuracy's denominator)."""
    accuracy_fp32: float
    accuracy_int8: float
    max_abs_dp: float
    """Largest |p_int8 − p_fp32| of the vertebra probability over every scored frame."""
    mean_abs_dp: float
    backend: str
    methods: dict[str, MethodCost]
    simulated: bool
    fp32_scoring_s: float
    int8_scoring_s: float
    """Wall time [s] of scoring the test recordings' frames (after a warm-up), fp32 and int8."""
    per_recording: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Per test recording: labelled frames, frames correct and levels correct per method, fp32 and int8,
    and the largest |Δp|."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "recordings": list(self.recordings),
            "simulated": self.simulated,
            "backend": self.backend,
            "frames": self.frames,
            "frame_accuracy": {"fp32": self.accuracy_fp32, "int8": self.accuracy_int8},
            "max_abs_dp": self.max_abs_dp,
            "mean_abs_dp": self.mean_abs_dp,
            "levels": {
                name: {
                    "levels": m.levels,
                    "correct_fp32": m.correct_fp32,
                    "correct_int8": m.correct_int8,
                    "same_outcomes": m.same_outcomes,
                    "max_shift_mm": m.max_shift_mm,
                    "no_result_fp32": m.no_result_fp32,
                    "no_result_int8": m.no_result_int8,
                }
                for name, m in self.methods.items()
            },
            "scoring_s": {"fp32": self.fp32_scoring_s, "int8": self.int8_scoring_s},
            "per_recording": self.per_recording,
        }


@dataclass(frozen=True)
class QuantizeResult:
    """The int8 model written into a bundle, its sidecar, and the cost when test recordings were given."""

    path: Path
    sidecar: Path
    record: dict[str, Any]
    cost: Int8Cost | None = None
    timings_s: dict[str, float] = field(default_factory=dict)


def _spread(candidates: Sequence[int], n: int) -> list[int]:
    """`n` of `candidates` spread evenly over them (all when there are no more than `n`)."""
    if n >= len(candidates):
        return list(candidates)
    picks = np.linspace(0, len(candidates) - 1, n).round().astype(int)
    return [candidates[i] for i in picks]


def _quotas(available: Sequence[int], total: int) -> list[int]:
    """Frames taken from each recording: `total` shared evenly, what one cannot give going to the others."""
    quotas = [0] * len(available)
    left = total
    open_ = [i for i, a in enumerate(available) if a > 0]
    while left > 0 and open_:
        share, extra = divmod(left, len(open_))
        for k, i in enumerate(open_):
            quotas[i] += min(available[i] - quotas[i], share + (1 if k < extra else 0))
        left = total - sum(quotas)
        open_ = [i for i in open_ if quotas[i] < available[i]]
    return quotas


def calibration_frames(
    recordings: Sequence[str | Path],
    config: QuantizeConfig,
    *,
    open_options: OpenOptions | None = None,
) -> tuple[list[npt.NDArray[Any]], list[CalibrationSource]]:
    """The raw calibration images (module docstring, step 1) and where they came from."""
    from ..models.scoring import strided_indices

    if not recordings:
        raise ConfigError("int8 calibration needs at least one recording (--calibration)")
    sessions = []
    for path in recordings:
        session = open_session(path, open_options)
        if session.frames is None or len(session.frames) == 0:
            raise RecordingError(path, "no ultrasound frames to calibrate the int8 model on")
        sessions.append((Path(path), session.frames))
    candidates = [strided_indices(len(frames), config.stride) for _, frames in sessions]
    quotas = _quotas([len(c) for c in candidates], config.frames)
    images: list[npt.NDArray[Any]] = []
    sources = []
    for (path, frames), cands, quota in zip(sessions, candidates, quotas, strict=True):
        chosen = _spread(cands, quota)
        images += [np.asarray(f.image) for f in frames.iter_indices(chosen)]
        sources.append(CalibrationSource(path.name, input_sha256(path), tuple(chosen)))
    return images, sources


def quantize_bundle(
    bundle: str | Path,
    calibration: Sequence[str | Path],
    config: QuantizeConfig | None = None,
    *,
    test: Sequence[str | Path] = (),
    open_options: OpenOptions | None = None,
    progress: StageProgress | None = None,
) -> QuantizeResult:
    """Quantise the frame CNN of the bundle in folder `bundle` to int8 (module docstring); with `test`,
    measure the cost. `ConfigError` naming bundle.json for a bundle without a frame CNN, `RecordingError`
    naming a recording without frames (or, among `test`, without level labels)."""
    import time

    from ..models.backends import available, quantize_frame_model

    config = config or QuantizeConfig()
    doc_path = existing_bundle_document(bundle)
    root = doc_path.parent
    doc = read_bundle_document(doc_path)
    if not doc.frame_cnn:
        raise ConfigError(f"{doc_path}: the bundle has no frame CNN (frame_cnn) to quantise")
    if root.resolve() == SHIPPED_BUNDLE:
        raise ConfigError(
            f"{root} is the bundle shipped with spinefuse and is not changed in place: copy it "
            f"(cp -r {root} MODELS) and quantise the copy (spinefuse train quantize MODELS …)"
        )
    if not available("onnxruntime"):
        raise ConfigError("int8 quantisation needs the onnxruntime package (pip install onnxruntime)")
    model = load_frame_model(root / doc.frame_cnn)
    for path in test:  # before the minutes of quantising: every test recording has frames and labels
        _require_labelled(path, open_options)

    def say(stage: str, done: int, total: int) -> None:
        if progress:
            progress(stage, done, total)

    timings: dict[str, float] = {}
    start = time.perf_counter()
    say("reading calibration frames", 0, len(calibration))
    images, sources = calibration_frames(calibration, config, open_options=open_options)
    timings["calibration_frames"] = time.perf_counter() - start
    out = root / INT8_FILE
    record: dict[str, Any] = {
        "schema_version": 1,
        "kind": INT8_KIND,
        "fp32_weights_sha256": model.weights_sha256,
        "frame_cnn": doc.frame_cnn,
        "architecture": model.architecture,
        "input_size": list(model.preprocessing.input_size),
        "calibration_recordings": [s.to_dict() for s in sources],
        "calibration_stride": config.stride,
        "calibration_frames_requested": config.frames,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "software": software_versions(("onnxruntime", "onnx", "openvino", "torch", "numpy")),
    }
    start = time.perf_counter()
    say(f"quantising on {len(images)} frames", 0, 1)
    quantize_frame_model(model, images, batch_size=config.batch_size, out=out, meta=record)
    timings["quantise"] = time.perf_counter() - start
    sidecar = out.with_suffix(".json")
    record = read_json(sidecar, what="int8 model sidecar")
    require_valid(record, "int8", sidecar, "int8 model sidecar")
    if doc.frame_cnn_int8 != INT8_FILE:
        from dataclasses import replace

        write_json(doc_path, replace(doc, frame_cnn_int8=INT8_FILE).to_dict(), default=str)
    logger.info("int8 model of %s written to %s (%d calibration frames)", doc.frame_cnn, out, len(images))
    cost = None
    if test:
        start = time.perf_counter()
        cost = measure_int8_cost(root, test, config, open_options=open_options, progress=progress)
        timings["evaluation"] = time.perf_counter() - start
        record["evaluation"] = cost.to_dict()
        write_json(sidecar, record)
    return QuantizeResult(out, sidecar, record, cost, timings)


def _require_labelled(
    path: str | Path, open_options: OpenOptions | None
) -> tuple[Session, FrameStream, Labels]:
    """The test recording at `path`, its frames and labels; `RecordingError` naming it when it has no
    frames or no level labels."""
    session = open_session(path, open_options)
    if session.frames is None or len(session.frames) == 0:
        raise RecordingError(path, "no ultrasound frames to test the int8 model on")
    if session.labels is None or not session.labels.levels:
        raise RecordingError(path, "no level labels; --test needs labelled recordings")
    return session, session.frames, session.labels


def _correct(scores: SessionScores | None) -> int:
    """Levels correct of a method's scores (0 when it gave none)."""
    return scores.n_correct if scores is not None else 0


def _scored_accuracy(probability: FloatArray, classes: Int64Array, indices: Sequence[int]) -> tuple[int, int]:
    """(correct, labelled) of the scored frames `indices` with probabilities `probability`."""
    cls = classes[np.asarray(indices, dtype=np.int64)]
    labelled = cls >= 0
    correct = (probability[labelled] > 0.5) == (cls[labelled] == VERTEBRA)
    return int(np.sum(correct)), int(np.sum(labelled))


def measure_int8_cost(
    bundle: str | Path,
    test: Sequence[str | Path],
    config: QuantizeConfig | None = None,
    *,
    open_options: OpenOptions | None = None,
    progress: StageProgress | None = None,
) -> Int8Cost:
    """fp32 against int8 on the labelled `test` recordings with the bundle's own int8 model (module
    docstring, step 3). The frames are scored once per precision; the localisers run on those scores."""
    import time

    from ..analyze import locate_levels
    from ..levels.scheme import lumbar_extents
    from ..models.backends import PRECISIONS
    from ..models.scoring import strided_indices
    from ..signals.quality import SignalCheckConfig
    from ..signals.session import check_signals, session_signals, signals_agreement

    config = config or QuantizeConfig()
    loaded = load_bundle(bundle)
    model: FrameModel | None = loaded.frame_model
    if model is None:
        raise ConfigError(f"{loaded.root / BUNDLE_FILE}: the bundle has no frame CNN")
    scorings = {
        p: ScoringConfig(stride=config.stride, backend=config.backend, precision=p) for p in PRECISIONS
    }
    correct = {"fp32": 0, "int8": 0}
    labelled = 0
    dps: list[FloatArray] = []
    levels: dict[str, _MethodTally] = {}
    per_recording: dict[str, dict[str, Any]] = {}
    wall = {"fp32": 0.0, "int8": 0.0}
    backend = ""
    simulated = True
    check = SignalCheckConfig()
    for k, path in enumerate(test):
        if progress:
            progress("measuring int8 on the test recordings", k, len(test))
        session, frames, labels = _require_labelled(path, open_options)
        simulated &= bool(session.metadata.get("simulated", False))
        classes = frame_classes(session, labels)
        indices = strided_indices(len(frames), config.stride)
        probs: dict[str, FloatArray] = {}
        mine: dict[str, Any] = {}
        found: dict[str, dict[str, Any]] = {}
        for precision, scoring in scorings.items():
            score_frames(model, frames[: min(len(frames), 2)], scoring)  # warm-up
            start = time.perf_counter()
            scores = score_frames(model, frames, scoring)
            wall[precision] += time.perf_counter() - start
            if scores.config.get("precision") != precision:
                raise ConfigError(
                    f"{loaded.root}: scoring ran {scores.config.get('precision')} when {precision} was "
                    f"asked for ({scores.config.get('backend_note')})"
                )
            backend = str(scores.config.get("backend"))
            probs[precision] = scores.probability
            n_ok, n_labelled = _scored_accuracy(scores.probability, classes, indices)
            correct[precision] += n_ok
            mine[f"frames_correct_{precision}"] = n_ok
            if precision == "fp32":
                labelled += n_labelled
                mine["frames"] = n_labelled
            signals = session_signals(session, model, loaded.settings, scores=scores, force_convention="auto")
            quality = check_signals(signals, check)
            agreement = signals_agreement(signals, check)
            methods = locate_levels(
                session,
                signals,
                loaded,
                Path(path).stem,
                reliance=False,
                quality=quality,
                agreement=agreement,
            )
            # a method that abstained as a whole has scores (every level abstained) but no result
            found[precision] = {m.name: m.scores if m.ran else None for m in methods.values()}
        dps.append(np.abs(probs["int8"] - probs["fp32"]))
        n_levels = len(lumbar_extents(labels))
        mine["max_abs_dp"] = float(dps[-1].max()) if dps[-1].size else float("nan")
        mine["levels"] = {
            name: {
                "levels": n_levels,
                **{f"correct_{p}": _correct(found[p].get(name)) for p in PRECISIONS},
            }
            for name in sorted(set(found["fp32"]) | set(found["int8"]))
        }
        per_recording[Path(path).name] = mine
        for name in sorted(set(found["fp32"]) | set(found["int8"])):
            a, b = found["fp32"].get(name), found["int8"].get(name)
            entry = levels.setdefault(name, _MethodTally())
            entry.levels += n_levels
            entry.correct_fp32 += a.n_correct if a else 0
            entry.correct_int8 += b.n_correct if b else 0
            entry.no_result_fp32 += a is None
            entry.no_result_int8 += b is None
            same = (a is None and b is None) or (
                a is not None
                and b is not None
                and [s.status for s in a.levels] == [s.status for s in b.levels]
            )
            entry.same = entry.same and same
            if a is not None and b is not None:
                for la, lb in zip(a.levels, b.levels, strict=False):
                    if la.predicted_mm is not None and lb.predicted_mm is not None:
                        shift = abs(sum(la.predicted_mm) - sum(lb.predicted_mm)) / 2
                        entry.shift_mm = max(entry.shift_mm, shift)
    dp = np.concatenate(dps)
    return Int8Cost(
        recordings=tuple(Path(p).name for p in test),
        frames=labelled,
        accuracy_fp32=correct["fp32"] / labelled if labelled else float("nan"),
        accuracy_int8=correct["int8"] / labelled if labelled else float("nan"),
        max_abs_dp=float(dp.max()) if dp.size else float("nan"),
        mean_abs_dp=float(dp.mean()) if dp.size else float("nan"),
        backend=backend,
        methods={name: e.cost() for name, e in levels.items()},
        simulated=simulated,
        fp32_scoring_s=wall["fp32"],
        int8_scoring_s=wall["int8"],
        per_recording=per_recording,
    )
