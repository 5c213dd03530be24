"""Is fusion at least as good as the better single modality? The paper's claim, tested on SIMULATED data.

    python examples/fusion_claim.py --manifest cohort/cohort.manifest.json --cnn cnn/final/best.safetensors \
        --out claim/ [--epochs 15] [--seeds 3] [--signals authors-code]

The cohort is simulated (`spinefuse simulate cohort --preset paper --datasets 1,2`, corruptions on at the
'paper' rates); the frame CNN is one trained on its Dataset 1 (`spinefuse train cnn`). Force-only,
US-only and fusion MS-TCNs are trained alike on the Dataset 2 training subjects (epoch chosen on the
validation subjects) and tested on the held-out test subjects: at the paper's optimal parameters (10/15 N
by BMI, 20 mm/s: the paper's Table IV) and at every set point and speed (harder: 2 N contact, 40 mm/s).
Fusion is compared with each single modality on the test levels, with the test subject as the unit
(`spinefuse.evaluate.compare`: per subject, levels fusion got minus levels the other got; exact sign-flip
permutation test of those differences, the sign test over subjects beside it, and a bootstrap interval of
the difference in levels correct resampling subjects with a fixed seed). Every comparison of claim.md (each
seed, both test sets, against force and against US) is Holm-adjusted together; identical per-level results
are reported as ties, fewer than 5 test subjects give "insufficient data", and every conclusion is computed
from those numbers. Writes claim.md (the comparisons per seed and test set, correct levels by condition,
the no-signal position prior, every missed level with its session's conditions; levels decoded under the
anatomical order beside the raw per-sample argmax; calibration before/after temperature scaling) and the
fusion study files under study/ (with the reliability diagram, study/reliability.png). The signals of the
sessions are cached in sequences-<signals>.npz (computing them is most of the time), keyed by the SHA-256
of the cohort manifest, the frame CNN (weights and sidecar) and the signal settings
(sequences-<signals>.npz.cache-key.json): a cache made from other inputs is computed again.
Nothing here is tuned to make fusion win: the simulator, recipe and settings are the project's defaults.
"""

from __future__ import annotations

import argparse
import json
import logging
import shlex
import sys
from pathlib import Path

import numpy as np

from spinefuse import __version__
from spinefuse.evaluate.compare import CompareConfig, PairedComparison, adjust_claims, fusion_claim
from spinefuse.evaluate.levels import SessionScores, table_iv
from spinefuse.fsutil import CacheStamp, cached
from spinefuse.io import Labels
from spinefuse.io.manifest import read_manifest
from spinefuse.levels.scheme import METHOD_NAMES
from spinefuse.models.checkpoint import file_sha256, sidecar_of
from spinefuse.protocol import is_optimal
from spinefuse.signals.settings import SignalSettings
from spinefuse.studies.fusion import (
    StudyData,
    calibration_markdown,
    comparison_caption,
    load_sequences,
    run_fusion_study,
)
from spinefuse.studies.provenance import provenance
from spinefuse.train.fusion import FusionTrainConfig, Sequence1D


def save(data: StudyData, path: Path) -> None:
    arrays: dict[str, np.ndarray] = {}
    index = []
    for split, seqs in data.sequences.items():
        for k, s in enumerate(seqs):
            key = f"{split}-{k}"
            index.append(
                {
                    "key": key,
                    "split": split,
                    "session_id": s.session_id,
                    "subject_id": s.subject_id,
                    "labels": s.labels.to_dict() if s.labels else None,
                }
            )
            arrays[f"{key}.positions"] = s.positions_mm
            arrays[f"{key}.inputs"] = s.inputs
            arrays[f"{key}.classes"] = s.classes
            arrays[f"{key}.valid"] = s.valid
    meta = {"index": index, "simulated": data.simulated, "conditions": data.conditions}
    np.savez_compressed(path, meta=np.array(json.dumps(meta)), **arrays)


def load(path: Path) -> StudyData:
    z = np.load(path)
    meta = json.loads(str(z["meta"]))
    out: dict[str, list[Sequence1D]] = {"train": [], "val": [], "test": []}
    for e in meta["index"]:
        k = e["key"]
        labels = Labels.from_dict(e["labels"]) if e["labels"] else None
        out[e["split"]].append(
            Sequence1D(
                e["session_id"],
                e["subject_id"],
                z[f"{k}.positions"],
                z[f"{k}.inputs"],
                z[f"{k}.classes"],
                z[f"{k}.valid"],
                labels,
            )
        )
    return StudyData(out, meta["simulated"], meta["conditions"])


def sequence_parts(manifest: Path, cnn: Path, settings: SignalSettings) -> dict[str, object]:
    """What the cached sequences depend on: the cohort (its manifest's content: subjects, seeds, frame
    size, sessions), the frame CNN (weights and sidecar), the signal settings and what is loaded."""
    sidecar = sidecar_of(cnn)
    return {
        "what": "fusion-claim sequences (dataset 2, every test session)",
        "cohort_manifest_sha256": file_sha256(manifest),
        "frame_cnn_sha256": file_sha256(cnn),
        "frame_cnn_sidecar_sha256": file_sha256(sidecar) if sidecar.is_file() else None,
        "signals": settings.to_dict(),
        "dataset": 2,
        "test_sessions": "all",
        "spinefuse": __version__,
    }


