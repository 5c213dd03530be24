"""Adapting a bundle to a lab's set-up from its unlabelled scans (`spinefuse train adapt`).

The force along the spine comes from the probe's contact with the back, not from the image: a new probe,
scanner, depth or frame grabber changes what the frame CNN sees and leaves the force signal as it was. So
where the force-only localiser is sure of the levels, its levels can label the lab's own frames:

1. **pseudo-labels.** Every recording goes through `analyze` (`analyze_session` with the source bundle and
   `train.heldout.PIPELINE_OPTIONS`, its defaults). A recording is *pseudo-labelled* when its force signal
   passes the vertebral-pattern check, the force-only localiser ran, found at least
   `AdaptConfig.min_levels` levels and abstained on none. Its frames are then classed vertebra / gap from
   those levels' extents along the scan [mm], as training classes frames from level labels
   (`train.data.frame_classes`: inside a level vertebra, between the first and last level gap, frames
   within `margin_mm` of a boundary, over the sacrum or past the last level left out), after the frame
   preparation `analyze` applies before scoring (`models.frame_region`). Every other recording is left
   out with the reason. Labels a recording may carry are never used; when present, how many of them the
   force levels got right is recorded (`own_labels`), for the reader only.
2. **split** of the pseudo-labelled recordings by subject (metadata `subject_id`; by recording when they
   come from one subject): about `val_fraction` of the subjects (at least one) validate, the others
   adapt, drawn with `seed`.
3. **frame CNN** fine-tuned from the source bundle's weights on the adaptation frames (class-balanced,
   `train.cnn.train_model` with `init`), its epoch chosen on its agreement with the validation frames'
   pseudo-labels.
4. **US-only localiser** (when `localiser_epochs` > 0) fine-tuned from the source bundle's on the US
   signals the adapted CNN makes of the adaptation recordings, the force levels as its labels
   (`train.fusion.train_fusion` with `init`), its epoch chosen on the validation recordings. The force
   localiser (the teacher), the fusion networks and the fusion design stay the source bundle's.
5. **choice on the validation recordings** among `source` (the bundle as given), `frame CNN` (the adapted
   CNN, the source localisers) and `frame CNN + US localiser`. Each candidate runs through `analyze` on
   every validation recording; a candidate whose fusion agrees with the force pseudo-labels on fewer
   levels than the source's is not eligible; among the others the best by, in order: US-only levels
   agreeing with the force pseudo-labels (IoU > 0.5, abstained = not agreeing), validation recordings
   whose US signal passes the signal check, frame agreement with the pseudo-labels (higher by more than
   the binomial standard error √(p(1 − p)/n) on the n validation frames). A candidate that changes more
   replaces a simpler one only when strictly better (`CHOICE_RULE`). Frame agreement is measured on the
   frames that chose the adapted CNN's epoch, so it favours that CNN a little: it only breaks ties of the
   first two. The figures are agreement with force, not accuracy: no labels were used, and a labelled
   test of the result remains to be done before it is relied on.

Refused with `ConfigError` (the reason per recording) when the force is not informative on enough
recordings: fewer than two pseudo-labelled subjects (or recordings of one subject) leave nothing to adapt
on or nothing to validate with.

The output is a bundle as `train bundle` writes it: the work lives in `.<out>.building/` beside the target
with its `stages.json` (`train.bundle` stages: a rerun with the same source bundle, recordings and recipe
skips the finished stages, the CNN run resumes inside its epoch loop) and replaces `out` whole
(`fsutil.swap_folder`) only when complete, and only when `out` is absent or a bundle
(`train.default.check_bundle_target`). bundle.json keeps the source's signal settings, trained ranges (the
localisers' training ranges) and fusion design; `trained_on` records the source, every recording with its
role or the reason it was left out, each stage, the candidates' validation figures and the choice. An
int8 model of the source's frame CNN is not carried over (quantise the result again).
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..analyze import analyze_session, locate_levels
from ..errors import ConfigError, SpinefuseError
from ..evaluate.levels import score_levels
from ..fsutil import swap_folder
from ..fusion.bundle import BUNDLE_FILE, ModelBundle, bundle_files, load_bundle, write_bundle
from ..fusion.localiser import load_localiser
from ..fusion.sequence import Sequence1D, make_sequence
from ..io import Labels, open_session
from ..io.session import LevelSegment
from ..levels.scheme import TRUSTED_FIRST, Method
from ..log import logger
from ..models.frame_region import session_frame_region
from ..models.scoring import load_frame_model
from ..notice import SIMULATED
from ..progress import StageProgress
from ..results import MethodResult
from .bundle import _stage, _Stages
from .cnn import CNNTrainConfig, evaluate_checkpoint, train_model
from .data import FrameSet, balanced, frame_classes, resize_frames
from .default import check_bundle_target
from .fusion import FusionTrainConfig, localiser_network, train_fusion
from .heldout import PIPELINE_OPTIONS

CANDIDATES = ("source", "frame CNN", "frame CNN + US localiser")
"""The bundles validation chooses among, simplest first."""
CHOICE_RULE = (
    "on the validation recordings, through analyze with its defaults: a candidate whose fusion agrees with "
    "the force pseudo-labels on fewer levels than the source bundle's is not eligible; among the others the "
    "best by (1) US-only levels agreeing with the force pseudo-labels (IoU > 0.5; abstained = not "
    "agreeing), (2) recordings whose US signal passes the signal check, (3) frame agreement with the "
    "pseudo-labels, higher by more than its standard error on the validation frames; a candidate that "
    "changes more replaces a simpler one only when strictly better"
)


@dataclass(frozen=True)
class AdaptConfig:
    """The recipe of `adapt_bundle` (recorded in bundle.json `trained_on.recipe`)."""

    epochs: int = 4
    """Fine-tuning epochs of the frame CNN."""
    lr: float = 2e-4
    """Adam learning rate of the frame CNN's fine-tuning (from-scratch training uses 5e-4)."""
    batch_size: int = 32
    max_frames_per_class: int | None = 600
    """Pseudo-labelled frames per class and part (adapt, validate) at most (class-balanced)."""
    margin_mm: float = 1.0
    """Frames within this distance [mm] of a level boundary are left out (`train.data.frame_classes`)."""
    min_levels: int = 2
    """Levels the force-only localiser must find (none abstained) for a recording to be pseudo-labelled;
    two at least, so that there are gap frames between them."""
    val_fraction: float = 0.34
    """Share of the pseudo-labelled subjects that validate (at least one; at least one adapts)."""
    localiser_epochs: int = 20
    """Fine-tuning epochs of the US-only localiser on the adapted CNN's signals; 0: not fine-tuned."""
    localiser_lr: float = 2e-4
    seed: int = 0
    threads: int | None = None
    """Torch CPU threads (None: torch's default)."""

    def __post_init__(self) -> None:
        if self.epochs < 1:
            raise ConfigError(f"adaptation needs at least 1 frame-CNN epoch, not {self.epochs}")
        if self.min_levels < 2:
            raise ConfigError(
                f"min_levels must be at least 2 (gap frames lie between levels), not {self.min_levels}"
            )
        if not 0.0 < self.val_fraction < 1.0:
            raise ConfigError(f"val_fraction must lie strictly between 0 and 1, not {self.val_fraction}")
        if self.localiser_epochs < 0:
            raise ConfigError(f"localiser_epochs cannot be negative ({self.localiser_epochs})")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class PseudoLabelled:
    """One recording after the source bundle's analysis: its force levels as pseudo-labels, or why not."""

    path: str
    session_id: str
    subject_id: str
    simulated: bool
    levels: tuple[tuple[str, float, float, float], ...] = ()
    """(level, start_mm, end_mm, confidence) of every level the force-only localiser found."""
    reason: str | None = None
    """Why the recording gives no pseudo-labels; None when it does."""
    force_check: dict[str, Any] | None = None
    """The force signal's vertebral-pattern check (`signals.quality.SignalQuality.to_dict()`)."""
    us_check_passed: bool = False
    """The source bundle's US signal passed its check on this recording."""
    us_agreeing: int = 0
    """Levels the source bundle's US-only localiser found in agreement with the pseudo-labels."""
    fusion_agreeing: int = 0
    """Levels the source bundle's fusion found in agreement with the pseudo-labels."""
    own_labels: dict[str, int] | None = None
    """When the recording carries level labels (never used): {'levels', 'force_correct'}."""

    @property
    def usable(self) -> bool:
        return self.reason is None

    def labels(self) -> Labels:
        """The pseudo-labels: the force levels' extents along the scan [mm]."""
        return Labels(
            levels=tuple(LevelSegment(name, start_mm=a, end_mm=b) for name, a, b, _ in self.levels),
            source=f"{self.path} (force pseudo-labels)",
        )

    def to_dict(self) -> dict[str, Any]:
        doc = asdict(self)
        doc["levels"] = [
            {"level": n, "start_mm": a, "end_mm": b, "confidence": c} for n, a, b, c in self.levels
        ]
        return doc

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> PseudoLabelled:
        levels = tuple(
            (str(lv["level"]), float(lv["start_mm"]), float(lv["end_mm"]), float(lv["confidence"]))
            for lv in doc.get("levels", [])
        )
        fields: dict[str, Any] = dict(doc) | {"levels": levels}
        return cls(**fields)


