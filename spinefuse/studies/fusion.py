"""The paper's fusion study on a cohort: force-only, US-only and fusion MS-TCNs with identical settings,
several seeds, epochs chosen on the validation subjects, Table IV on the held-out test subjects.

Sequences come from each labelled session of one dataset of a manifest: the force signal and the ultrasound
signal of the frames scored by a frame-CNN checkpoint (`train.fusion.session_sequence`).

Levels are scored twice: decoded under the anatomical order (what `analyze` reports) and as the raw
per-sample argmax. Calibration (`train.reliability`): expected calibration error per sample and per level
before and after the temperature fitted on the validation subjects, a reliability diagram
(reliability.png), and how many levels were abstained or confidently wrong.
"""

from __future__ import annotations

import io
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, NamedTuple

import numpy as np

from ..arrays import Int64Array
from ..errors import ConfigError
from ..evaluate.compare import CompareConfig, PairedComparison, adjust_claims, fusion_claim
from ..evaluate.levels import SessionScores, score_session, table_iv
from ..fsutil import write_atomic
from ..fusion.localiser import LocaliseConfig, load_localiser
from ..io import open_session
from ..io.manifest import ManifestSession, read_manifest
from ..levels.scheme import BACKGROUND, METHOD_NAMES, N_CLASSES, TRUSTED_FIRST, Method
from ..models.loading import load_frame_model
from ..notice import data_description
from ..progress import CountProgress, StageProgress
from ..protocol import is_optimal
from ..signals.settings import SignalSettings
from ..table import Table, markdown_table
from ..train.fusion import FusionTrainConfig, Sequence1D, session_sequence, train_fusion
from ..train.reliability import CalibrationRecord, evaluate_localiser, reliability_figure
from .cnn import split_names

PRIOR = "position prior"
"""Name of the no-signal baseline row (`position_prior`)."""


@dataclass
class FusionStudy:
    """Per variant and seed: the checkpoint and the test scores of every test session."""

    scores: dict[Method, dict[int, list[SessionScores]]] = field(default_factory=dict)
    checkpoints: dict[Method, dict[int, str]] = field(default_factory=dict)
    simulated: bool = False
    prior: list[SessionScores] = field(default_factory=list)
    """Test scores of the no-signal `position_prior` baseline."""
    conditions: dict[str, str] = field(default_factory=dict)
    """Per test session: subject, protocol and the corruptions drawn (from its metadata)."""
    raw_scores: dict[Method, dict[int, list[SessionScores]]] = field(default_factory=dict)
    """As `scores`, for the raw per-sample argmax (not decoded)."""
    calibration: dict[Method, dict[int, CalibrationRecord]] = field(default_factory=dict)
    levels: LocaliseConfig = field(default_factory=LocaliseConfig)
    """How the levels were decoded, calibrated and abstained."""
    subjects: dict[str, str] = field(default_factory=dict)
    """Test session → subject (the paired comparison's unit: its test and bootstrap are over subjects)."""
    validation: dict[Method, dict[int, dict[str, float]]] = field(default_factory=dict)
    """Per variant and seed, the chosen epoch's validation scores: `val_correct` (levels), `val_loss`,
    `best_epoch`. Seeds and bundles are chosen on these, never on the test scores."""

    def correct_by_seed(self, *, raw: bool = False) -> dict[Method, list[int]]:
        source = self.raw_scores if raw else self.scores
        return {
            v: [sum(s.n_correct for s in per) for per in by_seed.values()] for v, by_seed in source.items()
        }

    def pooled_calibration(self) -> dict[str, CalibrationRecord]:
        """Per method, the calibration records of all seeds pooled."""
        return {METHOD_NAMES[v]: CalibrationRecord.concat(by.values()) for v, by in self.calibration.items()}

    def comparisons(
        self, seed: int, config: CompareConfig | None = None, *, adjust: bool = True
    ) -> tuple[list[PairedComparison], str] | None:
        """Fusion against each single modality on the test levels of one seed (paired, over subjects),
        Holm-adjusted between the two unless `adjust` is False, and the conclusion; None when a variant is
        missing. `all_comparisons` adjusts over every seed of the study instead."""
        names: tuple[Method, ...] = ("fusion", "force", "us")
        if any(v not in self.scores or seed not in self.scores[v] for v in names):
            return None
        by_method = {METHOD_NAMES[v]: self.scores[v][seed] for v in names}
        return fusion_claim(by_method, subjects=self.subjects, config=config, adjust=adjust)

    def all_comparisons(
        self, seeds: Sequence[int], config: CompareConfig | None = None
    ) -> dict[int, tuple[list[PairedComparison], str]]:
        """`comparisons` of every seed (those with all three variants), Holm-adjusted together: every
        comparison the study reports is one of the family."""
        raw: dict[int, list[PairedComparison]] = {}
        for seed in seeds:
            found = self.comparisons(seed, config, adjust=False)
            if found is not None:
                raw[seed] = found[0]
        return adjust_claims(raw)


