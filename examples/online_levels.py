"""Online levels (issue 23): the streaming localiser's thresholds chosen on validation sessions, then the
streaming localiser replayed on held-out SIMULATED sessions of every randomisation family, `capture
--target` on the simulated robot, and the real CSV scan (no labels there).

    python examples/online_levels.py [--subjects 6] [--seed 3000] [--val-subjects 6] [--val-seed 2000] \
        [--captures 10] [--capture-seed 5000] [--update-every 0.25] [--families paper,invivo] \
        [--work /tmp/online-levels] [--out examples/results/online_levels_simulated.md]

1. **Choice on validation.** For each family a Dataset-2-like cohort of `--val-subjects` subjects is simulated
   with cohort seed `--val-seed` (one scan per subject at the paper's optimal parameters, frames 128×96) and
   replayed with `spinefuse.replay.replay_session` (rate 0, an update every `--update-every` s) once per
   candidate `check_from_mm`, keeping every update's decoded runs. The commit rule is pure, so each candidate
   (`margin_mm`, `min_confidence`, `confirm_updates`, `max_run_ratio`, `max_spacing_ratio`, `name_by_order`)
   is run over those runs again. Chosen: among the candidates that name nothing before the probe passed its
   labelled end, with ≥ 95 % of committed levels correct and a median latency ≤ 10 mm, the one committing the
   most correct levels (then the lowest latency); when none meets all three, of those naming nothing early the
   one whose precision is surest (the highest lower end of its 95 % Clopper-Pearson interval, then the most
   correct): a wrong level is what the robot must not act on, and a precision measured on a dozen commits
   vouches for little.
2. **Test.** Cohorts of `--subjects` subjects per family with cohort seed `--seed` (neither the bundle's
   training seed 0 nor the validation seed) are replayed with the chosen settings. Reported per family:
   committed levels and the share correct at the end (IoU > 0.5 with the label of that name), levels named
   before the probe reached their labelled start / passed their labelled end, renamings (a committed slot
   whose name changed between updates), median commit latency (probe position at commit − the level's
   labelled end [mm]), per-update compute time, and whether the last update streamed the levels `analyze`
   reports (`ReplayResult.stream_agrees_with_offline`).
3. **capture --target.** `--captures` simulated subjects (`CaptureSetup(seed=k)`, k from `--capture-seed`,
   frames 128×96), each scanned once per target L5 … L1 by `robot.target.capture_at_level` with the chosen
   settings, without the facet sweep (the stop is what is measured): the distance from where the robot
   stopped to the target's labelled centre. A target found only by the whole scan's decode at the scan's
   end ('found after the scan') is stopped over as well and counted apart.
4. **Real CSV** (`../shared/external/spine-us/Move_thread_output0.csv`, no labels): its commits, renamings
   and agreement with the offline levels at the end.
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import shlex
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from spinefuse.errors import SpinefuseError
from spinefuse.fusion.decode import Durations
from spinefuse.fusion.streaming import CommitRule, Run, StreamingConfig
from spinefuse.replay import ReplayOptions, ReplayResult, replay_session
from spinefuse.signals.nulls import binomial_interval
from spinefuse.studies.provenance import Provenance

REAL_CSV = (
    Path(__file__).resolve().parents[2] / "shared" / "external" / "spine-us" / "Move_thread_output0.csv"
)
CHECK_FROM_MM = (0.0, 60.0, 120.0, 1e9)
"""Candidates of `StreamingConfig.check_from_mm` (1e9: the check acts at the last update only)."""
MARGINS_MM = (3.0, 5.0, 8.0)
CONFIDENCES = (0.6, 0.7, 0.8, 0.9)
CONFIRMS = (1, 2)
MAX_RUN_RATIOS = (1.3, 1.5, 2.0, 100.0)
MAX_SPACING_RATIOS = (1.3, 1.5, 100.0)
"""Candidates of `StreamingConfig.max_spacing_ratio` (100: no spacing rule)."""
NAME_BY_ORDER = (False, True)
TARGETS = ("L5", "L4", "L3", "L2", "L1")
Labels = dict[str, tuple[float, float]]
Trace = list[tuple[float, float, tuple[Run, ...]]]
"""Per update: time [s], probe position [mm], decoded runs."""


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


def trace_of(result: ReplayResult) -> Trace:
    return [(u.t_s, u.probe_mm, u.runs) for u in result.updates if u.probe_mm is not None]


def score_commits(committed: list[Any], labels: Labels) -> dict[str, Any]:
    """Correct, premature and latency figures of the levels committed at the end of a stream."""
    correct = before_start = before_end = 0
    latency: list[float] = []
    latency_levels: list[str] = []
    for c in committed:
        lab = labels.get(c.level)
        if lab is not None and _iou((c.start_mm, c.end_mm), lab) > 0.5:
            correct += 1
            latency.append(c.committed_probe_mm - lab[1])
            latency_levels.append(c.level)
        before_start += lab is None or c.committed_probe_mm < lab[0]
        before_end += lab is None or c.committed_probe_mm < lab[1]
    return {
        "labelled": len(labels),
        "correct": correct,
        "before_start": before_start,
        "before_end": before_end,
        "latency_mm": latency,
        "latency_levels": latency_levels,
    }


def rerun_rule(trace: Trace, config: StreamingConfig, durations: Durations) -> list[Any]:
    rule = CommitRule(config, durations.level.typical_mm, durations.gap.typical_mm)
    for t_s, probe, runs in trace:
        rule.update(t_s, probe, runs)
    return rule.committed


def session_metrics(result: ReplayResult, labels: Labels | None) -> dict[str, Any]:
    final = result.updates[-1].committed if result.updates else ()
    offline = result.offline_method
    levels = {lv.level: lv for lv in offline.levels} if offline is not None else {}
    same_as_offline = sum(
        c.level in levels and abs(c.centre_mm - levels[c.level].centre_mm) <= 1.0 for c in final
    )
    out: dict[str, Any] = {
        "committed": [(c.level, round(c.start_mm, 1), round(c.end_mm, 1)) for c in final],
        "renamings": renamings(result),
        "update_ms": [u.compute_s * 1e3 for u in result.updates],
        "stream_agrees_with_offline": result.stream_agrees_with_offline,
        "agrees_with_offline": result.agrees_with_offline,
        "region_rescored": result.region_rescored,
        "committed_as_offline": same_as_offline,
        "fallback_updates": sum(u.fallback is not None for u in result.updates),
    }
    return out | (score_commits(list(final), labels) if labels is not None else {})


def simulate(family: str, seed: int, subjects: int, work: Path) -> list[Path]:
    from spinefuse.sim import get_family
    from spinefuse.sim.cohort import run_plan
    from spinefuse.sim.corruptions import CorruptionRates
    from spinefuse.sim.session import SimulationConfig
    from spinefuse.studies.unseen.run import optimal_plans

    base = SimulationConfig(frame_size=(128, 96), corruptions=CorruptionRates.preset("paper"))
    fam = get_family(family)
    paths = []
    for plan in optimal_plans(family, seed, subjects):
        path = work / family / plan.relative_path
        if not path.exists():
            run_plan(plan, work / family, base, None if fam.draws_nothing else fam)
        paths.append(path)
    return paths


def labels_of(path: Path) -> Labels:
    from spinefuse.io import open_session

    session = open_session(path)
    return {
        s.level: (float(s.start_mm), float(s.end_mm))
        for s in (session.labels.levels if session.labels else ())
        if s.start_mm is not None and s.end_mm is not None
    }


def _pooled(rows: list[dict[str, Any]]) -> dict[str, Any]:
    com = sum(r["n_committed"] for r in rows)
    ok = sum(r["correct"] for r in rows)
    lat = [v for r in rows for v in r["latency_mm"]]
    return {
        "committed": com,
        "correct": ok,
        "labelled": sum(r["labelled"] for r in rows),
        "precision": ok / com if com else 0.0,
        "before_start": sum(r["before_start"] for r in rows),
        "before_end": sum(r["before_end"] for r in rows),
        "median_latency_mm": statistics.median(lat) if lat else float("inf"),
    }


def choose(
    traces: dict[float, list[tuple[Trace, Labels]]], durations: Durations
) -> tuple[StreamingConfig, list[dict[str, Any]], bool]:
    """The streaming settings chosen on the validation traces (module docstring, point 1), every
    candidate's pooled figures, and whether the chosen one met all three conditions."""
    table = []
    for check_from, sessions in traces.items():
        grid = itertools.product(
            MARGINS_MM, CONFIDENCES, CONFIRMS, MAX_RUN_RATIOS, MAX_SPACING_RATIOS, NAME_BY_ORDER
        )
        for margin, confidence, confirm, ratio, spacing, by_order in grid:
            config = StreamingConfig(
                margin_mm=margin,
                min_confidence=confidence,
                confirm_updates=confirm,
                check_from_mm=check_from,
                max_run_ratio=ratio,
                max_spacing_ratio=spacing,
                name_by_order=by_order,
            )
            rows = []
            for trace, labels in sessions:
                committed = rerun_rule(trace, config, durations)
                rows.append(score_commits(committed, labels) | {"n_committed": len(committed)})
            table.append({"config": config, **_pooled(rows)})

    def meets(r: dict[str, Any]) -> bool:
        return r["before_end"] == 0 and r["precision"] >= 0.95 and r["median_latency_mm"] <= 10.0

    def sure_precision(r: dict[str, Any]) -> float:
        """The precision the validation commits vouch for: the lower end of its 95 % Clopper-Pearson
        interval (12 of 12 vouches for less than 127 of 136)."""
        return binomial_interval(r["correct"], r["committed"])[0]

    met = [r for r in table if meets(r)]
    if met:
        best = max(met, key=lambda r: (r["correct"], -r["median_latency_mm"]))
    else:
        best = max(table, key=lambda r: (r["before_end"] == 0, sure_precision(r), r["correct"]))
    return best["config"], table, bool(met)