def _agreeing(method: MethodResult, labels: Labels, positions_mm: npt.NDArray[np.float64]) -> int:
    """Levels of `labels` that `method` found (not abstained) with IoU > 0.5 (`evaluate.levels`)."""
    loc = method.localisation
    if loc is None or len(loc.classes) != len(positions_mm):
        return 0
    declined = [name for name, est in loc.levels.items() if est.abstained]
    return sum(s.correct for s in score_levels(loc.classes, positions_mm, labels, abstained=declined))


def pseudo_label(path: Path, bundle: ModelBundle, config: AdaptConfig, session_id: str) -> PseudoLabelled:
    """`path` through `analyze` with `bundle`: its force levels when the force localiser is confident
    (module docstring, step 1), else the reason it is not."""
    try:
        session = open_session(path)
        meta = session.metadata if isinstance(session.metadata, dict) else {}
        subject = str(meta.get("subject_id") or session_id)
        simulated = bool(meta.get("simulated", False))
        analysis = analyze_session(path, bundle, PIPELINE_OPTIONS)
    except SpinefuseError as exc:
        return PseudoLabelled(str(path), session_id, session_id, False, reason=f"not analysed: {exc}")
    base = PseudoLabelled(str(path), session_id, subject, simulated)
    quality = analysis.signal_quality.get("force")
    force = analysis.methods.get("force")
    us_quality = analysis.signal_quality.get("us")
    base = replace(
        base,
        force_check=None if quality is None else quality.to_dict(),
        us_check_passed=bool(us_quality is not None and us_quality.informative),
    )
    if quality is None or force is None:
        why = analysis.signals.missing.get("force") or "no force signal"
        return replace(base, reason=f"no force signal ({why})")
    if not quality.informative:
        return replace(base, reason=f"force signal check failed: {quality.reason or quality.figures()}")
    if not force.ran:
        return replace(base, reason=f"the force-only localiser did not run ({force.reason})")
    abstained = [lv.level for lv in force.levels if lv.abstained]
    if abstained:
        low = ", ".join(f"{lv.level} {lv.confidence:.2f}" for lv in force.levels if lv.abstained)
        return replace(base, reason=f"the force-only localiser abstained on {', '.join(abstained)} ({low})")
    if len(force.levels) < config.min_levels:
        return replace(
            base,
            reason=f"the force-only localiser found {len(force.levels)} level(s), fewer than "
            f"{config.min_levels}",
        )
    levels = tuple((lv.level, lv.start_mm, lv.end_mm, lv.confidence) for lv in force.levels)
    found = replace(base, levels=levels)
    labels, positions = found.labels(), analysis.positions_mm
    own = None
    if analysis.labels is not None and force.scores is not None:
        own = {"levels": force.scores.n_levels, "force_correct": force.scores.n_correct}
    return replace(
        found,
        us_agreeing=_agreeing(analysis.methods["us"], labels, positions) if "us" in analysis.methods else 0,
        fusion_agreeing=(
            _agreeing(analysis.methods["fusion"], labels, positions) if "fusion" in analysis.methods else 0
        ),
        own_labels=own,
    )