def choose_seed(validation: dict[int, dict[str, float]]) -> int:
    """The seed whose chosen epoch classified most validation levels (then lowest validation loss, then
    the smallest seed): chosen on validation data only."""
    if not validation:
        raise ConfigError("no validation scores to choose a seed from")
    return min(
        validation,
        key=lambda seed: (-validation[seed]["val_correct"], validation[seed]["val_loss"], seed),
    )


TestSessions = Literal["all", "optimal"]
TEST_SESSIONS: tuple[TestSessions, ...] = ("all", "optimal")
"""Which test sessions `load_sequences` keeps: every one, or those at the paper's optimal parameters."""


class StudyData(NamedTuple):
    """What `load_sequences` read: sequences per split, whether all are simulated, conditions per session."""

    sequences: dict[str, list[Sequence1D]]
    simulated: bool
    conditions: dict[str, str]


def load_sequences(
    manifest_path: str | Path,
    cnn_checkpoint: str | Path,
    dataset: int | str | None,
    progress: CountProgress | None = None,
    *,
    settings: SignalSettings | None = None,
    test_sessions: TestSessions = "all",
) -> StudyData:
    """Sequences of the train, val and test subjects, whether every session is simulated, and each
    session's conditions.

    `test_sessions='optimal'` keeps, of the test subjects, only the sessions at the paper's optimal
    parameters (`protocol.is_optimal`: 10 or 15 N by BMI, 20 mm/s), as the paper tested."""
    manifest = read_manifest(manifest_path)
    names = split_names(manifest.splits, dataset)
    frame_model = load_frame_model(cnn_checkpoint)
    out: dict[str, list[Sequence1D]] = {}
    chosen: list[tuple[str, ManifestSession]] = []
    for split in names:
        part = split.rsplit("-", 1)[-1]
        out[part] = []
        members = set(manifest.subjects(split, dataset))
        for entry in manifest.sessions:
            if entry.subject_id not in members or (dataset is not None and entry.dataset != dataset):
                continue
            if (
                part == "test"
                and test_sessions == "optimal"
                and not is_optimal(
                    manifest.bmi.get(entry.subject_id), entry.force_setpoint_n, entry.speed_mm_s
                )
            ):
                continue
            chosen.append((part, entry))
    simulated = True
    conditions: dict[str, str] = {}
    for done, (part, entry) in enumerate(chosen, start=1):
        session = open_session(entry.path)
        simulated &= bool(session.metadata.get("simulated", False))
        conditions[entry.session_id] = describe_conditions(session.metadata)
        out[part].append(
            session_sequence(
                session,
                frame_model,
                session_id=entry.session_id,
                subject_id=entry.subject_id,
                settings=settings,
            )
        )
        if progress:
            progress(done, len(chosen))
    for split in ("train", "val", "test"):
        if not out.get(split):
            raise ConfigError(
                f"{manifest_path}: no labelled sessions of dataset {dataset} in split {split!r}"
                + (" at the optimal parameters" if split == "test" and test_sessions == "optimal" else "")
            )
    return StudyData(out, simulated, conditions)


def describe_conditions(metadata: dict[str, Any]) -> str:
    """One line on what a session was up against: BMI, set point, speed, and simulated corruptions."""
    parts = []
    for key, fmt in (("bmi", "BMI {:.1f}"), ("force_setpoint_n", "{:g} N"), ("speed_mm_s", "{:g} mm/s")):
        if isinstance(metadata.get(key), int | float):
            parts.append(fmt.format(metadata[key]))
    extra = metadata.get("extra", {}) if isinstance(metadata.get("extra"), dict) else {}
    c = extra.get("corruptions", {}) if isinstance(extra.get("corruptions"), dict) else {}
    if c.get("visibility", 1.0) < 0.999:
        parts.append(f"US visibility {c['visibility']:.2f}")
    if c.get("coupling", 1.0) < 0.999:
        parts.append(f"coupling {c['coupling']:.2f}")
    if c.get("device_noise", 0.0) > 0:
        parts.append(f"device noise {c['device_noise']:.2f}")
    events = c.get("motion", {}).get("events", 0) if isinstance(c.get("motion"), dict) else 0
    if events:
        parts.append(f"{events} subject-motion event{'s' if events > 1 else ''}")
    if c.get("muscularity_boost", 0.0) > 0:
        parts.append(f"muscular (+{c['muscularity_boost']:.2f})")
    if c.get("dropped_frames", 0):
        parts.append(f"{c['dropped_frames']} dropped frames")
    if c.get("frame_clock_skew_ppm", 0.0):
        parts.append(f"clock skew {c['frame_clock_skew_ppm']:g} ppm")
    return ", ".join(parts) or "no recorded conditions"