def capture_targets(
    bundle_dir: Path, options: ReplayOptions, seeds: list[int], work: Path, log: logging.Logger
) -> list[dict[str, Any]]:
    """`capture --target` on the simulated robot for every seed and target (module docstring, point 3)."""
    from spinefuse.robot import SafetyLimits
    from spinefuse.robot.setup import CaptureSetup, open_capture_backend, setup_protocol
    from spinefuse.robot.target import capture_at_level

    out = []
    work.mkdir(parents=True, exist_ok=True)
    for seed, target in itertools.product(seeds, TARGETS):
        setup = CaptureSetup(seed=seed, frame_size=(128, 96), target=target)
        robot, sim = open_capture_backend(setup)
        row: dict[str, Any] = {"seed": seed, "target": target}
        try:
            protocol = setup_protocol(setup, sim)
            scan = work / f"s{seed}-{target}.mcap"
            scan.unlink(missing_ok=True)
            try:
                r = capture_at_level(
                    robot,
                    protocol,
                    SafetyLimits(),
                    scan,
                    scan,
                    bundle_dir,
                    target,
                    options=options,
                    sweep=False,
                )
                row |= {
                    "outcome": r.outcome,
                    "method": r.method,
                    "centre_mm": r.centre_mm,
                    "stopped_mm": r.stopped_mm,
                    "labelled_centre_mm": r.labelled_centre_mm,
                    "error_mm": r.stop_error_mm,
                    "scan_end_mm": r.scan_end_mm,
                }
            except SpinefuseError as exc:
                from spinefuse.io import open_session

                online = open_session(scan).metadata["extra"].get("online", {}) if scan.exists() else {}
                row |= {"outcome": online.get("outcome", "error"), "reason": str(exc)}
        finally:
            robot.close()
        log.info("capture %s", row)
        out.append(row)
    return out