def pseudo_frames(rec: PseudoLabelled, input_size: tuple[int, int], margin_mm: float) -> FrameSet:
    """The pseudo-labelled frames of one recording, prepared as `analyze` prepares them before scoring
    (`models.frame_region`) and resized to `input_size` (height, width) [px] as training resizes them."""
    session = open_session(rec.path)
    if session.frames is None:
        raise ConfigError(f"{rec.path}: no ultrasound frames to adapt the frame CNN on")
    classes = frame_classes(session, rec.labels(), margin_mm)
    wanted = np.flatnonzero(classes >= 0)
    region = session_frame_region(session)
    frames = region.prepared_stream(session.frames) if region is not None else session.frames
    images = [np.asarray(f.image) for f in frames.iter_indices(wanted.tolist())]
    return FrameSet(
        resize_frames(images, input_size),
        classes[wanted],
        np.array([rec.subject_id] * len(wanted)),
        rec.simulated,
    )


def _frames_of(recs: Sequence[PseudoLabelled], cnn: CNNTrainConfig, config: AdaptConfig) -> FrameSet:
    parts = [pseudo_frames(r, cnn.input_size, config.margin_mm) for r in recs]
    pooled = FrameSet(
        np.concatenate([p.images for p in parts]),
        np.concatenate([p.classes for p in parts]),
        np.concatenate([p.subjects for p in parts]),
        all(p.simulated for p in parts),
    )
    counts = pooled.counts()
    if min(counts.values()) == 0:
        names = ", ".join(r.session_id for r in recs)
        raise ConfigError(f"the pseudo-labelled frames of {names} hold no frames of one class ({counts})")
    return balanced(pooled, config.seed, config.max_frames_per_class)


