"""The paper's fusion study on a cohort: force-only, US-only and fusion MS-TCNs with identical settings,
several seeds, epochs chosen on the validation subjects, Table IV on the held-out test subjects.

Sequences come from each labelled session of one dataset of a manifest: the force signal and the ultrasound
signal of the frames scored by a frame-CNN checkpoint (`train.fusion.session_sequence`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..evaluate.levels import SessionScores, score_session, table_iv
from ..io import open_session
from ..models.checkpoint import load_state
from ..models.mstcn import MSTCN, MSTCNConfig
from ..models.scoring import load_frame_model
from .cnn_study import _split_names
from .data import read_manifest
from .fusion import VARIANTS, FusionTrainConfig, Sequence1D, Variant, predict, session_sequence, train_fusion

METHOD_NAMES: dict[Variant, str] = {"force": "force", "us": "US", "fusion": "fusion"}


@dataclass
class FusionStudy:
    """Per variant and seed: the checkpoint and the test scores of every test session."""

    scores: dict[Variant, dict[int, list[SessionScores]]] = field(default_factory=dict)
    checkpoints: dict[Variant, dict[int, str]] = field(default_factory=dict)
    simulated: bool = False

    def correct_by_seed(self) -> dict[Variant, list[int]]:
        return {
            v: [sum(s.n_correct for s in per) for per in by_seed.values()]
            for v, by_seed in self.scores.items()
        }


def load_sequences(
    manifest_path: str | Path,
    cnn_checkpoint: str | Path,
    dataset: int | str | None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[dict[str, list[Sequence1D]], bool]:
    """Sequences of the train, val and test subjects, and whether every session is simulated."""
    manifest = read_manifest(manifest_path)
    names = _split_names(manifest.splits, dataset)
    frame_model = load_frame_model(cnn_checkpoint)
    out: dict[str, list[Sequence1D]] = {}
    sessions = [s for s in manifest.sessions if dataset is None or s.dataset == dataset]
    simulated = True
    done = 0
    for split in names:
        members = set(manifest.subjects(split, dataset))
        out[split.rsplit("-", 1)[-1]] = []
        for entry in sessions:
            if entry.subject_id not in members:
                continue
            session = open_session(entry.path)
            simulated &= bool(session.metadata.get("simulated", False))
            out[split.rsplit("-", 1)[-1]].append(
                session_sequence(
                    session, frame_model, session_id=entry.session_id, subject_id=entry.subject_id
                )
            )
            done += 1
            if progress:
                progress(done, len(sessions))
    for split in ("train", "val", "test"):
        if not out.get(split):
            raise ConfigError(
                f"{manifest_path}: no labelled sessions of dataset {dataset} in split {split!r}"
            )
    return out, simulated


def run_fusion_study(
    sequences: dict[str, list[Sequence1D]],
    out_dir: str | Path,
    *,
    variants: Sequence[Variant] = VARIANTS,
    seeds: Sequence[int] = (0, 1, 2),
    base: FusionTrainConfig | None = None,
    simulated: bool = False,
    progress: Callable[[str, int, int], None] | None = None,
) -> FusionStudy:
    """Train every variant with every seed (same settings), score the test sequences, write the tables."""
    base = base or FusionTrainConfig()
    out = Path(out_dir)
    study = FusionStudy(simulated=simulated)
    for variant in variants:
        for seed in seeds:
            config = replace(base, variant=variant, seed=seed)
            label = f"{variant} seed {seed}"

            def on_epoch(done: int, total: int, label: str = label) -> None:
                if progress:
                    progress(label, done, total)

            run = train_fusion(
                sequences["train"], sequences["val"], config, out / variant / f"seed{seed}", progress=on_epoch
            )
            assert run.checkpoint is not None
            state, sidecar = load_state(run.checkpoint)
            model = MSTCN(MSTCNConfig(**sidecar["network"]))
            model.load_state_dict(state)
            scores = [
                score_session(
                    predict(model, seq, variant), seq.positions_mm, seq.labels, session=seq.session_id
                )
                for seq in sequences["test"]
            ]
            study.scores.setdefault(variant, {})[seed] = scores
            study.checkpoints.setdefault(variant, {})[seed] = str(run.checkpoint)
    write_fusion_study(study, out, base, seeds)
    return study


def table_iv_markdown(study: FusionStudy, seed: int) -> str:
    rows = {METHOD_NAMES[v]: by_seed[seed] for v, by_seed in study.scores.items()}
    return table_iv(rows).to_markdown()


def write_fusion_study(study: FusionStudy, out: Path, base: FusionTrainConfig, seeds: Sequence[int]) -> None:
    """fusion.md (Table IV per seed; correct levels, mean ± std over seeds) and fusion.json, written whole."""
    out.mkdir(parents=True, exist_ok=True)
    data = (
        "SIMULATED sessions (spinefuse.sim), not recordings of people"
        if study.simulated
        else "recorded sessions"
    )
    lines = [f"# Fusion study\n\nData: {data}. Settings: {asdict(base)}.\n"]
    correct = study.correct_by_seed()
    lines.append("| method | correctly classified levels per seed | mean ± std over seeds |\n|---|---|---|")
    for variant, counts in correct.items():
        total = sum(s.n_levels for s in next(iter(study.scores[variant].values())))
        lines.append(
            f"| {METHOD_NAMES[variant]} | {', '.join(f'{c}/{total}' for c in counts)} | "
            f"{np.mean(counts):.1f} ± {np.std(counts):.1f} of {total} |"
        )
    for seed in seeds:
        lines.append(f"\n## Table IV, seed {seed}\n\n{table_iv_markdown(study, seed)}")
    doc = {
        "simulated": study.simulated,
        "settings": asdict(base),
        "correct_by_seed": correct,
        "checkpoints": study.checkpoints,
        "sessions": {
            v: {str(s): [x.to_dict() for x in per] for s, per in by_seed.items()}
            for v, by_seed in study.scores.items()
        },
    }
    for name, content in (
        ("fusion.md", "\n".join(lines) + "\n"),
        ("fusion.json", json.dumps(doc, indent=2, default=str)),
    ):
        tmp = out / f".{name}.partial"
        tmp.write_text(content)
        os.replace(tmp, out / name)