def position_prior(train: Sequence[Sequence1D], step_mm: float = 1.0) -> Callable[[Sequence1D], Int64Array]:
    """A baseline that ignores both signals: at each position along the scan [mm from its start], the class
    most often labelled there in the training sequences (background beyond them). It measures how much of a
    score the scan's fixed start over the sacrum gives away."""
    votes: dict[int, Int64Array] = {}
    for seq in train:
        cells = np.round((seq.positions_mm - seq.positions_mm[0]) / step_mm).astype(np.int64)
        for cell, cls in zip(cells, seq.classes, strict=True):
            if cls >= 0:
                votes.setdefault(int(cell), np.zeros(N_CLASSES, dtype=np.int64))[cls] += 1
    table = {cell: int(np.argmax(v)) for cell, v in votes.items()}

    def classify(seq: Sequence1D) -> Int64Array:
        cells = np.round((seq.positions_mm - seq.positions_mm[0]) / step_mm).astype(np.int64)
        return np.array([table.get(int(c), BACKGROUND) for c in cells], dtype=np.int64)

    return classify


def run_fusion_study(
    sequences: dict[str, list[Sequence1D]],
    out_dir: str | Path,
    *,
    variants: Sequence[Method] = TRUSTED_FIRST,
    seeds: Sequence[int] = (0, 1, 2),
    base: FusionTrainConfig | None = None,
    simulated: bool = False,
    settings: SignalSettings | None = None,
    conditions: dict[str, str] | None = None,
    progress: StageProgress | None = None,
    levels: LocaliseConfig | None = None,
) -> FusionStudy:
    """Train every variant with every seed (same settings), score the test sequences, write the tables.

    `settings` are the signal settings the sequences were made with (recorded in every checkpoint);
    `levels` how the levels are decoded (`fusion.localiser.LocaliseConfig`)."""
    base = base or FusionTrainConfig()
    out = Path(out_dir)
    test = sequences["test"]
    unlabelled = [seq.session_id for seq in test if seq.labels is None]
    if unlabelled:
        raise ConfigError(f"test sequences without labels: {', '.join(unlabelled)}")
    study = FusionStudy(simulated=simulated, levels=levels or LocaliseConfig())
    study.conditions = {seq.session_id: (conditions or {}).get(seq.session_id, "") for seq in test}
    study.subjects = {seq.session_id: seq.subject_id for seq in test}
    prior = position_prior(sequences["train"])
    study.prior = [
        score_session(prior(seq), seq.positions_mm, seq.labels, session=seq.session_id)  # type: ignore[arg-type]
        for seq in test
    ]
    for variant in variants:
        for seed in seeds:
            config = replace(base, variant=variant, seed=seed)
            label = f"{variant} seed {seed}"

            def on_epoch(done: int, total: int, label: str = label) -> None:
                if progress:
                    progress(label, done, total)

            run = train_fusion(
                sequences["train"],
                sequences["val"],
                config,
                out / variant / f"seed{seed}",
                progress=on_epoch,
                signals=settings,
                simulated=simulated,
            )
            assert run.checkpoint is not None
            result = evaluate_localiser(load_localiser(run.checkpoint), test, study.levels)
            study.scores.setdefault(variant, {})[seed] = result.scores
            study.raw_scores.setdefault(variant, {})[seed] = result.raw_scores
            study.calibration.setdefault(variant, {})[seed] = result.calibration
            study.checkpoints.setdefault(variant, {})[seed] = str(run.checkpoint)
            study.validation.setdefault(variant, {})[seed] = {
                "val_correct": float(run.best_correct),
                "val_loss": float(run.best_loss),
                "best_epoch": float(run.best_epoch),
            }
    write_fusion_study(study, out, base, seeds)
    return study