def _median(values: list[float]) -> str:
    return f"{statistics.median(values):.1f}" if values else "—"


def _pct(k: int, n: int) -> str:
    return f"{k}/{n} ({100 * k / n:.0f} %)" if n else "0/0"


def _against_targets(results: dict[str, Any], args: argparse.Namespace) -> list[str]:
    """The test figures against the targets of issue 23, as a table."""
    flat = [s for ss in results["families"].values() for s in ss]
    com = sum(len(s["committed"]) for s in flat)
    ok = sum(s["correct"] for s in flat)
    lat = [v for s in flat for v in s["latency_mm"]]
    ms = [v for s in flat for v in s["update_ms"]]
    caps = results["captures"]
    within = sum(c.get("error_mm") is not None and abs(c["error_mm"]) <= 5.0 for c in caps)
    p50 = statistics.median(ms) if ms else float("nan")
    by_level = {
        level: _median(
            [v for s in flat for v, n in zip(s["latency_mm"], s["latency_levels"], strict=True) if n == level]
        )
        for level in TARGETS
    }

    def verdict(met: bool) -> str:
        return "met" if met else "**not met**"

    rows = [
        (
            "committed levels correct at the end (IoU > 0.5)",
            "≥ 95 %",
            _pct(ok, com),
            com and ok / com >= 0.95,
        ),
        (
            "named before the probe reached them (labelled start)",
            "0",
            str(sum(s["before_start"] for s in flat)),
            sum(s["before_start"] for s in flat) == 0,
        ),
        (
            "named before the probe passed their labelled end",
            "0 (the rule's aim)",
            str(sum(s["before_end"] for s in flat)),
            sum(s["before_end"] for s in flat) == 0,
        ),
        ("renamings", "0", str(sum(s["renamings"] for s in flat)), sum(s["renamings"] for s in flat) == 0),
        (
            "median commit latency after a level's labelled end",
            "≤ 10 mm",
            f"{_median(lat)} mm (by level: " + ", ".join(f"{k} {v}" for k, v in by_level.items()) + ")",
            bool(lat) and statistics.median(lat) <= 10.0,
        ),
        (
            "`capture --target` within 5 mm of the labelled centre",
            "≥ 90 % of captures",
            _pct(within, len(caps)),
            bool(caps) and within / len(caps) >= 0.9,
        ),
        (
            "per-update compute vs the update interval (2 shared cores)",
            "≥ 10× real time",
            f"{args.update_every * 1e3 / p50:.1f}× at the median "
            f"({p50:.0f} ms per {args.update_every * 1e3:.0f} ms)",
            args.update_every * 1e3 / p50 >= 10.0,
        ),
        (
            "last update's levels = `analyze`'s",
            "all sessions",
            f"{sum(bool(s['stream_agrees_with_offline']) for s in flat)}/{len(flat)}",
            all(s["stream_agrees_with_offline"] for s in flat),
        ),
    ]
    return [
        "## Against the targets (test sessions and captures, SIMULATED)",
        "",
        "| measure | target | measured | |",
        "|---|---|---|---|",
        *(f"| {a} | {b} | {c} | {verdict(bool(d))} |" for a, b, c, d in rows),
        "",
    ]