def split_recordings(
    recs: Sequence[PseudoLabelled], config: AdaptConfig
) -> tuple[list[PseudoLabelled], list[PseudoLabelled], str]:
    """(adapt, validate, split by) of the pseudo-labelled recordings: by subject, by recording when they
    come from one subject (module docstring, step 2)."""
    subjects = sorted({r.subject_id for r in recs})
    by = "subject" if len(subjects) >= 2 else "recording"
    units = subjects if by == "subject" else sorted(r.session_id for r in recs)
    order = [units[i] for i in np.random.default_rng(config.seed).permutation(len(units))]
    n_val = min(len(units) - 1, max(1, round(config.val_fraction * len(units))))
    val = set(order[:n_val])

    def unit(r: PseudoLabelled) -> str:
        return r.subject_id if by == "subject" else r.session_id

    return [r for r in recs if unit(r) not in val], [r for r in recs if unit(r) in val], by


def _refusal(recs: Sequence[PseudoLabelled], config: AdaptConfig) -> str:
    usable = [r for r in recs if r.usable]
    why = "; ".join(f"{r.path}: {r.reason}" for r in recs if not r.usable)
    return (
        f"the force is not informative enough to adapt on: {len(usable)} of {len(recs)} recording(s) give "
        f"force pseudo-labels; adaptation needs at least two subjects, or two recordings of "
        f"one, whose force signal passes the signal check and whose force-only localiser finds at least "
        f"{config.min_levels} levels abstaining on none: one to adapt on, one to validate"
        + (f". Left out: {why}" if why else "")
    )


