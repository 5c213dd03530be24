"""Online levels (issue 23): the streaming localiser replayed on held-out SIMULATED sessions of every
randomisation family and on the real CSV scan (no labels there).

    python examples/online_levels.py [--subjects 6] [--seed 3000] [--update-every 0.25] \
        [--families paper,invivo] [--work /tmp/online-levels] \
        [--out examples/results/online_levels_simulated.md]

For each family of `spinefuse.sim` a held-out Dataset-2-like cohort is simulated (one scan per subject at the
paper's optimal parameters, frames 128×96, cohort seed `--seed`: not the shipped bundle's training seed 0
nor the validation seed 2000 the streaming thresholds were chosen on), and each session is replayed with
`spinefuse.replay.replay_session` (rate 0, an update every `--update-every` s) with the shipped bundle.
Reported per family: committed levels and the share correct at the end (IoU > 0.5 with the label of that
name), labelled levels committed, levels named before the probe reached their labelled start / passed their
labelled end, renamings (a committed slot whose name changed between updates), median commit latency (probe
position at commit − the level's labelled end [mm]), per-update compute time. The real CSV
(`../shared/external/spine-us/Move_thread_output0.csv`) has no labels: its commits, renamings and agreement
with the offline levels at the end. `capture --target` was not measured (see the report).
"""

from __future__ import annotations

import argparse
import json
import logging
import shlex
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from spinefuse.errors import SpinefuseError
from spinefuse.replay import ReplayOptions, ReplayResult, replay_session
from spinefuse.studies.provenance import Provenance

REAL_CSV = (
    Path(__file__).resolve().parents[2] / "shared" / "external" / "spine-us" / "Move_thread_output0.csv"
)


def _iou(a: tuple[float, float], b: tuple[float, float]) -> float:
    inter = max(0.0, min(a[1], b[1]) - max(a[0], b[0]))
    union = max(a[1], b[1]) - min(a[0], b[0])
    return inter / union if union > 0 else 0.0


def renamings(result: ReplayResult) -> int:
    """Committed slots whose name differs from the name first committed there, over all updates."""
    first: dict[int, str] = {}
    count = 0
    for u in result.updates:
        for k, c in enumerate(u.committed):
            if first.setdefault(k, c.level) != c.level:
                count += 1
    return count


def session_metrics(result: ReplayResult, labels: dict[str, tuple[float, float]] | None) -> dict[str, Any]:
    final = result.updates[-1].committed if result.updates else ()
    out: dict[str, Any] = {
        "committed": [(c.level, round(c.start_mm, 1), round(c.end_mm, 1)) for c in final],
        "renamings": renamings(result),
        "update_ms": [u.compute_s * 1e3 for u in result.updates],
    }
    if labels is None:
        return out
    correct = before_start = before_end = 0
    latency: list[float] = []
    for c in final:
        lab = labels.get(c.level)
        if lab is not None and _iou((c.start_mm, c.end_mm), lab) > 0.5:
            correct += 1
            latency.append(c.committed_probe_mm - lab[1])
        before_start += lab is None or c.committed_probe_mm < lab[0]
        before_end += lab is None or c.committed_probe_mm < lab[1]
    out.update(
        labelled=len(labels),
        correct=correct,
        before_start=before_start,
        before_end=before_end,
        latency_mm=latency,
    )
    return out


def simulate(family: str, seed: int, subjects: int, work: Path) -> list[Path]:
    from spinefuse.sim import get_family
    from spinefuse.sim.cohort import run_plan
    from spinefuse.sim.corruptions import CorruptionRates
    from spinefuse.sim.session import SimulationConfig
    from spinefuse.studies.unseen import optimal_plans

    base = SimulationConfig(frame_size=(128, 96), corruptions=CorruptionRates.preset("paper"))
    fam = get_family(family)
    paths = []
    for plan in optimal_plans(family, seed, subjects):
        path = work / family / plan.relative_path
        if not path.exists():
            run_plan(plan, work / family, base, None if fam.draws_nothing else fam)
        paths.append(path)
    return paths


