"""Filter presets on the default recipe's validation sessions and at other scan speeds: does the vertebral
pattern survive the filter? SIMULATED data only; no model is trained.

    python examples/filter_presets.py [--presets spatial,authors-code] [--speeds 20,28,40] \
        [--out examples/results/filter_presets_simulated.md]

For each preset (`spinefuse.signals.settings.SignalSettings.preset`) the force and ultrasound signals of
the validation subjects of the default recipe's training families are made (frames scored by the shipped
frame CNN) and checked for a vertebral pattern (`spinefuse.signals.quality`: band fraction, autocorrelation
at the dominant period, pass or fail), on the recipe's own sessions (20 mm/s) and on the same subjects
scanned faster. A preset whose cut-offs move with speed and frame rate loses the pattern where its cut-off
passes the vertebral period; one fixed in cycles per mm should not.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from spinefuse.fsutil import write_atomic
from spinefuse.fusion.bundle import load_bundle
from spinefuse.io import open_session
from spinefuse.models import SHIPPED_BUNDLE
from spinefuse.notice import SIMULATED
from spinefuse.signals.session import check_signals, session_signals
from spinefuse.signals.settings import SignalSettings
from spinefuse.studies.provenance import provenance
from spinefuse.train.default import DefaultModelsConfig, _entries, recipe_cohort


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--presets", default="spatial,authors-code")
    parser.add_argument("--speeds", default="20,28,40", help="scan speeds [mm/s]")
    parser.add_argument("--out", type=Path, default=Path("examples/results/filter_presets_simulated.md"))
    args = parser.parse_args()
    command = "python examples/filter_presets.py " + shlex.join(sys.argv[1:])
    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    speeds = [float(v) for v in args.speeds.split(",") if v.strip()]
    frame_model = load_bundle(SHIPPED_BUNDLE).frame_model
    base = DefaultModelsConfig()
    rows: list[str] = []
    with tempfile.TemporaryDirectory(prefix="spinefuse-presets-") as tmp:
        for speed in speeds:
            config = replace(base, speeds_mm_s=(speed,))
            manifests = [
                recipe_cohort(config, f, config.subjects, Path(tmp) / f"{speed:g}" / f)
                for f in config.families
            ]
            val = _entries(manifests, ("val",))[0]["val"]
            sessions = [open_session(e.path) for e in val]
            for preset in presets:
                settings = SignalSettings.preset(preset)
                figures: dict[str, list[tuple[bool, float, float]]] = {"force": [], "us": []}
                for session in sessions:
                    quality = check_signals(session_signals(session, frame_model, settings))
                    for m, q in quality.items():
                        figures[m].append((q.informative, q.band_fraction, q.autocorrelation))
                cells = []
                for m in ("force", "us"):
                    got = figures[m]
                    passed = sum(ok for ok, _, _ in got)
                    band = np.mean([b for _, b, _ in got])
                    auto = np.mean([a for _, _, a in got])
                    cells.append(f"{passed}/{len(got)} | {band:.2f} | {auto:.2f}")
                rows.append(f"| {speed:g} | {preset} | " + " | ".join(cells) + " |")
                print(rows[-1], flush=True)
    lines = [
        f"# Filter presets: the vertebral pattern after the filter ({SIMULATED})\n",
        provenance(command, SHIPPED_BUNDLE).markdown(),
        f"{SIMULATED} validation subjects of the default recipe (families {', '.join(base.families)}; "
        f"{base.subjects} subjects a family, its d2-val split; 10 and 15 N), scanned at each speed; frames "
        "scored by the shipped frame CNN. Per signal: sessions passing the vertebral-pattern check, mean "
        "band fraction (power at 15–60 mm wavelengths), mean autocorrelation at the dominant period. No "
        "model is trained or scored here.\n",
        "| speed [mm/s] | preset | force passed | force band | force autocorr. | US passed | US band | "
        "US autocorr. |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
    ]
    write_atomic(args.out, "\n".join(lines) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