def _recipe_key(source: ModelBundle, recordings: Sequence[Path], config: AdaptConfig) -> str:
    from ..cohort.cache import models_sha256

    doc = {
        "config": config.to_dict(),
        "source": models_sha256(source.describe()),
        "recordings": [[str(p.resolve()), p.stat().st_size if p.is_file() else None] for p in recordings],
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _session_ids(recordings: Sequence[Path]) -> list[str]:
    """A distinct id per recording: its session_id (metadata) or file stem, numbered when repeated."""
    ids: list[str] = []
    for path in recordings:
        try:
            meta = open_session(path).metadata
            name = str((meta.get("session_id") if isinstance(meta, dict) else None) or path.stem)
        except SpinefuseError:
            name = path.stem
        ids.append(name if name not in ids else f"{name}#{len(ids) + 1}")
    return ids


@dataclass
class _Candidate:
    """One bundle validation compares, and its figures on the validation recordings."""

    name: str
    bundle: ModelBundle
    figures: dict[str, Any] = field(default_factory=dict)


def choose(figures: dict[str, dict[str, Any]]) -> tuple[str, str]:
    """The candidate `CHOICE_RULE` prefers among `figures` (name → validation figures, `CANDIDATES`
    order, `source` first) and why, in one sentence."""
    names = [n for n in CANDIDATES if n in figures]
    src = figures["source"]

    def better(a: str, b: str) -> bool:
        fa, fb = figures[a], figures[b]
        ka = (int(fa["us_levels_agreeing"]), int(fa["us_signal_check_passed"]))
        kb = (int(fb["us_levels_agreeing"]), int(fb["us_signal_check_passed"]))
        if ka != kb:
            return ka > kb
        p, n = float(fb["frame_agreement"]), int(fb.get("frames") or 0)
        se = math.sqrt(max(p * (1.0 - p), 0.0) / n) if n else 0.0
        return float(fa["frame_agreement"]) - p > se

    best = "source"
    notes: list[str] = []
    for name in names[1:]:
        if figures[name]["fusion_levels_agreeing"] < src["fusion_levels_agreeing"]:
            notes.append(
                f"{name} not eligible: its fusion agrees on "
                f"{figures[name]['fusion_levels_agreeing']} levels, the source's on "
                f"{src['fusion_levels_agreeing']}"
            )
            continue
        if better(name, best):
            best = name
    total = src["pseudo_levels"]
    shown = "; ".join(
        f"{n}: US-only {figures[n]['us_levels_agreeing']}/{total} levels agreeing, US check "
        f"{figures[n]['us_signal_check_passed']}/{figures[n]['recordings']}, frames "
        f"{figures[n]['frame_agreement']:.3f}, fusion {figures[n]['fusion_levels_agreeing']}/{total}"
        for n in names
    )
    why = f"{best} chosen on validation ({shown})"
    return best, why + (f"; {'; '.join(notes)}" if notes else "")


def _us_sequences(
    recs: Sequence[PseudoLabelled], bundle: ModelBundle, report: StageProgress, stage: str
) -> list[Sequence1D]:
    """The US signals `bundle`'s frame CNN makes of `recs`, with the force levels as their labels."""
    from ..signals.session import session_signals

    out: list[Sequence1D] = []
    for done, rec in enumerate(recs, start=1):
        session = open_session(rec.path)
        signals = session_signals(session, bundle.frame_model, bundle.settings)
        if signals.us is not None:
            valid = signals.us.valid & (signals.force.valid if signals.force is not None else True)
            force = signals.force.values if signals.force is not None else np.zeros(signals.grid.n)
            out.append(
                make_sequence(
                    rec.session_id,
                    rec.subject_id,
                    signals.grid.positions_mm,
                    force,
                    signals.us.values,
                    np.asarray(valid, dtype=bool),
                    rec.labels(),
                )
            )
        report(stage, done, len(recs))
    return out


def _validate(
    candidates: Sequence[_Candidate],
    val: Sequence[PseudoLabelled],
    frame_agreement: dict[str, float],
    frames: int,
    report: StageProgress,
) -> dict[str, dict[str, Any]]:
    """Each candidate's figures on the validation recordings (module docstring, step 5). The source's come
    from the pseudo-labelling analyses; the candidates sharing a frame CNN share its signals."""
    total = sum(len(r.levels) for r in val)
    out: dict[str, dict[str, Any]] = {
        "source": {
            "us_levels_agreeing": sum(r.us_agreeing for r in val),
            "fusion_levels_agreeing": sum(r.fusion_agreeing for r in val),
            "us_signal_check_passed": sum(r.us_check_passed for r in val),
            "pseudo_levels": total,
            "recordings": len(val),
            "frame_agreement": frame_agreement["source"],
            "frames": frames,
        }
    }
    rest = [c for c in candidates if c.name != "source"]
    if not rest:
        return out
    sums = {c.name: {"us": 0, "fusion": 0, "check": 0} for c in rest}
    for done, rec in enumerate(val, start=1):
        first = rest[0]
        analysis = analyze_session(rec.path, first.bundle, PIPELINE_OPTIONS)
        labels, positions = rec.labels(), analysis.positions_mm
        passed = bool(analysis.signal_quality.get("us") and analysis.signal_quality["us"].informative)
        session = open_session(rec.path)
        for cand in rest:
            methods = analysis.methods
            if cand is not first:
                methods = locate_levels(
                    session,
                    analysis.signals,
                    cand.bundle,
                    rec.session_id,
                    reliance=False,
                    config=PIPELINE_OPTIONS.levels,
                    quality=analysis.signal_quality,
                )
            sums[cand.name]["us"] += _agreeing(methods["us"], labels, positions) if "us" in methods else 0
            sums[cand.name]["fusion"] += (
                _agreeing(methods["fusion"], labels, positions) if "fusion" in methods else 0
            )
            sums[cand.name]["check"] += passed
        report("validating the candidates", done, len(val))
    for cand in rest:
        s = sums[cand.name]
        out[cand.name] = {
            "us_levels_agreeing": s["us"],
            "fusion_levels_agreeing": s["fusion"],
            "us_signal_check_passed": s["check"],
            "pseudo_levels": total,
            "recordings": len(val),
            "frame_agreement": frame_agreement["frame CNN"],
            "frames": frames,
        }
    return out


def adapt_bundle(
    bundle_dir: str | Path,
    recordings: Sequence[str | Path],
    out_dir: str | Path,
    config: AdaptConfig | None = None,
    *,
    progress: StageProgress | None = None,
) -> Path:
    """Adapt the bundle in `bundle_dir` to the unlabelled `recordings` (module docstring) into `out_dir`;
    returns the new bundle.json's path.

    Raises `ConfigError` when the force is not informative on enough recordings (the reason per
    recording), when the source bundle has no frame CNN or no force-only localiser, or when `out_dir`
    exists and is not a bundle."""
    config = config or AdaptConfig()
    source_dir = Path(bundle_dir)
    out = Path(out_dir)
    paths = [Path(p) for p in recordings]
    check_bundle_target(out)
    if not paths:
        raise ConfigError("train adapt needs at least two recordings (one to adapt on, one to validate)")
    missing = [str(p) for p in paths if not p.exists()]
    if missing:
        raise ConfigError(f"recording(s) not found: {', '.join(missing)}")
    source = load_bundle(source_dir)
    doc = source.info
    if source.frame_model is None or doc.frame_cnn is None:
        raise ConfigError(f"{source_dir / BUNDLE_FILE}: the bundle has no frame CNN to adapt")
    if "force" not in source.localisers:
        raise ConfigError(
            f"{source_dir / BUNDLE_FILE}: the bundle has no force-only localiser, whose levels would label "
            "the frames"
        )

    def report(stage: str, done: int, total: int) -> None:
        if progress:
            progress(stage, done, total)

    work = out.with_name(f".{out.name}.building")
    work.mkdir(parents=True, exist_ok=True)
    stages = _Stages(work, _recipe_key(source, paths, config))

    done_pseudo = stages.get("pseudo_labels")
    if done_pseudo is None:
        ids = _session_ids(paths)
        found: list[PseudoLabelled] = []
        for k, (path, sid) in enumerate(zip(paths, ids, strict=True), start=1):
            found.append(pseudo_label(path, source, config, sid))
            report("force pseudo-labels (analyze with the source bundle)", k, len(paths))
        done_pseudo = [r.to_dict() for r in found]
        stages.finish("pseudo_labels", done_pseudo)
    recs = [PseudoLabelled.from_dict(d) for d in done_pseudo]
    usable = [r for r in recs if r.usable]
    if len(usable) < 2:  # two subjects, or two recordings of one: one to adapt on, one to validate
        shutil.rmtree(work, ignore_errors=True)
        raise ConfigError(_refusal(recs, config))
    adapt, val, split_by = split_recordings(usable, config)
    for r in recs:
        if not r.usable:
            logger.info("train adapt: %s left out: %s", r.path, r.reason)

    cnn = _cnn_config(source, config)
    source_cnn = source.root / doc.frame_cnn
    cnn_path = work / "frame_cnn.safetensors"
    cnn_doc = stages.get("frame_cnn")
    retrained = False  # a stage run again makes every later stage's record stale
    if cnn_doc is None or not cnn_path.is_file():
        retrained = True
        train_frames, val_frames = _frames_of(adapt, cnn, config), _frames_of(val, cnn, config)
        run = train_model(
            train_frames,
            val_frames,
            cnn,
            work / "cnn",
            progress=_stage(report, "fine-tuning the frame CNN"),
            label="adapted frame CNN",
            init=source_cnn,
        )
        assert run.checkpoint is not None
        shutil.copy(run.checkpoint, cnn_path)
        shutil.copy(run.checkpoint.with_suffix(".json"), cnn_path.with_suffix(".json"))
        before = evaluate_checkpoint(source_cnn, val_frames)
        cnn_doc = {
            "config": cnn.to_dict(),
            "started_from": str(source_cnn),
            "best_epoch": run.best_epoch,
            "history": run.history,
            "adapt_frames": train_frames.counts(),
            "val_frames": val_frames.counts(),
            "val_agreement": run.val_accuracy,
            "source_val_agreement": before["accuracy"],
        }
        stages.finish("frame_cnn", cnn_doc)
        shutil.rmtree(work / "cnn", ignore_errors=True)
    adapted_cnn = replace(source, frame_model=load_frame_model(cnn_path), source="adaptation candidate")
    candidates = [_Candidate("source", source), _Candidate("frame CNN", adapted_cnn)]

    us_path = work / "us_localiser.safetensors"
    us_doc = None if retrained else stages.get("us_localiser")
    if config.localiser_epochs > 0 and "us" in source.localisers:
        if us_doc is None or (us_doc.get("trained") and not us_path.is_file()):
            retrained = True
            us_doc = _fine_tune_us(source, adapted_cnn, adapt, val, config, us_path, report)
            stages.finish("us_localiser", us_doc)
        if us_doc.get("trained"):
            both = replace(
                adapted_cnn, localisers=dict(adapted_cnn.localisers) | {"us": load_localiser(us_path)}
            )
            candidates.append(_Candidate("frame CNN + US localiser", both))
    else:
        us_doc = {
            "trained": False,
            "why": "localiser_epochs is 0"
            if config.localiser_epochs <= 0
            else "the source bundle has no US-only localiser",
        }

    validation = None if retrained else stages.get("validation")
    if validation is None:
        agreement = {"source": cnn_doc["source_val_agreement"], "frame CNN": cnn_doc["val_agreement"]}
        frames = sum(int(n) for n in cnn_doc["val_frames"].values())
        figures = _validate(candidates, val, agreement, frames, report)
        chosen, why = choose(figures)
        validation = {"rule": CHOICE_RULE, "candidates": figures, "chosen": chosen, "why": why}
        stages.finish("validation", validation)
    chosen = str(validation["chosen"])

    bundle_json = _write(
        source,
        work,
        chosen,
        cnn_path,
        us_path,
        recs,
        adapt,
        val,
        split_by,
        config,
        cnn_doc,
        us_doc,
        validation,
    )
    check_bundle_target(out)
    swap_folder(bundle_json.parent, out)
    shutil.rmtree(work, ignore_errors=True)
    return out / BUNDLE_FILE


def _cnn_config(source: ModelBundle, config: AdaptConfig) -> CNNTrainConfig:
    """The fine-tuning recipe of the source bundle's frame CNN: its architecture and input size, every
    layer trained (`mode='random'` builds it; the weights then come from the bundle)."""
    assert source.frame_model is not None
    from ..models.checkpoint import read_sidecar

    assert source.info.frame_cnn is not None
    side = read_sidecar(source.root / source.info.frame_cnn)
    size = side["preprocessing"]["input_size"]
    return CNNTrainConfig(
        architecture=str(side["architecture"]),
        mode="random",
        epochs=config.epochs,
        lr=config.lr,
        lr_step_epochs=max(config.epochs, 1),
        batch_size=config.batch_size,
        input_size=(int(size[0]), int(size[1])),
        max_frames_per_class=config.max_frames_per_class,
        seed=config.seed,
        threads=config.threads,
    )


def _fine_tune_us(
    source: ModelBundle,
    adapted: ModelBundle,
    adapt: Sequence[PseudoLabelled],
    val: Sequence[PseudoLabelled],
    config: AdaptConfig,
    us_path: Path,
    report: StageProgress,
) -> dict[str, Any]:
    """Fine-tune the source's US-only localiser on the adapted CNN's signals (module docstring, step 4)."""
    start = source.localisers["us"].path.with_suffix(".safetensors")
    train_seqs = _us_sequences(adapt, adapted, report, "US signals of the adaptation recordings")
    val_seqs = _us_sequences(val, adapted, report, "US signals of the validation recordings")
    if not train_seqs or not val_seqs:
        return {"trained": False, "why": "a part has no recording with a US signal"}
    simulated = all(r.simulated for r in (*adapt, *val)) and source.trained_on_simulated is True
    run = train_fusion(
        train_seqs,
        val_seqs,
        FusionTrainConfig(
            variant="us",
            epochs=config.localiser_epochs,
            lr=config.localiser_lr,
            seed=config.seed,
            network=localiser_network(start),
        ),
        us_path,
        progress=_stage(report, "fine-tuning the US-only localiser"),
        signals=source.settings,
        simulated=simulated,
        init=start,
    )
    return {
        "trained": True,
        "started_from": str(start),
        "epochs": config.localiser_epochs,
        "best_epoch": run.best_epoch,
        "val_levels_agreeing": run.best_correct,
        "temperature": run.temperature,
        "labels": "force pseudo-labels",
    }


def _write(
    source: ModelBundle,
    work: Path,
    chosen: str,
    cnn_path: Path,
    us_path: Path,
    recs: Sequence[PseudoLabelled],
    adapt: Sequence[PseudoLabelled],
    val: Sequence[PseudoLabelled],
    split_by: str,
    config: AdaptConfig,
    cnn_doc: dict[str, Any],
    us_doc: dict[str, Any],
    validation: dict[str, Any],
) -> Path:
    """The bundle folder `work/bundle`: the source bundle's files, with the chosen adapted checkpoints in
    place of the source's; returns its bundle.json."""
    from ..cohort.cache import models_sha256

    doc = source.info
    folder = work / "bundle"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    own = bundle_files(source.root) or set()
    skip = set()
    if doc.frame_cnn_int8:
        skip |= {Path(doc.frame_cnn_int8).parts[0], Path(doc.frame_cnn_int8).with_suffix(".json").name}
    for name in sorted(own - {BUNDLE_FILE} - skip):
        src = source.root / name
        (shutil.copytree if src.is_dir() else shutil.copy)(src, folder / name)
    assert doc.frame_cnn is not None
    kept: dict[str, str] = {v: "source" for v in source.localisers}
    kept |= {"frame_cnn": "source", "fusion_design": "source"}
    if chosen != "source":
        _put(cnn_path, folder / doc.frame_cnn)
        kept["frame_cnn"] = "adapted"
    if chosen == "frame CNN + US localiser":
        rel = doc.localisers["us"]
        assert rel is not None
        _put(us_path, folder / rel)
        kept["us"] = "adapted"
    localisers: dict[Method, Path] = {
        v: folder / str(doc.localisers[v]) for v in TRUSTED_FIRST if doc.localisers.get(v)
    }
    simulated = source.trained_on_simulated is True and all(r.simulated for r in (*adapt, *val))
    if chosen == "source":
        simulated = source.trained_on_simulated is True
    record = doc.trained_on.to_dict() if doc.trained_on is not None else {}
    what = "its own models (validation preferred them)" if chosen == "source" else f"the adapted {chosen}"
    description = (
        f"the bundle {source.root} adapted to {len(adapt) + len(val)} unlabelled recording(s) with force "
        f"pseudo-labels; keeps {what}; source: {record.get('description') or 'not recorded'}"
    ) + (f" ({SIMULATED} recordings)" if all(r.simulated for r in recs) else "")
    role = {r.path: "adapt" for r in adapt} | {r.path: "validate" for r in val}
    trained_on = {
        "simulated": simulated,
        "description": description,
        "recipe": config.to_dict(),
        "adapted_from": {
            "bundle": str(source.root.resolve()),
            "models_sha256": models_sha256(source.describe()),
            "created_by": doc.created_by,
            "trained_on": record,
        },
        "labels": "none: the frames were labelled by the source bundle's force-only localiser where it was "
        "confident (pseudo-labels); the figures below are agreement with force, not accuracy",
        "recordings": [r.to_dict() | {"role": role.get(r.path, "left out")} for r in recs],
        "split_by": split_by,
        "subjects": {
            "adapt": sorted({r.subject_id for r in adapt}),
            "validate": sorted({r.subject_id for r in val}),
        },
        "frame_cnn": cnn_doc,
        "us_localiser": us_doc,
        "validation": validation,
        "chosen": chosen,
        "kept": kept,
    }
    return write_bundle(
        folder,
        localisers=localisers,
        settings=source.settings,
        frame_cnn=folder / doc.frame_cnn,
        trained_on=trained_on,
        created_by="spinefuse train adapt",
        ranges=source.trained_ranges,
        design=source.design if doc.fusion_design is not None else None,
    )


def _put(checkpoint: Path, target: Path) -> None:
    """Copy `checkpoint` (.safetensors and its sidecar) over `target`'s."""
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(checkpoint.with_suffix(".safetensors"), target.with_suffix(".safetensors"))
    shutil.copy(checkpoint.with_suffix(".json"), target.with_suffix(".json"))