def _median(values: list[float]) -> str:
    return f"{statistics.median(values):.1f}" if values else "—"


def report(
    rows: dict[str, list[dict[str, Any]]],
    real: dict[str, Any] | None,
    args: argparse.Namespace,
    header: Provenance,
) -> str:
    lines = [
        "# Online levels: the streaming localiser on held-out sessions (SIMULATED) and the real CSV",
        "",
        header.markdown(),
        "SIMULATED: every labelled figure below comes from `spinefuse.sim` sessions, not recordings of "
        "people.",
        "",
        f"Held-out cohorts: {args.subjects} subjects per family, cohort seed {args.seed} (bundle trained on "
        "seed 0; streaming thresholds chosen on seed 2000), frames 128×96, the paper's optimal set point and "
        "20 mm/s (fast-scan: its own speed); `replay_session` at rate 0, an update every "
        f"{args.update_every:g} s; "
        "streaming settings: `StreamingConfig()` defaults (`spinefuse/fusion/streaming.py`).",
        "",
        "| family | sessions | labelled levels | committed | correct (IoU > 0.5) | named before start "
        "| named before end | renamings | median latency [mm] | update p50 / max [ms] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    total: dict[str, Any] = {k: 0 for k in ("n", "lab", "com", "ok", "bs", "be", "ren")}
    all_lat: list[float] = []
    all_ms: list[float] = []
    for family, sessions in rows.items():
        lab = sum(s["labelled"] for s in sessions)
        com = sum(len(s["committed"]) for s in sessions)
        ok = sum(s["correct"] for s in sessions)
        bs = sum(s["before_start"] for s in sessions)
        be = sum(s["before_end"] for s in sessions)
        ren = sum(s["renamings"] for s in sessions)
        lat = [v for s in sessions for v in s["latency_mm"]]
        ms = [v for s in sessions for v in s["update_ms"]]
        for k, v in zip(total, (len(sessions), lab, com, ok, bs, be, ren), strict=True):
            total[k] += v
        all_lat += lat
        all_ms += ms
        pct = f"{ok}/{com} ({100 * ok / com:.0f} %)" if com else "0/0"
        lines.append(
            f"| {family} | {len(sessions)} | {lab} | {com} | {pct} | {bs} | {be} | {ren} | {_median(lat)} | "
            f"{_median(ms)} / {max(ms, default=0):.0f} |"
        )
    com, ok = total["com"], total["ok"]
    lines.append(
        f"| **all** | {total['n']} | {total['lab']} | {com} | {ok}/{com} ({100 * ok / max(com, 1):.0f} %) | "
        f"{total['bs']} | {total['be']} | {total['ren']} | {_median(all_lat)} | {_median(all_ms)} / "
        f"{max(all_ms, default=0):.0f} |"
    )
    p50 = statistics.median(all_ms) if all_ms else float("nan")
    lines += [
        "",
        f"Per-update compute p50 {p50:.0f} ms for an update every {args.update_every * 1e3:.0f} ms of "
        "stream: "
        f"{args.update_every * 1e3 / p50:.1f}× real time (target ≥ 10×), measured on this machine's 2 shared "
        "CPU cores.",
        "",
        "Targets (issue 23): ≥ 95 % of committed levels correct; 0 named before the probe reaches them; 0 "
        "renamings; median latency ≤ 10 mm; `capture --target` within 5 mm on ≥ 90 %; ≥ 10× real time.",
        "",
        "`capture --target` stop error: not measured (the online stop in `capture --target` is not built; "
        "the capture still scans the whole line and goes to the offline level).",
        "",
    ]
    if real is not None:
        lines += [
            "## Real scan (no labels): `../shared/external/spine-us/Move_thread_output0.csv`",
            "",
            f"Committed at the end: {real['committed'] or 'none'}; renamings: {real['renamings']}; "
            f"offline (`analyze`) levels found: {real['offline']}; committed levels that match the offline "
            f"level of that name (IoU > 0.5): {real['agree']}/{len(real['committed'])}; update p50 "
            f"{_median(real['update_ms'])} ms, max {max(real['update_ms'], default=0):.0f} ms.",
            "",
            "Commits as they happened (level, probe position at commit [mm], time [s]): "
            + (", ".join(f"{c[0]} at {c[1]:.0f} mm / {c[2]:.1f} s" for c in real["when"]) or "none"),
            "",
        ]
    lines += [
        "## Per session",
        "",
        "| family | session | labelled | committed at the end | correct |",
        "|---|---|---|---|---|",
    ]
    for family, sessions in rows.items():
        for s in sessions:
            lines.append(
                f"| {family} | {s['session']} | {s['labelled']} | "
                + (" ".join(f"{a} [{b:g}, {c:g}]" for a, b, c in s["committed"]) or "none")
                + f" | {s['correct']} |"
            )
    return "\n".join(lines) + "\n"


def main() -> int:
    from spinefuse.fusion.bundle import load_default_bundle
    from spinefuse.io import open_session
    from spinefuse.sim import list_families

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--families", default="", help=f"comma-separated; default all: {','.join(list_families())}"
    )
    parser.add_argument("--subjects", type=int, default=6)
    parser.add_argument("--seed", type=int, default=3000)
    parser.add_argument("--update-every", type=float, default=0.25, help="[s] of stream between updates")
    parser.add_argument("--work", type=Path, help="keep the simulated sessions here (default: temporary)")
    parser.add_argument("--no-real", action="store_true", help="skip the real CSV")
    parser.add_argument("--out", type=Path, default=Path("examples/results/online_levels_simulated.md"))
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    log = logging.getLogger("online_levels")
    command = "python examples/online_levels.py " + shlex.join(sys.argv[1:])
    families = [f for f in args.families.split(",") if f] or list(list_families())
    if args.seed in (0, 2000):
        print("error: seeds 0 (training) and 2000 (validation) are not held out", file=sys.stderr)
        return 2
    start = time.perf_counter()
    try:
        from spinefuse.models import SHIPPED_BUNDLE
        from spinefuse.studies.provenance import bundle_sha256, git_commit

        header = Provenance(
            command, git_commit(), "spinefuse/models/default_bundle", bundle_sha256(SHIPPED_BUNDLE)
        )
        bundle = load_default_bundle(None)
        options = ReplayOptions(rate=0.0, update_every_s=args.update_every)
        rows: dict[str, list[dict[str, Any]]] = {}
        with tempfile.TemporaryDirectory(prefix="spinefuse-online-") as tmp:
            work = args.work or Path(tmp)
            for family in families:
                rows[family] = []
                for path in simulate(family, args.seed, args.subjects, work):
                    session = open_session(path)
                    labels = {
                        s.level: (float(s.start_mm), float(s.end_mm))
                        for s in (session.labels.levels if session.labels else ())
                        if s.start_mm is not None and s.end_mm is not None
                    }
                    result = replay_session(path, bundle, options)
                    metrics = session_metrics(result, labels)
                    metrics["session"] = f"{path.parent.name}/{path.stem}"
                    rows[family].append(metrics)
                    log.info("%s %s: %s", family, metrics["session"], metrics["committed"])
        real = None
        if not args.no_real and REAL_CSV.exists():
            result = replay_session(REAL_CSV, bundle, options)
            real = session_metrics(result, None)
            final = result.updates[-1].committed if result.updates else ()
            fusion = result.offline.get("fusion")
            offline = {lv.level: (lv.start_mm, lv.end_mm) for lv in fusion.found} if fusion else {}
            real["offline"] = {k: (round(a), round(b)) for k, (a, b) in offline.items()}
            real["agree"] = sum(
                c.level in offline and _iou((c.start_mm, c.end_mm), offline[c.level]) > 0.5 for c in final
            )
            real["when"] = [(c.level, c.committed_probe_mm, c.committed_t_s) for c in final]
    except (SpinefuseError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    raw = {"provenance": header.to_dict(), "families": rows, "real": real}
    args.out.with_suffix(".json").write_text(json.dumps(raw, indent=1, default=str))
    text = report(rows, real, args, header)
    args.out.write_text(text)
    print(f"wrote {args.out} in {time.perf_counter() - start:.0f} s")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
