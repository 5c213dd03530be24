"""The threshold of the force–ultrasound agreement check (`signals.quality.check_agreement`) against nulls.

- Derivation: the agreement statistic |r|·√mm of independent pairs of white noise through the default
  `spatial` force and ultrasound chains (`signals.nulls.agreement_null`), 150-300 mm; the threshold at 5 %.
- False-positive rate of the kept threshold (fresh draws, Clopper-Pearson 95 % intervals): on those pairs by
  length; on the chains of `authors-code` at 5-40 mm/s, where the check is not acted on; on a pattern in one
  signal against noise in the other.
- Detection power on synthetic pairs that share one vertebral pattern (`nulls.vertebral_pattern`: the bump
  train as the probability, the along-travel force over the same processes as the force), each with its
  own chain's noise at a stated signal-to-noise ratio: how often each signal passes the check alone, both
  fail alone yet agree, and fusion has something to read (either passes, or they agree).

Writes `examples/results/agreement_threshold.md` (and prints it).

    .venv/bin/python examples/agreement_threshold.py [--count 1000] [--seed 0] [--out PATH]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from spinefuse.fsutil import write_atomic
from spinefuse.signals import nulls
from spinefuse.signals.quality import SignalCheckConfig, check_agreement, check_signal
from spinefuse.studies.provenance import provenance

ROOT = Path(__file__).resolve().parents[1]
SNRS = (0.0, 0.25, 0.5, 1.0, 2.0)
FPR = nulls.DEFAULT_FPR


def rate(ok: np.ndarray) -> str:
    lo, hi = nulls.binomial_interval(int(ok.sum()), int(ok.size))
    return f"{ok.mean():.3f} [{lo:.3f}, {hi:.3f}]"


def shared_pattern(n: int, rng: np.random.Generator, snr: float) -> tuple[np.ndarray, np.ndarray]:
    """A force and a probability over the same processes, each through its spatial chain plus its noise."""
    force_chain, us_chain = nulls.spatial_chains()
    seed = int(rng.integers(2**31))
    force, _ = nulls.vertebral_pattern(n, seed, kind="force")
    prob, _ = nulls.vertebral_pattern(n, seed, kind="probability")
    f = nulls.mix(force_chain.apply(force), force_chain.apply(rng.standard_normal(n)), snr)
    u = nulls.mix(us_chain.apply(prob), us_chain.apply(rng.standard_normal(n)), snr)
    return f, u


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--count", type=int, default=1000, help="null pairs per condition")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "examples" / "results" / "agreement_threshold.md")
    args = parser.parse_args(argv)
    t0 = time.time()
    config = SignalCheckConfig()
    kept = config.min_agreement
    derivation = nulls.agreement_null(args.count, args.seed)
    pooled = np.concatenate([v for v, _ in derivation.values()])
    derived = nulls.upper_threshold(pooled, FPR, 0.1)
    fresh = nulls.agreement_null(args.count, args.seed + 1)
    lines = [
        "# The agreement check's threshold against nulls",
        "",
        provenance(f"python examples/agreement_threshold.py --count {args.count} --seed {args.seed}")
        .markdown()
        .rstrip("\n"),
        "",
        "Statistic: |r|·√(overlap / 1 mm) of the force–ultrasound cross-correlation peak at lags "
        "within ±15 mm (`spinefuse.signals.quality.check_agreement`); the whole check also asks each "
        f"signal's band fraction ≥ {config.min_band_fraction:g}. Nulls and their limits: the docstring of "
        "`spinefuse/signals/nulls.py`.",
        "",
        f"Derived at {FPR:.0%} against independent pairs through the spatial chains (pooled over 150-300 mm, "
        f"{args.count} pairs a length): **{derived:g}**; kept: **{kept:g}**. 95th percentile by length: "
        + ", ".join(f"{k} {np.percentile(v, 95):.2f}" for k, (v, _) in derivation.items())
        + ".",
        "",
        "## False-positive rate of the kept threshold (fresh draws)",
        "",
        "| null | statistic alone | whole check (with both band fractions) |",
        "|---|---|---|",
    ]
    for name, (stats, banded) in fresh.items():
        lines.append(f"| spatial chains, {name} | {rate(stats >= kept)} | {rate((stats >= kept) & banded)} |")
    chains = nulls.default_chains()
    for force_chain, us_chain in zip(chains[::2], chains[1::2], strict=True):
        other = nulls.agreement_null(args.count // 2, args.seed + 2, chains=(force_chain, us_chain))
        stats = np.concatenate([v for v, _ in other.values()])
        banded = np.concatenate([b for _, b in other.values()])
        speed = force_chain.name.removeprefix("force ")
        lines.append(
            f"| {speed} (not acted on), 150-300 mm | {rate(stats >= kept)} | "
            f"{rate((stats >= kept) & banded)} (its own 95th percentile {np.percentile(stats, 95):.1f}) |"
        )
    rng = np.random.default_rng(args.seed + 3)
    force_chain, us_chain = nulls.spatial_chains()
    one_sided = []
    for _ in range(args.count):
        n = int(rng.integers(150, 301))
        _, u = shared_pattern(n, rng, 2.0)
        one_sided.append(check_agreement(force_chain.apply(rng.standard_normal(n)), u, 1.0, config))
    stats = np.array([c.statistic for c in one_sided])
    banded = np.array([min(c.band_fractions.values()) >= config.min_band_fraction for c in one_sided])
    lines += [
        f"| a pattern (SNR 2) in the ultrasound, noise in the force, 150-300 mm | {rate(stats >= kept)} | "
        f"{rate((stats >= kept) & banded)} |",
        "",
        "## Detection power on pairs sharing one pattern (SYNTHETIC)",
        "",
        "Pairs of 150-300 mm, spacing 25-45 mm, each signal with its own chain's noise at the SNR (RMS after "
        f"the chain); {args.count // 2} pairs per SNR. The ultrasound's contrast figure is not applied (the "
        "mixed signals are not probabilities).",
        "",
        "| SNR | force passes alone | ultrasound passes alone | both fail alone, they agree "
        "| fusion has an input (either passes or they agree) |",
        "|---|---|---|---|---|",
    ]
    for snr in SNRS:
        f_ok, u_ok, agree = [], [], []
        for _ in range(args.count // 2):
            n = int(rng.integers(150, 301))
            f, u = shared_pattern(n, rng, snr)
            f_ok.append(check_signal(f, 1.0, "force", config).informative)
            u_ok.append(check_signal(u, 1.0, "us", SignalCheckConfig(min_contrast=0.0)).informative)
            agree.append(check_agreement(f, u, 1.0, config).agrees)
        fa, ua, ag = np.array(f_ok), np.array(u_ok), np.array(agree)
        lines.append(
            f"| {snr:g} | {fa.mean():.2f} | {ua.mean():.2f} | {(~fa & ~ua & ag).mean():.2f} | "
            f"{(fa | ua | ag).mean():.2f} |"
        )
    lines += ["", f"Ran in {time.time() - t0:.0f} s."]
    text = "\n".join(lines) + "\n"
    write_atomic(args.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
