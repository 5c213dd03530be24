"""The frame CNN, the training-free bone cue and both as the ultrasound signal, on SIMULATED sessions.

    python examples/bone_cue_study.py [--families paper,invivo,phantom,lowcontrast,grabber] [--subjects 3] \
        [--seed 2000] [--out examples/results/bone_cue_simulated.md]

For each family, `--subjects` sessions are simulated (frames 128×96, one scan per subject at the paper's
optimal parameters, seeds from `--seed`: not the bundle's training seed 0) and each is read as a user's
recording would be. Per session: the image region (`models.frame_region`), the shipped bundle's frame CNN
on the recorded frames and on the prepared (cropped, overlay-masked) frames, and the bone cue
(`signals.bone_cue`) on the prepared frames. Reported per family:

* per-frame AUC of vertebra (process) against gap frames, from the simulator's labels
  (`train.data.frame_classes`), pooled over the family's frames;
* the signal check's verdict (`signals.quality.check_signal`) on the ultrasound signal made from each
  per-frame value with the bundle's filter settings: CNN, cue, and both (their mean);
* US-only levels correctly classified (IoU > 0.5, abstained = not found) by the shipped US-only localiser
  reading each of these signals (it was trained on CNN signals only: a cue signal is outside its training).

Nothing is trained and the bundle is not changed. SIMULATED data only.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from spinefuse.analyze import locate_levels
from spinefuse.fusion.bundle import load_bundle
from spinefuse.io import open_session
from spinefuse.io.session import ScalarTrack
from spinefuse.models import SHIPPED_BUNDLE
from spinefuse.models.frame_region import session_frame_region
from spinefuse.models.scoring import score_frames
from spinefuse.models.scoring_config import ScoringConfig
from spinefuse.notice import SIMULATED
from spinefuse.signals.bone_cue import bone_cue_track
from spinefuse.signals.grid import position_along_mm
from spinefuse.signals.quality import check_signal
from spinefuse.signals.session import session_signals
from spinefuse.signals.ultrasound import ultrasound_signal_from_track
from spinefuse.sim.request import SessionRequest, simulate_requested_session
from spinefuse.studies.provenance import Provenance, provenance
from spinefuse.train.data import frame_classes

CHANNELS = ("cnn_raw", "cnn", "cue", "both")
NAMES = {
    "cnn_raw": "CNN, recorded frames",
    "cnn": "CNN, prepared frames",
    "cue": "bone cue",
    "both": "mean of CNN and cue",
}


def auc(score: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve of `score` for `positive` against the rest (ties count half)."""
    pos, neg = score[positive], score[~positive]
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    order = np.argsort(np.concatenate([pos, neg]), kind="mergesort")
    ranks = np.empty(len(order))
    values = np.concatenate([pos, neg])[order]
    i = 0
    while i < len(values):  # average ranks of ties
        j = i
        while j + 1 < len(values) and values[j + 1] == values[i]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2.0 + 1.0
        i = j + 1
    return float((ranks[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2.0) / (len(pos) * len(neg)))


def study_session(path: Path, bundle: Any) -> dict[str, Any]:
    session = open_session(path)
    assert session.frames is not None and session.labels is not None and session.pose is not None
    classes = frame_classes(session, session.labels)
    region = session_frame_region(session)
    assert region is not None
    prepared = region.prepared_stream(session.frames)
    scoring = ScoringConfig(stride=1)
    values = {
        "cnn_raw": score_frames(bundle.frame_model, session.frames, scoring).per_frame(),
        "cnn": score_frames(bundle.frame_model, prepared, scoring).per_frame(),
        "cue": bone_cue_track(prepared).values,
    }
    values["both"] = (values["cnn"] + values["cue"]) / 2.0
    base = session_signals(session, None, bundle.settings)
    s_mm = position_along_mm(base.axis, session.pose, session.frames.t_ns)
    out: dict[str, Any] = {"session": path.stem, "region": region.to_dict(), "classes": classes.tolist()}
    for name, v in values.items():
        track = ScalarTrack(t_ns=session.frames.t_ns.copy(), values=v, name=name, topic=name)
        us = ultrasound_signal_from_track(track, s_mm, base.grid, bundle.settings.us)
        quality = check_signal(us.values, base.grid.step_mm, "us", valid=us.valid)
        signals = replace(base, us=us)
        methods = locate_levels(session, signals, bundle, path.stem, reliance=False, quality={"us": quality})
        scores = methods["us"].scores
        out[name] = {
            "values": v.tolist(),
            "informative": quality.informative,
            "band_fraction": quality.band_fraction,
            "reason": quality.reason,
            "correct": scores.n_correct if scores is not None else 0,
            "levels": scores.n_levels if scores is not None else 0,
        }
    return out


def summarise(family: str, sessions: list[dict[str, Any]]) -> dict[str, Any]:
    classes = np.concatenate([np.asarray(s["classes"]) for s in sessions])
    keep = classes >= 0
    row: dict[str, Any] = {"family": family, "sessions": len(sessions), "frames": int(keep.sum())}
    for name in CHANNELS:
        v = np.concatenate([np.asarray(s[name]["values"]) for s in sessions])
        per = [
            auc(np.asarray(s[name]["values"])[np.asarray(s["classes"]) >= 0],
                np.asarray(s["classes"])[np.asarray(s["classes"]) >= 0] == 1)
            for s in sessions
        ]  # fmt: skip
        row[name] = {
            "auc_pooled": auc(v[keep], classes[keep] == 1),
            "auc_sessions": per,
            "informative": sum(bool(s[name]["informative"]) for s in sessions),
            "correct": sum(int(s[name]["correct"]) for s in sessions),
            "levels": sum(int(s[name]["levels"]) for s in sessions),
        }
    row["cropped"] = sum(bool(s["region"]["applied"]) for s in sessions)
    row["overlay_masked"] = sum(s["region"]["overlay_pixels"] > 0 for s in sessions)
    return row


def markdown(rows: list[dict[str, Any]], header: Provenance) -> str:
    lines = [
        f"# Frame CNN, bone cue and both as the ultrasound signal ({SIMULATED})",
        "",
        header.markdown(),
        f"{SIMULATED}: every session comes from spinefuse.sim; none is a recording of a person.",
        "",
        "Per-frame AUC: vertebra (process) frames against gap frames, pooled over the family's frames (per "
        "session in brackets). Signal check: sessions whose US signal passes the vertebral-pattern check. "
        "US-only: levels correctly classified by the shipped US-only localiser reading that signal "
        "(abstained = not found; the localiser was trained on CNN signals only). Shipped bundle, not "
        "retrained.",
        "",
        "| family | sessions (cropped / overlay masked) | signal | AUC | signal check | US-only levels |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        for k, name in enumerate(CHANNELS):
            c = r[name]
            per = ", ".join(f"{a:.2f}" for a in c["auc_sessions"])
            head = (
                f"{r['family']} | {r['sessions']} ({r['cropped']} / {r['overlay_masked']})"
                if k == 0
                else " | "
            )
            lines.append(
                f"| {head} | {NAMES[name]} | {c['auc_pooled']:.2f} ({per}) "
                f"| {c['informative']}/{r['sessions']} "
                f"| {c['correct']}/{c['levels']} |"
            )
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--families", default="paper,invivo,phantom,lowcontrast,grabber")
    parser.add_argument("--subjects", type=int, default=3)
    parser.add_argument("--seed", type=int, default=2000)
    parser.add_argument("--models", type=Path, default=SHIPPED_BUNDLE)
    parser.add_argument("--out", type=Path, default=Path("examples/results/bone_cue_simulated.md"))
    args = parser.parse_args()
    bundle = load_bundle(args.models)
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as work:
        for family in args.families.split(","):
            sessions = []
            for k in range(args.subjects):
                seed = args.seed + 100 * k + len(rows)
                path = Path(work) / f"{family}-{k}.mcap"
                request = SessionRequest(family=family, seed=seed, frame_size=(128, 96), subject_id=f"S{k}")
                simulate_requested_session(path, request)
                sessions.append(study_session(path, bundle))
            rows.append(summarise(family, sessions))
            print(f"{family}: done", file=sys.stderr)
    command = "python " + " ".join(shlex.quote(a) for a in sys.argv)
    header = provenance(command, args.models)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(markdown(rows, header))
    doc = {"provenance": header.to_dict(), "simulated": True, "rows": rows}
    args.out.with_suffix(".json").write_text(json.dumps(doc, indent=1))
    print(args.out.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