def table_iv_markdown(study: FusionStudy, seed: int) -> str:
    """Table IV of one seed: each method decoded and as the raw argmax, and the position prior."""
    rows = {METHOD_NAMES[v]: by_seed[seed] for v, by_seed in study.scores.items()}
    raw = {METHOD_NAMES[v]: by_seed[seed] for v, by_seed in study.raw_scores.items() if seed in by_seed}
    if study.prior:
        rows[PRIOR] = study.prior
    return table_iv(rows, raw=raw).to_markdown()


def calibration_markdown(study: FusionStudy) -> str:
    """Per method and seed: temperature, ECE per sample and per level before → after, abstentions."""
    headers = (
        "method",
        "seed",
        "temperature",
        "ECE per sample (T = 1 → T)",
        "ECE per level (T = 1 → T)",
        "levels",
        "abstained (of them correct)",
        "confidently wrong",
    )
    rows: list[tuple[str, ...]] = []
    for variant, by_seed in study.calibration.items():
        for seed, record in [*by_seed.items(), ("all", CalibrationRecord.concat(by_seed.values()))]:
            c = record.summary()
            rows.append(
                (
                    METHOD_NAMES[variant],
                    f"{seed}",
                    f"{c['temperature']:.2f}",
                    f"{c['ece_sample_before']:.3f} → {c['ece_sample_after']:.3f}",
                    f"{c['ece_level_before']:.3f} → {c['ece_level_after']:.3f}",
                    f"{c['n_levels']}",
                    f"{c['abstained']} ({c['abstained_correct']})",
                    f"{c['confident_wrong']}",
                )
            )
    return markdown_table(Table(headers, tuple(rows))) + "\n"


def failures_markdown(study: FusionStudy) -> str:
    """Per method and seed, every test level not correctly classified: where, why, and the session's
    conditions."""
    table: list[tuple[str, ...]] = []
    rows: list[tuple[str, str, list[SessionScores]]] = [
        (METHOD_NAMES[v], str(seed), per)
        for v, by_seed in study.scores.items()
        for seed, per in by_seed.items()
    ]
    rows.append((PRIOR, "-", study.prior))
    for method, seed, per in rows:
        for scores in per:
            for level in scores.levels:
                if level.correct:
                    continue
                pred = (
                    "not predicted"
                    if level.predicted_mm is None
                    else "{:.0f}–{:.0f}".format(*level.predicted_mm)
                )
                table.append(
                    (
                        method,
                        seed,
                        scores.session,
                        level.level,
                        f"{level.iou:.2f}",
                        pred,
                        f"{level.labelled_mm[0]:.0f}–{level.labelled_mm[1]:.0f}",
                        study.conditions.get(scores.session, ""),
                    )
                )
    if not table:
        return "No test level was missed.\n"
    headers = ("method", "seed", "session", "level", "IoU", "predicted [mm]", "labelled [mm]", "conditions")
    return markdown_table(Table(headers, tuple(table))) + "\n"


def comparison_caption(config: CompareConfig) -> str:
    """How the paired comparison was made (the settings that ran; `evaluate.compare`)."""
    return (
        "The unit is the test subject: per subject, d = levels fusion classified correctly − levels the "
        "single modality did, over the subject's sessions (its levels are not independent). Exact two-sided "
        "sign-flip permutation test of the d (all sign flips up to "
        f"{config.max_exact_subjects} subjects that differ, else {config.permutations} random flips, seed "
        f"{config.seed}), the exact sign test over subjects beside it; p-values Holm-adjusted over every "
        f"comparison of the study. {config.confidence:.0%} bootstrap percentile interval of the difference "
        f"in levels correct ({config.resamples} resamples of whole subjects, seed {config.seed}). A "
        f"difference counts as significant when the adjusted p < {config.alpha:g} and the interval excludes "
        "0. Identical per-level results are reported as ties; with fewer than "
        f"{config.min_subjects} test subjects no verdict is drawn ('insufficient data')."
    )