def counts(per: list[SessionScores], keep: set[str]) -> tuple[int, int]:
    chosen = [s for s in per if s.session in keep]
    return sum(s.n_correct for s in chosen), sum(s.n_levels for s in chosen)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--manifest", type=Path, required=True)
    parser.add_argument("--cnn", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--epochs", type=int, default=15)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--signals", default="authors-code")
    args = parser.parse_args()
    logging.basicConfig(format="%(message)s")
    logging.getLogger("spinefuse.cache").setLevel(logging.INFO)  # which caches are reused or made again
    args.out.mkdir(parents=True, exist_ok=True)
    settings = SignalSettings.preset(args.signals)
    cache = args.out / f"sequences-{args.signals}.npz"

    def compute() -> StudyData:
        made = load_sequences(args.manifest, args.cnn, 2, settings=settings, test_sessions="all")
        save(made, cache)
        return made

    stamp = CacheStamp(cache, sequence_parts(args.manifest, args.cnn, settings))
    data = cached(stamp, compute, lambda: load(cache), what="sequences")
    manifest = read_manifest(args.manifest)
    entries = {s.session_id: s for s in manifest.sessions}
    test_ids = [s.session_id for s in data.sequences["test"]]
    optimal = {
        i
        for i in test_ids
        if is_optimal(
            manifest.bmi.get(entries[i].subject_id), entries[i].force_setpoint_n, entries[i].speed_mm_s
        )
    }
    seeds = tuple(range(args.seeds))
    compare = CompareConfig(seed=0)
    study = run_fusion_study(
        data.sequences,
        args.out / "study",
        seeds=seeds,
        base=FusionTrainConfig(epochs=args.epochs),
        simulated=data.simulated,
        settings=settings,
        conditions=data.conditions,
    )
    lines = [
        "# Fusion against each single modality, over test subjects (SIMULATED data)\n",
        provenance("python examples/fusion_claim.py " + shlex.join(sys.argv[1:])).markdown(),
        f"Cohort: {args.manifest} (simulated, corruptions on); frame CNN {args.cnn}; "
        f"signals '{args.signals}'; "
        f"{args.epochs} epochs per run, seeds {list(seeds)}; train {len(data.sequences['train'])} / val "
        f"{len(data.sequences['val'])} sequences; test subjects "
        f"{sorted({s.subject_id for s in data.sequences['test']})}.\n",
    ]
    conditions = sorted({(entries[i].force_setpoint_n, entries[i].speed_mm_s) for i in test_ids})
    test_sets = (
        ("optimal parameters (the paper's Table IV protocol)", optimal),
        ("every set point and speed", set(test_ids)),
    )
    # every comparison of the report (test sets × seeds × {force, US}) is one Holm family
    unadjusted: dict[tuple[str, int], list[PairedComparison]] = {}
    for name, keep in test_sets:
        for seed in seeds:
            by_method = {
                METHOD_NAMES[v]: [s for s in study.scores[v][seed] if s.session in keep]
                for v in ("fusion", "force", "us")
            }
            unadjusted[(name, seed)] = fusion_claim(
                by_method, subjects=study.subjects, config=compare, adjust=False
            )[0]
    claims = adjust_claims(unadjusted)
    for name, keep in test_sets:
        lines.append(f"\n## Test sessions at {name}: {len(keep)} sessions\n")
        lines.append(
            "| seed | force | US | fusion | force raw | US raw | fusion raw | position prior "
            "| fusion vs force | fusion vs US | conclusion |\n|---|---|---|---|---|---|---|---|---|---|---|"
        )
        sentences = []
        for seed in seeds:
            c = {v: counts(study.scores[v][seed], keep) for v in ("force", "us", "fusion")}
            r = {v: counts(study.raw_scores[v][seed], keep) for v in ("force", "us", "fusion")}
            prior = counts(study.prior, keep)
            pairs, conclusion = claims[(name, seed)]
            cells = [
                f"{p.verdict} ({p.difference:+d}, {p.n_subjects} subjects, p = {p.p_value:.2g}, Holm p = "
                f"{p.p_verdict:.2g}, [{p.ci_low:+.0f}, {p.ci_high:+.0f}])"
                for p in pairs
            ]
            lines.append(
                f"| {seed} | "
                + " | ".join(f"{a}/{b}" for a, b in [*c.values(), *r.values()])
                + f" | {prior[0]}/{prior[1]} | "
                + " | ".join(cells)
                + f" | {conclusion} |"
            )
            sentences += [f"- seed {seed}: {p.sentence()}" for p in pairs]
        lines.append("\n" + comparison_caption(compare) + "\n\n" + "\n".join(sentences))
        rows, raw = (
            {
                METHOD_NAMES[v]: [s for s in source[v][0] if s.session in keep]
                for v in ("force", "us", "fusion")
            }
            for source in (study.scores, study.raw_scores)
        )
        lines.append(
            "\nTable IV layout, seed 0 (decoded under the anatomical order; raw argmax below each):\n\n"
            + table_iv(rows, raw=raw).to_markdown()
        )
    lines.append("\n## Correct levels by condition (seed 0; force / US / fusion / prior)\n")
    lines.append("| set point [N] | speed [mm/s] | force | US | fusion | prior |\n|---|---|---|---|---|---|")
    for f, v in conditions:
        keep = {i for i in test_ids if (entries[i].force_setpoint_n, entries[i].speed_mm_s) == (f, v)}
        cells = [counts(study.scores[m][0], keep) for m in ("force", "us", "fusion")] + [
            counts(study.prior, keep)
        ]
        lines.append(f"| {f:g} | {v:g} | " + " | ".join(f"{a}/{b}" for a, b in cells) + " |")
    lines.append(
        "\n## Calibration (all test sessions; reliability diagram: study/reliability.png)\n\n"
        + calibration_markdown(study)
    )
    lines.append(
        f"\nEvery missed level, per method and seed, with the conditions: {args.out / 'study' / 'fusion.md'}."
    )
    (args.out / "claim.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
