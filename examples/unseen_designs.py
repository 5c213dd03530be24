"""Fusion by each design on every randomisation family, and with one input taken out. SIMULATED data only.

    python examples/unseen_designs.py WORK [--models spinefuse/models/default_bundle] \
        [--out examples/results/unseen_designs_simulated.md]

WORK is the `--work` folder of `examples/unseen_families.py` (one folder of simulated recordings per
family, made with a seed other than the bundle's). Every recording is run through `spinefuse analyze` with
its defaults (signal check on; abstained levels are not found; `spinefuse.train.heldout`), with fusion by
every design beside the bundle's own, and again with each input taken out of the recording (as one
without that stream is analysed). Per family the Table IV layout gets a row per design; fusion (the
bundle's design) is compared with each single modality over subjects (`spinefuse.evaluate.compare`:
sign-flip permutation test, bootstrap interval over subjects; Holm over every comparison of the report).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any

from spinefuse.errors import SpinefuseError
from spinefuse.evaluate.compare import CompareConfig, adjust_claims, fusion_claim
from spinefuse.evaluate.levels import SessionScores, table_iv
from spinefuse.fsutil import write_atomic
from spinefuse.fusion.bundle import load_bundle
from spinefuse.fusion.designs import DESIGNS
from spinefuse.io import open_session
from spinefuse.levels.scheme import METHOD_NAMES
from spinefuse.models import SHIPPED_BUNDLE
from spinefuse.studies.fusion import comparison_caption
from spinefuse.studies.provenance import provenance
from spinefuse.train.default import DefaultModelsConfig
from spinefuse.train.heldout import (
    HeldOutRecording,
    InputRemoved,
    PipelineScores,
    pipeline_scores,
    removed_table,
)


def _recordings(folder: Path) -> list[HeldOutRecording]:
    out = []
    for path in sorted(folder.rglob("*.mcap")):
        meta = open_session(path).metadata
        session = f"{folder.name}/{meta.get('session_id') or path.stem}"
        out.append(HeldOutRecording(path, session, f"{folder.name}/{meta.get('subject_id') or path.stem}"))
    return out


def _rows(scored: PipelineScores) -> dict[str, list[SessionScores]]:
    rows: dict[str, list[SessionScores]] = {
        METHOD_NAMES[v]: scored.decoded[v] for v in ("force", "us", "fusion")
    }
    for name, scores in scored.designs.items():
        rows[f"{METHOD_NAMES['fusion']} ({name})"] = scores
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("work", type=Path, help="the --work folder of examples/unseen_families.py")
    parser.add_argument("--models", type=Path, default=SHIPPED_BUNDLE)
    parser.add_argument("--out", type=Path, default=Path("examples/results/unseen_designs_simulated.md"))
    args = parser.parse_args()
    command = "python examples/unseen_designs.py " + shlex.join(sys.argv[1:])
    try:
        bundle = load_bundle(args.models)
        trained_families = set(
            (bundle.info.trained_on.record if bundle.info.trained_on else {}).get("families", [])
        )
        families = sorted(p for p in args.work.iterdir() if p.is_dir())
        scored = {}
        for folder in families:
            recordings = _recordings(folder)
            if recordings:
                scored[folder.name] = pipeline_scores(bundle, recordings, designs=DESIGNS, removals=True)
                print(f"{folder.name}: {len(recordings)} recordings", flush=True)
    except (SpinefuseError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    unseen = [f for f in scored if f not in trained_families]
    if not scored or not unseen:
        what = "no recording (*.mcap)" if not scored else "no family the bundle was not trained on"
        print(
            f"error: {args.work} holds {what}; run examples/unseen_families.py --work first", file=sys.stderr
        )
        return 2
    compare = CompareConfig(seed=0)
    subjects: dict[str, dict[str, str]] = {}
    for family, folder in ((f.name, f) for f in families if f.name in scored):
        subjects[family] = {r.session_id: r.subject_id for r in _recordings(folder)}
    pooled_rows: dict[str, list[SessionScores]] = {}
    for s in scored.values():
        for name, rows in _rows(s).items():
            pooled_rows.setdefault(name, []).extend(rows)
    all_subjects = {k: v for per in subjects.values() for k, v in per.items()}
    claims_in: dict[str, Any] = {
        f: fusion_claim(_rows(s), subjects=subjects[f], config=compare, adjust=False)[0]
        for f, s in scored.items()
    }
    unseen_rows = {
        name: [x for f in unseen for x in _rows(scored[f])[name]]
        for name in _rows(next(iter(scored.values())))
    }
    claims_in["families training never saw, pooled"] = fusion_claim(
        unseen_rows, subjects=all_subjects, config=compare, adjust=False
    )[0]
    claims_in["every family, pooled"] = fusion_claim(
        pooled_rows, subjects=all_subjects, config=compare, adjust=False
    )[0]
    claims = adjust_claims(claims_in)
    design = bundle.design.name
    recipe = DefaultModelsConfig().to_dict()
    lines = [
        "# Fusion designs on every randomisation family (SIMULATED)\n",
        provenance(command, args.models).markdown(),
        "**SIMULATED**: every recording comes from spinefuse.sim; these numbers measure how the bundle "
        "generalises across simulated families, not how it does on people.\n",
        f"Bundle `{args.models}`: fusion design `{design}` (chosen on validation; the `Fusion` rows), "
        f"trained on {', '.join(sorted(trained_families)) or 'unknown families'}; the other families "
        f"were never seen in training. Recordings: `{args.work}` (signal preset of the recipe: "
        f"{recipe['signals']['force']['name']}). Every recording through `spinefuse analyze` with its "
        "defaults; abstained levels are not found. `Fusion (early)` is the paper's MS-TCN.\n",
        comparison_caption(compare) + " Holm over every comparison in this report.\n",
    ]

    def section(
        title: str, rows: dict[str, list[SessionScores]], key: str, removed: dict[str, InputRemoved]
    ) -> None:
        pairs, conclusion = claims[key]
        lines.extend([f"## {title}\n", table_iv(rows).to_markdown(), ""])
        if removed:
            lines.extend(["One input taken out of every recording:\n", *removed_table(removed), ""])
        lines.extend([conclusion, "", *[f"- {p.sentence()}" for p in pairs], ""])

    def merged(names: list[str]) -> dict[str, InputRemoved]:
        return {m: InputRemoved.merged([scored[f].removed[m] for f in names]) for m in ("force", "us")}

    section("Every family, pooled", pooled_rows, "every family, pooled", merged(list(scored)))
    section(
        f"Families training never saw, pooled ({', '.join(unseen)})",
        unseen_rows,
        "families training never saw, pooled",
        merged(unseen),
    )
    for family, s in scored.items():
        role = (
            "trained on (its held-out subjects)" if family in trained_families else "never seen in training"
        )
        section(f"{family}: {role}", _rows(s), family, s.removed)
    write_atomic(args.out, "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
