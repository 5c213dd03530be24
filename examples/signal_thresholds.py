"""The thresholds of the signal check and of the force-convention evidence against null models.

For each statistic: the threshold at a stated false-positive rate (5 %) against surrogate signals
(`spinefuse.signals.nulls`), the false-positive rate of the old and the derived thresholds under every null
(fresh draws, Clopper-Pearson 95 % intervals) and the detection power on signals with a known vertebral
pattern under noise at several signal-to-noise ratios:

* signal check (`signals.quality`): nulls of white noise through the default filter chain at 5-40 mm/s
  (the band fraction cannot reject it, the autocorrelation peak is what can), AR(1) red noise (what the
  band fraction is for), white noise; power on synthetic bump trains (25-45 mm apart over 150-250 mm)
  through the same chain, on SIMULATED force signals (`spinefuse.sim`, no frames) and on the real scan's
  ultrasound signal, each with filter-chain noise added;
* force convention (`signals.convention`): per SIMULATED recording, the lag correlation's null of circular
  shifts (what the evidence now tests against) and of phase randomisation of the normal force (a
  cross-check), the friction's window-mean null; power and decisions on the simulated recordings (the
  simulator models the physics the evidence assumes, so this power is not evidence that real sensors
  behave so); the real scan's decision, which has no label and stays unverified.

Writes `examples/results/signal_thresholds.md` (and prints it).

    .venv/bin/python examples/signal_thresholds.py [--count 1000] [--sessions 3] [--out PATH]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from spinefuse.io import Session, open_session
from spinefuse.signals import nulls
from spinefuse.signals.convention import ConventionConfig, friction_evidence, lag_evidence
from spinefuse.signals.quality import SignalCheckConfig, pattern_statistics
from spinefuse.studies.provenance import provenance

FloatArray = npt.NDArray[np.float64]
ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "external" / "spine-us" / "Move_thread_output0.csv"
SNRS = (0.0, 0.25, 0.5, 1.0, 2.0, 4.0)
FPR = nulls.DEFAULT_FPR


def rate_ci(ok: npt.NDArray[np.bool_]) -> str:
    k, n = int(ok.sum()), int(ok.size)
    lo, hi = nulls.binomial_interval(k, n)
    return f"{k / n:.3f} [{lo:.3f}, {hi:.3f}]"


def passes_fn(bf: float, ac: float) -> Callable[[FloatArray], bool]:
    def passes(x: FloatArray) -> bool:
        b, a, _ = pattern_statistics(x, 1.0)
        return b >= bf and a >= ac

    return passes


# ------------------------------------------------------------------------------------------ sessions


def simulate(out: Path, per_family: int, seed: int) -> list[Path]:
    """SIMULATED sessions without frames: every family, `per_family` subjects at 2/10/15 N and 12/20/40
    mm/s (the family's own speed where it draws one)."""
    from spinefuse.sim.anatomy import sample_subject
    from spinefuse.sim.dynamics import ScanProtocol
    from spinefuse.sim.families import get_family, list_families
    from spinefuse.sim.randomise import draw_session_config, session_rng
    from spinefuse.sim.session import SimulationConfig, simulate_session

    paths: list[Path] = []
    k = 0
    for family in list_families():
        for i in range(per_family):
            s = seed + k
            k += 1
            subject = sample_subject(np.random.default_rng(s), f"S{s}")
            protocol = ScanProtocol(
                force_setpoint_n=(2.0, 10.0, 15.0)[i % 3], speed_mm_s=(12.0, 20.0, 40.0)[k % 3]
            )
            base = SimulationConfig(frames=False, protocol=protocol)
            config = draw_session_config(get_family(family), subject, base, session_rng(s))
            path = out / f"{family}-{i}.mcap"
            simulate_session(subject, path, config=config, seed=s)
            paths.append(path)
    return paths


def convention_arrays(session: Session) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """(band-passed along, band-passed normal on the steady grid cells; along, normal on the uniform time
    base over the steady phase; normal) as `signals.force_convention.force_convention` measures them (its
    private helpers: this script repeats what it does, it does not change it)."""
    from spinefuse.signals import force_convention as force_module
    from spinefuse.signals.filters import band_filter
    from spinefuse.signals.grid import fit_spine_axis, make_grid, position_along_mm, resample
    from spinefuse.signals.settings import SignalSettings

    config = SignalSettings().force
    assert session.pose is not None and session.wrench is not None
    axis = fit_spine_axis(session.pose)
    grid = make_grid(position_along_mm(axis, session.pose, session.pose.t_ns))
    along = force_module.along_travel(session, session.pose, session.wrench, axis, config, None)
    steady_grid = resample(along.s_u, along.steady.mask.astype(np.float64), grid) >= 0.5
    short, long = sorted(config.selection_band_mm)
    on_grid = [force_module._on_grid(along.s_u, v, grid) for v in (along.x_u, along.normal_u)]
    band = [band_filter(v - np.mean(v), 1.0 / long, 1.0 / short, 1.0 / grid.step_mm) for v in on_grid]
    ok_u = along.steady.mask & np.isfinite(along.x_u) & np.isfinite(along.normal_u)
    return (
        band[0][steady_grid],
        band[1][steady_grid],
        along.x_u[ok_u],
        along.normal_u[ok_u],
        np.asarray([float(np.mean(along.normal_u[ok_u]))]),
    )


def matching_chain(effective: dict[str, float], modality: str) -> nulls.Chain:
    """The chain a signal ran through, from its config's `effective` cut-offs."""
    low = float(effective["lowpass_cutoff_cycles_per_mm"])
    drift = effective.get("drift_cutoff_cycles_per_mm")
    return nulls.Chain(
        f"{modality} as run", low, None if drift is None else float(drift), clip=modality == "force"
    )


# ------------------------------------------------------------------------------------------ the study


def signal_check_section(count: int, seed: int, sims: Sequence[Path], lines: list[str]) -> None:
    old = SignalCheckConfig()
    t0 = time.time()
    red = nulls.null_statistics("ar1", count, seed)
    chain = nulls.null_statistics("chain", count, seed + 1)
    derived = nulls.derive_check_thresholds(red, chain, FPR)
    fresh = {
        "filter chain (default, 5-40 mm/s)": nulls.null_statistics("chain", count, seed + 10),
        "red noise AR(1) φ 0.8-0.98": nulls.null_statistics("ar1", count, seed + 11),
        "white noise": nulls.null_statistics("white", count, seed + 12),
    }
    print(f"signal check nulls: {time.time() - t0:.0f} s", file=sys.stderr)
    pairs = {
        f"old (band ≥ {old.min_band_fraction:g}, acf ≥ {old.min_autocorrelation:g})": (
            old.min_band_fraction,
            old.min_autocorrelation,
        ),
        f"derived at 5 % (band ≥ {derived.min_band_fraction:g}, acf ≥ {derived.min_autocorrelation:g})": (
            derived.min_band_fraction,
            derived.min_autocorrelation,
        ),
    }
    lines += [
        "## Signal check (`signals.quality`)",
        "",
        f"Derivation (seed {seed}, {count} records per condition; conditions: lengths 150, 200, 250, "
        "300 mm × the default `authors-code` force and ultrasound chains at 5, 10, 20, 40 mm/s, or × "
        "AR(1) φ 0.8, 0.9, 0.95, 0.98): band fraction at 5 % against red noise → "
        f"**{derived.min_band_fraction:g}**; autocorrelation peak such that filter-chain noise passes the "
        f"whole check at 5 % → **{derived.min_autocorrelation:g}**. Both statistics are functions of the "
        "power spectrum alone: phase-randomised surrogates of a signal always get its verdict, so they "
        "cannot serve as its null.",
        "",
        "False-positive rate (fresh draws; 95 % Clopper-Pearson interval; range over conditions):",
        "",
        "| thresholds | null | band fraction alone | autocorrelation alone | whole check "
        "| whole check, range over conditions |",
        "|---|---|---|---|---|---|",
    ]
    for label, (bf, ac) in pairs.items():
        for name, st in fresh.items():
            per = st.by_condition(bf, ac)
            worst = max(per, key=lambda c: per[c])
            lines.append(
                f"| {label} | {name} | {rate_ci(st.band_fraction >= bf)} | "
                f"{rate_ci(st.autocorrelation >= ac)} | "
                f"{rate_ci(st.passing(bf, ac))} | {min(per.values()):.3f}-{per[worst]:.3f} (worst: {worst}) |"
            )
    lines += [""]
    chain_per = fresh["filter chain (default, 5-40 mm/s)"].by_condition(*pairs[next(iter(pairs))])
    lines += [
        "Whole check (old thresholds) on filter-chain noise by condition:",
        "",
        "| condition | FPR |",
        "|---|---|",
        *[f"| {c} | {v:.3f} |" for c, v in chain_per.items()],
        "",
    ]

    # power
    t0 = time.time()
    header = "| signals | thresholds | " + " | ".join(f"SNR {s:g}" for s in SNRS) + " |"
    lines += [
        "Detection power (fraction passing both pattern statistics; SNR: RMS of the pattern / RMS of the "
        "filter-chain noise, after the chain; SNR 0 is noise alone):",
        "",
        header,
        "|---|---|" + "---|" * len(SNRS),
    ]
    per_chain: dict[str, list[str]] = {}
    synth = {s: nulls.pattern_records(max(count // 10, 20), seed + 100 + i, s) for i, s in enumerate(SNRS)}
    for label, (bf, ac) in pairs.items():
        cells = []
        for s in SNRS:
            p, per = nulls.detection_power(passes_fn(bf, ac), synth[s])
            cells.append(f"{p:.2f}")
            if label == next(iter(pairs)):
                for c, v in per.items():
                    per_chain.setdefault(c, []).append(f"{v:.2f}")
        lines.append(
            f"| synthetic bump trains, 25-45 mm, 150-250 mm, default chains 5-40 mm/s | {label} | "
            + " | ".join(cells)
            + " |"
        )

    # simulated force signals and the real ultrasound signal, plus noise
    from spinefuse.signals.force import force_signal
    from spinefuse.signals.settings import SignalSettings
    from spinefuse.signals.ultrasound import session_ultrasound_signal

    realish: list[tuple[str, FloatArray, nulls.Chain]] = []
    for path in sims:
        f = force_signal(open_session(path), config=SignalSettings().force)
        x = f.values[f.valid]
        realish.append(("force", x, matching_chain(f.config["effective"], "force")))
    real_rows: list[tuple[str, FloatArray, nulls.Chain]] = []
    if REAL.exists():
        scan = open_session(REAL)
        us = session_ultrasound_signal(scan, config=SignalSettings().us)
        real_rows.append(("us", us.values[us.valid], matching_chain(us.config["effective"], "us")))
    rng = np.random.default_rng(seed + 200)
    reps = max(count // 50, 10)
    for what, rows in (("SIMULATED force signals (all families, 12/20/40 mm/s)", realish),
                       ("real scan's ultrasound signal (5 mm/s)", real_rows)):  # fmt: skip
        if not rows:
            continue
        for label, (bf, ac) in pairs.items():
            passes = passes_fn(bf, ac)
            cells = []
            for s in SNRS:
                ok = [
                    passes(
                        nulls.mix(x, c.apply(rng.standard_normal(x.size)), s)
                        if s > 0
                        else c.apply(rng.standard_normal(x.size))
                    )
                    for _, x, c in rows
                    for _ in range(reps)
                ]
                cells.append(f"{np.mean(ok):.2f}")
            as_is = np.mean([passes(x) for _, x, _ in rows])
            lines.append(f"| {what} (as is: {as_is:.2f}) | {label} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Synthetic power by chain (old thresholds; the chain at 40 mm/s low-passes at a 53 mm wavelength and "
        "erases most of a 25-45 mm pattern; at 5 mm/s the force's drift removal cuts at 33 mm):",
        "",
        "| chain | " + " | ".join(f"SNR {s:g}" for s in SNRS) + " |",
        "|---|" + "---|" * len(SNRS),
        *[f"| {c} | " + " | ".join(v) + " |" for c, v in per_chain.items()],
        "",
    ]
    print(f"signal check power: {time.time() - t0:.0f} s", file=sys.stderr)


def convention_section(sims: Sequence[Path], count: int, seed: int, lines: list[str]) -> None:
    from spinefuse.signals.force_convention import session_force_convention
    from spinefuse.signals.settings import SignalSettings
    from spinefuse.studies.unseen.outcomes import true_convention

    config = ConventionConfig()
    rng = np.random.default_rng(seed + 300)
    reps = max(count // 10, 20)
    rows: list[str] = []
    old_weak, old_strong, old_fric, q95_lag, q95_fric = [], [], [], [], []
    new_claims_pr: list[bool] = []
    new_claims_pr_strong: list[bool] = []
    fric_claims: list[bool] = []
    fric_old_claims: list[bool] = []
    lag_power = {"weak or strong, right sign": 0, "strong, right sign": 0, "wrong sign": 0}
    fric_power = {"weak, right sign": 0, "wrong sign": 0}
    decisions = {"correct": 0, "wrong": 0}
    strengths: dict[str, int] = {}
    recordings = [(p.stem, open_session(p)) for p in sims]
    if REAL.exists():
        recordings.append(("real scan (UR3)", open_session(REAL)))
    arrays = [convention_arrays(session) for _, session in recordings]
    # the lag test on real force spectra without a relation: this recording's along-travel force with
    # another recording's normal force (cut to the shorter length)
    # (as aligned by the scans' starts, and circularly pre-shifted by a random amount)
    other_claims: list[bool] = []
    shifted_claims: list[bool] = []
    for i, (a, *_rest) in enumerate(arrays):
        for j, (_, b_other, *_more) in enumerate(arrays):
            if i != j:
                n = min(a.size, b_other.size)
                e = lag_evidence(a[:n], b_other[:n], np.ones(n, dtype=bool), config)
                other_claims.append(e.strength != "none")
                rolled = np.roll(b_other[:n], int(rng.integers(15, max(n - 15, 16))))
                e = lag_evidence(a[:n], rolled, np.ones(n, dtype=bool), config)
                shifted_claims.append(e.strength != "none")
    n_sim = 0
    for (name, session), (a, b, along, normal, _) in zip(recordings, arrays, strict=True):
        truth = true_convention(session.metadata)
        shifts = np.abs(nulls.shift_correlations(a, b, 15))
        old_weak.append(nulls.exceedance_rate(shifts, config.lag_weak))
        old_strong.append(nulls.exceedance_rate(shifts, config.lag_strong))
        q95_lag.append(nulls.upper_threshold(shifts, FPR))
        # the new lag test on phase-randomised normal forces (a null it was not built on)
        steady = np.ones(a.size, dtype=bool)
        for b_null in nulls.phase_randomised(b, reps, rng):
            e = lag_evidence(a, b_null, steady, config)
            new_claims_pr.append(e.strength != "none")
            new_claims_pr_strong.append(e.strength == "strong")
        # friction: the old figure and the new test on fresh zero-mean window surrogates
        mean_normal = float(np.mean(normal))
        fnull = np.abs(nulls.window_mean_null(along, 999, rng)) / mean_normal
        old_fric.append(nulls.exceedance_rate(fnull, config.friction_weak))
        q95_fric.append(nulls.upper_threshold(fnull, FPR))
        # would the window-mean null, made from a zero-mean record, hold its 5 %? (it does not)
        for x_null in nulls.window_surrogates(along, max(reps // 4, 5), rng):
            own = np.abs(nulls.window_mean_null(x_null, 199, rng))
            fric_claims.append(nulls.p_value(abs(float(np.mean(x_null))), own) <= FPR)
            old_gate = friction_evidence(x_null, normal, np.ones(x_null.size, dtype=bool), config)
            fric_old_claims.append(old_gate.strength != "none")
        decision = session_force_convention(session, SignalSettings().force)
        decision = decision.with_truth(truth)  # type: ignore[arg-type]
        lag = next(e for e in decision.evidence if e.name == "lag")
        fric = next(e for e in decision.evidence if e.name == "friction")
        if truth is not None:
            n_sim += 1
            if lag.implies == truth:
                lag_power["weak or strong, right sign"] += 1
                lag_power["strong, right sign"] += lag.strength == "strong"
            elif lag.implies is not None:
                lag_power["wrong sign"] += 1
            if fric.implies == truth:
                fric_power["weak, right sign"] += 1
            elif fric.implies is not None:
                fric_power["wrong sign"] += 1
            decisions["correct" if decision.decision == truth else "wrong"] += 1
            strengths[decision.strength] = strengths.get(decision.strength, 0) + 1
        rows.append(
            f"| {name} | {truth or 'none (no label)'} | {lag.figure:+.3f} | {q95_lag[-1]:.2f} | "
            f"{lag.p_value if lag.p_value is not None else float('nan'):.3f} | {lag.strength} | "
            f"{fric.figure:+.4f} | {q95_fric[-1]:.4f} | {fric.strength} | "
            f"{decision.decision} ({decision.strength}) | {decision.verification} |"
        )
    lines += [
        "## Force convention (`signals.convention`)",
        "",
        "The lag correlation and the friction coefficient have no fixed false-positive rate: their null "
        "distributions depend on the recording (how narrowband its forces are, how they drift). The lag is "
        "now tested against the recording's own circular-shift null (the old fixed figures remain as least "
        "effect sizes); the friction figure, a mean, cannot be calibrated from the recording and keeps its "
        "fixed least effect size, weak evidence at most.",
        "",
        "| statistic | threshold | null | false-positive rate |",
        "|---|---|---|---|",
        f"| lag \\|r\\| (old weak) | {config.lag_weak:g} fixed | circular shifts ≥ 15 mm, per recording | "
        f"{min(old_weak):.2f}-{max(old_weak):.2f} (median {np.median(old_weak):.2f}) |",
        f"| lag \\|r\\| (old strong) | {config.lag_strong:g} fixed | circular shifts, per recording | "
        f"{min(old_strong):.2f}-{max(old_strong):.2f} (median {np.median(old_strong):.2f}) |",
        f"| lag \\|r\\| at 5 % | per recording: {min(q95_lag):.2f}-{max(q95_lag):.2f} | circular shifts "
        "| 0.05 by construction |",
        f"| lag, new test (weak or strong) | p ≤ {config.fpr:g} and \\|r\\| ≥ {config.lag_weak:g} "
        f"| phase-randomised normal force ({reps} per recording) | {rate_ci(np.array(new_claims_pr))} |",
        f"| lag, new test (strong) | p ≤ {config.strong_fpr:g} and \\|r\\| ≥ {config.lag_strong:g} "
        f"| phase-randomised normal force | {rate_ci(np.array(new_claims_pr_strong))} |",
        f"| lag, new test (weak or strong) | p ≤ {config.fpr:g} and \\|r\\| ≥ {config.lag_weak:g} "
        f"| another recording's normal force, aligned at the scans' ends (all {len(other_claims)} pairs; "
        "not a null: see below) "
        f"| {rate_ci(np.array(other_claims))} |",
        f"| lag, new test (weak or strong) | p ≤ {config.fpr:g} and \\|r\\| ≥ {config.lag_weak:g} "
        "| another recording's normal force, circularly pre-shifted at random "
        f"| {rate_ci(np.array(shifted_claims))} |",
        f"| friction \\|μ\\| (old) | {config.friction_weak:g} fixed | window-mean, per recording | "
        f"{min(old_fric):.2f}-{max(old_fric):.2f} (median {np.median(old_fric):.2f}) |",
        f"| friction \\|μ\\| at 5 % | per recording: {min(q95_fric):.4f}-{max(q95_fric):.4f} "
        "| window-mean | 0.05 by construction |",
        f"| friction \\|μ\\| ≥ {config.friction_weak:g} (kept) | fixed | fresh zero-mean window surrogates | "
        f"{rate_ci(np.array(fric_old_claims))} |",
        "| window-mean null's own p ≤ 0.05 (not used: fails) | per record "
        "| fresh zero-mean window surrogates | "
        f"{rate_ci(np.array(fric_claims))} |",
        "| friction | any | circular shift of the force against the pose; phase randomisation "
        "| not applicable: both keep the mean |",
        "",
        "Another recording's normal force is no null as the two recordings are aligned: every scan runs "
        "from the sacrum to just past L1, so processes sit at similar distances from both ends of every "
        "record (spacing 32-40 mm), and the shift null counts that shared, anatomy-locked structure as a "
        "relation (claims split between the conventions, whatever the recording's own; reversing the other "
        "record changes nothing, pre-shifting it at random brings the rate down to the nominal). It is the "
        "documented limit of the lag test: a relation of another cause passes it.",
        "",
        f"Power on {n_sim} SIMULATED recordings (their sensor's convention known; the simulator implements "
        "the physics the evidence assumes, so this is a check of the tests, not of the physics): lag "
        + ", ".join(f"{k} {v}/{n_sim}" for k, v in lag_power.items())
        + "; friction "
        + ", ".join(f"{k} {v}/{n_sim}" for k, v in fric_power.items())
        + f"; decision correct {decisions['correct']}/{n_sim} (strengths "
        + ", ".join(f"{k} {v}" for k, v in sorted(strengths.items()))
        + ").",
        "",
        "| recording | true convention | lag r | lag \\|r\\| at 5 % | lag p | lag | friction μ "
        "| window-mean \\|μ\\| at 5 % | friction | decision | verification |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--count", type=int, default=1000, help="null records per condition")
    parser.add_argument("--sessions", type=int, default=3, help="simulated sessions per family")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "examples" / "results" / "signal_thresholds.md")
    args = parser.parse_args(argv)
    t0 = time.time()
    command = "python examples/signal_thresholds.py " + " ".join(
        f"--{k} {v}" for k, v in (("count", args.count), ("sessions", args.sessions), ("seed", args.seed))
    )
    lines = [
        "# Signal-check and force-convention thresholds against nulls",
        "",
        provenance(command).markdown().rstrip("\n"),
        "",
        "Surrogates and calibration: `spinefuse.signals.nulls` (simulated recordings are SIMULATED, no "
        "frames). What each null can and cannot reject: the docstring of `spinefuse/signals/nulls.py`.",
        "",
    ]
    with tempfile.TemporaryDirectory() as tmp:
        sims = simulate(Path(tmp), args.sessions, 1000 + args.seed)
        signal_check_section(args.count, args.seed, sims, lines)
        convention_section(sims, args.count, args.seed, lines)
    lines.append(f"Ran in {time.time() - t0:.0f} s.")
    text = "\n".join(lines) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