def report(results: dict[str, Any], args: argparse.Namespace, header: Provenance) -> str:
    chosen = results["chosen"]
    val = results["validation_chosen"]
    rows: dict[str, list[dict[str, Any]]] = results["families"]
    lines = [
        "# Online levels: the streaming localiser on held-out sessions (SIMULATED), capture --target, "
        "the real CSV",
        "",
        header.markdown(),
        "SIMULATED: every labelled figure below comes from `spinefuse.sim` sessions, not recordings of "
        "people.",
        "",
        *_against_targets(results, args),
        "## Settings chosen on validation",
        "",
        f"Validation cohorts: {args.val_subjects} subjects per family, cohort seed {args.val_seed}; "
        f"{results['validation_sessions']} sessions, {val['labelled']} labelled levels. Candidates: "
        f"`check_from_mm` {', '.join(f'{v:g}' for v in CHECK_FROM_MM)} (1e9: the last update only) × "
        f"`margin_mm` {', '.join(f'{v:g}' for v in MARGINS_MM)} × `min_confidence` "
        f"{', '.join(f'{v:g}' for v in CONFIDENCES)} × `confirm_updates` "
        f"{', '.join(str(v) for v in CONFIRMS)} × `max_run_ratio` "
        f"{', '.join(f'{v:g}' for v in MAX_RUN_RATIOS)} × `max_spacing_ratio` "
        f"{', '.join(f'{v:g}' for v in MAX_SPACING_RATIOS)} (100: no spacing rule) × `name_by_order` "
        f"{', '.join(str(v) for v in NAME_BY_ORDER)}; rule: the script's "
        "docstring (point 1). "
        + (
            "A candidate met all three conditions."
            if results["validation_met"]
            else "No candidate met all three conditions; every candidate's figures are in the JSON file."
        ),
        "",
        f"Chosen: `margin_mm={chosen['margin_mm']:g}, min_confidence={chosen['min_confidence']:g}, "
        f"confirm_updates={chosen['confirm_updates']}, check_from_mm={chosen['check_from_mm']:g}, "
        f"max_run_ratio={chosen['max_run_ratio']:g}, max_spacing_ratio={chosen['max_spacing_ratio']:g}, "
        f"name_by_order={chosen['name_by_order']}` "
        "(the other settings: `StreamingConfig` defaults, "
        "`spinefuse/fusion/streaming.py`; "
        + (
            "its defaults are these"
            if chosen == StreamingConfig().to_dict()
            else "its defaults DIFFER from these"
        )
        + ") — on validation "
        f"{_pct(val['correct'], val['committed'])} of committed levels "
        f"correct, {val['correct']}/{val['labelled']} labelled levels committed correctly, "
        f"{val['before_end']} named before the probe passed their end, median latency "
        f"{val['median_latency_mm']:.1f} mm.",
        "",
        "## Test: replayed held-out sessions",
        "",
        f"Held-out cohorts: {args.subjects} subjects per family, cohort seed {args.seed} (bundle trained on "
        f"seed 0, settings chosen on seed {args.val_seed}), frames 128×96, the paper's optimal set point and "
        "20 mm/s (fast-scan: its own speed); `replay_session` at rate 0, an update every "
        f"{args.update_every:g} s.",
        "",
        "| family | sessions | labelled levels | committed | correct (IoU > 0.5) | named before start "
        "| named before end | renamings | median latency [mm] | update p50 / max [ms] "
        "| last update = analyze |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    keys = ("lab", "com", "ok", "bs", "be", "ren", "same")
    total: dict[str, int] = dict.fromkeys(("n", *keys), 0)
    all_lat: list[float] = []
    all_ms: list[float] = []
    for family, sessions in rows.items():
        vals = (
            sum(s["labelled"] for s in sessions),
            sum(len(s["committed"]) for s in sessions),
            sum(s["correct"] for s in sessions),
            sum(s["before_start"] for s in sessions),
            sum(s["before_end"] for s in sessions),
            sum(s["renamings"] for s in sessions),
            sum(bool(s["stream_agrees_with_offline"]) for s in sessions),
        )
        lat = [v for s in sessions for v in s["latency_mm"]]
        ms = [v for s in sessions for v in s["update_ms"]]
        total["n"] += len(sessions)
        for k, v in zip(keys, vals, strict=True):
            total[k] += v
        all_lat += lat
        all_ms += ms
        lab, com, ok, bs, be, ren, same = vals
        lines.append(
            f"| {family} | {len(sessions)} | {lab} | {com} | {_pct(ok, com)} | {bs} | {be} | {ren} | "
            f"{_median(lat)} | {_median(ms)} / {max(ms, default=0):.0f} | {same}/{len(sessions)} |"
        )
    t = total
    lines.append(
        f"| **all** | {t['n']} | {t['lab']} | {t['com']} | {_pct(t['ok'], t['com'])} | {t['bs']} | "
        f"{t['be']} | {t['ren']} | {_median(all_lat)} | {_median(all_ms)} / {max(all_ms, default=0):.0f} | "
        f"{t['same']}/{t['n']} |"
    )
    p50 = statistics.median(all_ms) if all_ms else float("nan")
    p95 = statistics.quantiles(all_ms, n=20)[-1] if len(all_ms) > 1 else float("nan")
    flat = [s for ss in rows.values() for s in ss]
    as_offline = sum(s["committed_as_offline"] for s in flat)
    rescored = sum(bool(s["region_rescored"]) for s in flat)
    lines += [
        "",
        f"Per-update compute p50 {p50:.0f} ms, p95 {p95:.0f} ms for an update every "
        f"{args.update_every * 1e3:.0f} ms of stream: {args.update_every * 1e3 / p50:.1f}× real time at the "
        "median (target ≥ 10×), measured on this machine's 2 shared CPU cores.",
        "",
        f"Committed levels at the end equal to `analyze`'s level of that name (centre within 1 mm): "
        f"{_pct(as_offline, t['com'])}. Sessions whose image region, decided online from the first "
        f"{ReplayOptions().region_after_s:g} s of frames, differs from the whole stream's (their final "
        f"result scores the frames again): {rescored}/{t['n']}.",
        "",
    ]
    caps: list[dict[str, Any]] = results["captures"]
    if caps:
        errors = [abs(c["error_mm"]) for c in caps if c.get("error_mm") is not None]
        within = sum(e <= 5.0 for e in errors)
        lines += [
            "## capture --target on the simulated robot",
            "",
            f"{len(caps)} captures ({args.captures} simulated subjects, seeds {args.capture_seed}–"
            f"{args.capture_seed + args.captures - 1}, × targets {', '.join(TARGETS)}), frames 128×96, the "
            "chosen settings, no facet sweep. Stop error: where the robot stopped over the target minus the "
            "target's labelled centre [mm].",
            "",
            f"Within 5 mm of the labelled centre: {_pct(within, len(caps))} of captures (target ≥ 90 %); "
            f"found {len(errors)}/{len(caps)} (of them after the scan, by the whole scan's decode: "
            f"{sum(c['outcome'] == 'found after the scan' for c in caps)}); |error| median "
            f"{_median(errors)} mm, max {max(errors, default=float('nan')):.1f} mm.",
            "",
            "| target | captures | found | of them after the scan | within 5 mm | median abs error [mm] "
            "| not found (outcome) |",
            "|---|---|---|---|---|---|---|",
        ]
        for target in TARGETS:
            mine = [c for c in caps if c["target"] == target]
            errs = [abs(c["error_mm"]) for c in mine if c.get("error_mm") is not None]
            missed = ", ".join(f"s{c['seed']}: {c['outcome']}" for c in mine if c.get("error_mm") is None)
            lines.append(
                f"| {target} | {len(mine)} | {len(errs)} | "
                f"{sum(c['outcome'] == 'found after the scan' for c in mine)} | "
                f"{sum(e <= 5.0 for e in errs)} | "
                f"{_median(errs)} | {missed or '—'} |"
            )
        lines.append("")
    real = results["real"]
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
        "| family | session | labelled | committed at the end | correct | last update = analyze |",
        "|---|---|---|---|---|---|",
    ]
    for family, sessions in rows.items():
        for s in sessions:
            lines.append(
                f"| {family} | {s['session']} | {s['labelled']} | "
                + (" ".join(f"{a} [{b:g}, {c:g}]" for a, b, c in s["committed"]) or "none")
                + f" | {s['correct']} | {s['stream_agrees_with_offline']} |"
            )
    return "\n".join(lines) + "\n"


