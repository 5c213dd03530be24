"""Which filter preset and which fusion design the default bundle uses, chosen on validation. SIMULATED.

    python examples/fusion_designs.py [--presets spatial,authors-code] [--work DIR] \
        [--out examples/results/fusion_designs_simulated.md]

For each signal preset the default recipe (`spinefuse train default`) is trained into WORK/PRESET; the
recipe itself fits the late and gated designs and scores early, early-dropout, late and gated fusion on
its validation subjects, as recorded and with one input made noisy or flat in part (`train.designs`).
The preset whose chosen design gets the most validation levels right is the one to ship; the held-out
test scores of each bundle are listed after the choice, for the record, and played no part in it.
"""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
from pathlib import Path
from typing import Any

from spinefuse.errors import SpinefuseError
from spinefuse.fsutil import read_json, write_atomic
from spinefuse.notice import SIMULATED
from spinefuse.signals.settings import SignalSettings
from spinefuse.studies.provenance import Provenance, git_commit
from spinefuse.train.default import DefaultModelsConfig, train_default_models

VARIANT_NAMES = {"force": "force-only", "us": "US-only", "fusion": "fusion (early, the paper's)"}


def _train(preset: str, work: Path, log: logging.Logger) -> dict[str, Any]:
    target = work / preset
    if not (target / "bundle.json").is_file():
        log.info("training the default recipe with the %s preset into %s", preset, target)
        train_default_models(target, DefaultModelsConfig(signals=SignalSettings.preset(preset)))
    doc: dict[str, Any] = read_json(target / "bundle.json", what="model bundle description")
    return doc


def _report(docs: dict[str, dict[str, Any]], chosen: str, command: str) -> str:
    lines = [
        f"# Filter preset and fusion design of the default bundle, chosen on validation ({SIMULATED})",
        "",
    ]
    lines.append(Provenance(command, git_commit()).markdown())
    lines += [
        f"Every figure is on {SIMULATED} sessions of the default recipe's training families. Levels right",
        "count IoU > 0.5 with the label; an abstained level is not found.",
        "",
        "## Validation (what the choice is made on)",
        "",
        "Fusion designs on the validation sessions, summed over the perturbations of"
        " `spinefuse.train.designs` (as recorded; one input with noise of its own standard deviation;"
        " one input's middle third flat):",
        "",
        "| preset | design | levels right | " + " | ".join(_perturbations(docs)) + " | NLL |",
        "|---|---|---|" + "---|" * len(_perturbations(docs)) + "---|",
    ]
    for preset, doc in docs.items():
        design = doc.get("fusion_design") or {}
        validation = design.get("validation") or {}
        total = validation.get("labelled_levels", 0)
        for name, fig in (validation.get("candidates") or {}).items():
            mark = " **(chosen)**" if name == design.get("name") else ""
            per = fig.get("by_perturbation") or {}
            n_per = total // max(len(per), 1)
            cells = " | ".join(f"{per.get(p, 0)}/{n_per}" for p in _perturbations(docs))
            lines.append(
                f"| {preset} | {name}{mark} | {fig['correct_levels']}/{total} | {cells} | {fig['nll']:.3f} |"
            )
    lines += ["", "Localisers' validation levels right at their chosen epoch (raw per-sample argmax):", ""]
    lines += [
        "| preset | " + " | ".join(VARIANT_NAMES.values()) + " |",
        "|---|" + "---|" * len(VARIANT_NAMES),
    ]
    for preset, doc in docs.items():
        per = doc["trained_on"]["held_out"]["localisers"]
        lines.append(
            f"| {preset} | "
            + " | ".join(str(per.get(v, {}).get("val_correct_levels", "–")) for v in VARIANT_NAMES)
            + " |"
        )
    lines += [
        "",
        f"**Chosen: `{chosen}`** (the preset whose chosen fusion design gets the most validation levels"
        " right).",
        "",
        "## Held-out test subjects, for the record (not used for any choice)",
        "",
        "Every test recording through `spinefuse analyze` with its defaults (signal check on):",
        "",
        "| preset | family | force-only | US-only | fusion (bundle's design) | "
        + " | ".join(f"fusion {d}" for d in _designs(docs))
        + " |",
        "|---|---|---|---|---|" + "---|" * len(_designs(docs)),
    ]
    for preset, doc in docs.items():
        record = doc["trained_on"]
        for family, entry in record["held_out_by_family"].items():
            if "in_family_test" in entry:
                scores = entry["in_family_test"]
                designs = scores.get("fusion_designs") or {}
            else:
                scores = (entry.get("test") or {}).get("localisers") or {}
                designs = (entry.get("test") or {}).get("fusion_designs") or {}
            cells = [_count(scores.get(v)) for v in ("force", "us", "fusion")]
            cells += [_count(designs.get(d)) for d in _designs(docs)]
            lines.append(f"| {preset} | {family} | " + " | ".join(cells) + " |")
        pooled = record["held_out"]
        cells = [_count(pooled["localisers"].get(v)) for v in ("force", "us", "fusion")]
        cells += [_count((pooled.get("fusion_designs") or {}).get(d)) for d in _designs(docs)]
        lines.append(f"| {preset} | all training families | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _perturbations(docs: dict[str, dict[str, Any]]) -> list[str]:
    for doc in docs.values():
        found = ((doc.get("fusion_design") or {}).get("validation") or {}).get("perturbations")
        if found:
            return list(found)
    return []


def _designs(docs: dict[str, dict[str, Any]]) -> list[str]:
    for doc in docs.values():
        found = doc["trained_on"]["held_out"].get("fusion_designs")
        if found:
            return list(found)
    return []


def _count(entry: dict[str, Any] | None) -> str:
    if not entry:
        return "–"
    return f"{entry['correct_levels']}/{entry['levels']}"


def _validation_total(doc: dict[str, Any]) -> int:
    design = doc.get("fusion_design") or {}
    candidates = (design.get("validation") or {}).get("candidates") or {}
    return int(candidates.get(design.get("name"), {}).get("correct_levels", 0))


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--presets", default="spatial,authors-code", help="signal presets to compare")
    parser.add_argument("--work", type=Path, default=Path("/tmp/spinefuse-fusion-designs"), help="bundles")
    parser.add_argument("--out", type=Path, default=Path("examples/results/fusion_designs_simulated.md"))
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    log = logging.getLogger("fusion_designs")
    command = "python examples/fusion_designs.py " + shlex.join(sys.argv[1:])
    try:
        docs = {p.strip(): _train(p.strip(), args.work, log) for p in args.presets.split(",") if p.strip()}
    except SpinefuseError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    chosen = max(docs, key=lambda p: _validation_total(docs[p]))
    write_atomic(args.out, _report(docs, chosen, command))
    print(args.out.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