def write_fusion_study(study: FusionStudy, out: Path, base: FusionTrainConfig, seeds: Sequence[int]) -> None:
    """fusion.md (Table IV per seed; correct levels, mean ± std over seeds) and fusion.json, written whole."""
    out.mkdir(parents=True, exist_ok=True)
    data = data_description(study.simulated)
    lines = [f"# Fusion study\n\nData: {data}. Settings: {base.to_dict()}.\n"]
    correct = study.correct_by_seed()
    raw_correct = study.correct_by_seed(raw=True)
    lines.append(
        "Levels are decoded under the anatomical order (L5 → L1, each once; `fusion.decode`); "
        "'raw argmax' rows score the network's per-sample argmax instead. "
        f"Localisation settings: {study.levels.to_dict()}.\n"
    )
    per_seed: list[tuple[str, str, str]] = []
    for variant, counts in correct.items():
        total = sum(s.n_levels for s in next(iter(study.scores[variant].values())))
        for name, values in (
            (METHOD_NAMES[variant], counts),
            (f"{METHOD_NAMES[variant]} (raw argmax)", raw_correct.get(variant, [])),
        ):
            if values:
                per_seed.append(
                    (
                        name,
                        ", ".join(f"{c}/{total}" for c in values),
                        f"{np.mean(values):.1f} ± {np.std(values):.1f} of {total}",
                    )
                )
    if study.prior:
        total = sum(s.n_levels for s in study.prior)
        per_seed.append((f"{PRIOR} (no signal)", f"{sum(s.n_correct for s in study.prior)}/{total}", "—"))
    headers = ("method", "correctly classified levels per seed", "mean ± std over seeds")
    lines.append(markdown_table(Table(headers, tuple(per_seed))))
    for seed in seeds:
        lines.append(f"\n## Table IV, seed {seed}\n\n{table_iv_markdown(study, seed)}")
    if study.calibration:
        lines.append(
            "\n## Calibration\n\nExpected calibration error (15 equal-width bins; Guo et al. 2017) on the "
            "test sessions, before (T = 1) and after the temperature fitted on the validation subjects. Per "
            "sample: the largest class probability against whether that class is the labelled one. Per "
            "level: the level's confidence against whether it is correct (IoU > 0.5). Abstained: confidence "
            f"below {study.levels.abstain_below:.2f}; confidently wrong: not abstained and not correct. "
            "Reliability diagrams: reliability.png (all seeds pooled).\n\n" + calibration_markdown(study)
        )
    comparisons: dict[str, Any] = {}
    for seed, (pairs, conclusion) in study.all_comparisons(seeds).items():
        if not comparisons:
            lines.append(
                "\n## Fusion against each single modality (paired per test level)\n\n"
                f"{comparison_caption(pairs[0].config)}\n"
            )
        lines.append(f"Seed {seed}: {conclusion}\n")
        lines += [f"- {c.sentence()}" for c in pairs]
        lines.append("")
        comparisons[str(seed)] = {"conclusion": conclusion, "pairs": [c.to_dict() for c in pairs]}
    lines.append(f"\n## Levels not correctly classified\n\n{failures_markdown(study)}")
    lines.append("## Test sessions\n\n" + "\n".join(f"- {k}: {v}" for k, v in study.conditions.items()))
    doc = {
        "simulated": study.simulated,
        "settings": base.to_dict(),
        "correct_by_seed": correct,
        "raw_correct_by_seed": raw_correct,
        "levels": study.levels.to_dict(),
        "calibration": {
            v: {str(s): r.summary() for s, r in by_seed.items()}
            | {"all": CalibrationRecord.concat(by_seed.values()).summary()}
            for v, by_seed in study.calibration.items()
        },
        "reliability": {
            m: {f"{k}_{w}": r.bins(k, w).to_dict() for k in ("sample", "level") for w in ("before", "after")}
            for m, r in study.pooled_calibration().items()
        },
        "validation": {v: {str(k): x for k, x in by.items()} for v, by in study.validation.items()},
        "comparisons": comparisons,
        "subjects": study.subjects,
        "position_prior": [x.to_dict() for x in study.prior],
        "conditions": study.conditions,
        "checkpoints": study.checkpoints,
        "sessions": {
            v: {str(s): [x.to_dict() for x in per] for s, per in by_seed.items()}
            for v, by_seed in study.scores.items()
        },
        "raw_sessions": {
            v: {str(s): [x.to_dict() for x in per] for s, per in by_seed.items()}
            for v, by_seed in study.raw_scores.items()
        },
    }
    if study.calibration:
        fig = reliability_figure(study.pooled_calibration(), simulated=study.simulated)
        png = io.BytesIO()
        fig.savefig(png, format="png", dpi=120)
        write_atomic(out / "reliability.png", png.getvalue())
    for name, content in (
        ("fusion.md", "\n".join(lines) + "\n"),
        ("fusion.json", json.dumps(doc, indent=2, default=str)),
    ):
        write_atomic(out / name, content)