def main() -> int:
    from spinefuse.fusion.bundle import load_default_bundle
    from spinefuse.models import SHIPPED_BUNDLE
    from spinefuse.sim import list_families
    from spinefuse.studies.provenance import bundle_sha256, git_commit

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--families", default="", help=f"comma-separated; default all: {','.join(list_families())}"
    )
    parser.add_argument("--subjects", type=int, default=6)
    parser.add_argument("--seed", type=int, default=3000)
    parser.add_argument("--val-subjects", type=int, default=6)
    parser.add_argument("--val-seed", type=int, default=2000)
    parser.add_argument("--captures", type=int, default=10, help="simulated subjects for capture --target")
    parser.add_argument("--capture-seed", type=int, default=5000)
    parser.add_argument("--update-every", type=float, default=0.25, help="[s] of stream between updates")
    parser.add_argument("--work", type=Path, help="keep the simulated sessions here (default: temporary)")
    parser.add_argument("--no-real", action="store_true", help="skip the real CSV")
    parser.add_argument("--out", type=Path, default=Path("examples/results/online_levels_simulated.md"))
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    log = logging.getLogger("online_levels")
    logging.getLogger("spinefuse").setLevel(logging.ERROR)  # per-update warnings of partial signals
    command = "python examples/online_levels.py " + shlex.join(sys.argv[1:])
    families = [f for f in args.families.split(",") if f] or list(list_families())
    if args.seed in (0, args.val_seed) or args.val_seed == 0:
        print(
            "error: the test seed must differ from the training seed 0 and the validation seed",
            file=sys.stderr,
        )
        return 2
    start = time.perf_counter()
    try:
        header = Provenance(
            command, git_commit(), "spinefuse/models/default_bundle", bundle_sha256(SHIPPED_BUNDLE)
        )
        bundle = load_default_bundle(None)
        base = ReplayOptions(rate=0.0, update_every_s=args.update_every)
        results: dict[str, Any] = {"provenance": header.to_dict()}
        with tempfile.TemporaryDirectory(prefix="spinefuse-online-") as tmp:
            work = args.work or Path(tmp)
            traces: dict[float, list[tuple[Trace, Labels]]] = {c: [] for c in CHECK_FROM_MM}
            n_val = 0
            for family in families:
                for path in simulate(family, args.val_seed, args.val_subjects, work / "validation"):
                    labels = labels_of(path)
                    n_val += 1
                    for check_from in CHECK_FROM_MM:
                        streaming = replace(base.streaming, check_from_mm=check_from)
                        result = replay_session(path, bundle, replace(base, streaming=streaming))
                        traces[check_from].append((trace_of(result), labels))
                    log.info("validation %s %s", family, path)
            chosen, table, met = choose(traces, next(iter(bundle.localisers.values())).durations)
            best = next(r for r in table if r["config"] == chosen)
            results |= {
                "chosen": chosen.to_dict(),
                "validation_sessions": n_val,
                "validation_met": met,
                "validation_chosen": {k: v for k, v in best.items() if k != "config"},
                "validation_table": [{**r, "config": r["config"].to_dict()} for r in table],
            }
            log.info("chosen %s: %s", chosen, results["validation_chosen"])
            options = replace(base, streaming=chosen)
            rows: dict[str, list[dict[str, Any]]] = {}
            for family in families:
                rows[family] = []
                for path in simulate(family, args.seed, args.subjects, work / "test"):
                    result = replay_session(path, bundle, options)
                    metrics = session_metrics(result, labels_of(path))
                    metrics["session"] = f"{path.parent.name}/{path.stem}"
                    rows[family].append(metrics)
                    log.info("%s %s: %s", family, metrics["session"], metrics["committed"])
            results["families"] = rows
            seeds = list(range(args.capture_seed, args.capture_seed + args.captures))
            results["captures"] = capture_targets(SHIPPED_BUNDLE, options, seeds, work / "captures", log)
        real = None
        if not args.no_real and REAL_CSV.exists():
            result = replay_session(REAL_CSV, bundle, options)
            real = session_metrics(result, None)
            final = result.updates[-1].committed if result.updates else ()
            fusion = result.offline_method
            offline = {lv.level: (lv.start_mm, lv.end_mm) for lv in fusion.found} if fusion else {}
            real["offline"] = {k: (round(a), round(b)) for k, (a, b) in offline.items()}
            real["agree"] = sum(
                c.level in offline and _iou((c.start_mm, c.end_mm), offline[c.level]) > 0.5 for c in final
            )
            real["when"] = [(c.level, c.committed_probe_mm, c.committed_t_s) for c in final]
        results["real"] = real
    except (SpinefuseError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(results, indent=1, default=str))
    text = report(results, args, header)
    args.out.write_text(text)
    print(f"wrote {args.out} in {time.perf_counter() - start:.0f} s")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
