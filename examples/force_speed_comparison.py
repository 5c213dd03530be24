"""Does the force signal look the same at 12, 20 and 40 mm/s? A study on SIMULATED sessions.

One simulated subject (BMI 26, hence the paper's 15 N set point) is scanned at the paper's three speeds
(same subject object, one seed per scan, no corruptions, no frames). The force signal is computed with the
`paper` (0.05/0.3 Hz, time domain), `authors-code` (Wn 0.01/0.05 on the authors' position grid) and
`spatial` (1/150 and 1/15 cycles/mm) presets on one common 1 mm grid, and compared across speeds:
Pearson correlation and RMS difference of the normalised signals for each pair of speeds, and where the
signal's peak near each labelled level lies relative to the level's centre.

    python examples/force_speed_comparison.py [out_folder]   # default: examples/figures

Writes force_speed_comparison.png and prints the table. Nothing here is tuned to favour a preset.
"""

from __future__ import annotations

import itertools
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt

from spinefuse.io import Session, open_session
from spinefuse.signals.force import ForceSignal, force_signal
from spinefuse.signals.force_config import ForceFilterConfig
from spinefuse.signals.grid import SpatialGrid, fit_spine_axis, make_grid, position_along_mm
from spinefuse.sim.anatomy import Subject, sample_subject
from spinefuse.sim.dynamics import ScanProtocol
from spinefuse.sim.session import SimulationConfig, simulate_session

SPEEDS_MM_S = (12.0, 20.0, 40.0)
PRESETS = ("paper", "authors-code", "spatial")
COLOURS = {12.0: "tab:green", 20.0: "tab:blue", 40.0: "tab:red"}
FloatArray = npt.NDArray[np.float64]


def _scan(subject: Subject, speed: float, folder: Path, seed: int) -> Session:
    path = folder / f"{subject.subject_id}-{speed:g}mms.mcap"
    protocol = ScanProtocol(force_setpoint_n=15.0, speed_mm_s=speed)
    simulate_session(subject, path, config=SimulationConfig(protocol=protocol, frames=False), seed=seed)
    return open_session(path)


def _common_grid(sessions: list[Session]) -> SpatialGrid:
    """1 mm grid over the range every session scanned."""
    lo, hi = -np.inf, np.inf
    for session in sessions:
        assert session.pose is not None
        s = position_along_mm(fit_spine_axis(session.pose), session.pose, session.pose.t_ns)
        lo, hi = max(lo, float(np.nanmin(s))), min(hi, float(np.nanmax(s)))
    return make_grid(np.array([lo, hi]), 1.0)


def _peaks(signal: ForceSignal, centres: list[float], half_window: float) -> list[float]:
    """Position [mm] of the maximum of the normalised signal within ± half_window of each level centre."""
    x, y = signal.grid.positions_mm, signal.values
    out = []
    for c in centres:
        inside = (np.abs(x - c) <= half_window) & np.isfinite(y)
        out.append(float(x[inside][np.argmax(y[inside])]) if np.any(inside) else float("nan"))
    return out


def _agreement(signals: dict[float, ForceSignal]) -> tuple[float, float]:
    """Mean pairwise Pearson r and RMS difference of the normalised signals over cells valid in both."""
    rs, rms = [], []
    for a, b in itertools.combinations(SPEEDS_MM_S, 2):
        ok = signals[a].valid & signals[b].valid
        ya, yb = signals[a].values[ok], signals[b].values[ok]
        rs.append(float(np.corrcoef(ya, yb)[0, 1]))
        rms.append(float(np.sqrt(np.mean((ya - yb) ** 2))))
    return float(np.mean(rs)), float(np.mean(rms))


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    subject = sample_subject(np.random.default_rng(2024), "sim-speed-01", bmi=26.0, muscularity=0.3)
    centres = [v.centre_mm for v in subject.vertebrae]
    half_window = 0.5 * float(np.mean(np.diff(centres)))
    configs = {name: ForceFilterConfig.preset(name) for name in PRESETS}
    # the other reading of the authors' Wn (fractions of the 500 Hz wrench's Nyquist): table only
    literal = ForceFilterConfig(
        name="authors-Wn-of-wrench-Nyquist",
        domain="time",
        drift_cutoff=0.01,
        lowpass_cutoff=0.05,
        normalised=True,
    )
    with tempfile.TemporaryDirectory() as tmp:
        # one seed per scan: separate recordings do not share sensor noise, skin micro-motion or shear
        sessions = {
            speed: _scan(subject, speed, Path(tmp), seed=i + 1) for i, speed in enumerate(SPEEDS_MM_S)
        }
        grid = _common_grid(list(sessions.values()))
        results = {
            name: {speed: force_signal(sessions[speed], grid, config) for speed in SPEEDS_MM_S}
            for name, config in (configs | {literal.name: literal}).items()
        }
        labels = sessions[SPEEDS_MM_S[0]].labels
    assert labels is not None

    print(
        "SIMULATED data: one subject, 15 N, speeds 12/20/40 mm/s; common 1 mm grid "
        f"{grid.start_mm:g}-{grid.end_mm:g} mm; levels {', '.join(v.level for v in subject.vertebrae)}"
    )
    header = (
        f"{'preset':30s} {'mean r':>7s} {'RMS diff':>8s}  "
        + "  ".join(f"{f'peak-centre @{s:g}':>17s}" for s in SPEEDS_MM_S)
        + f"  {'peak spread':>11s}  lowpass cycles/mm @12/20/40"
    )
    print(header)
    print("-" * len(header))
    for name, signals in results.items():
        r, rms = _agreement(signals)
        peaks = {speed: np.array(_peaks(signals[speed], centres, half_window)) for speed in SPEEDS_MM_S}
        offsets = {speed: peaks[speed] - np.array(centres) for speed in SPEEDS_MM_S}
        spread = float(np.nanmean(np.ptp(np.vstack(list(peaks.values())), axis=0)))
        cut = "/".join(
            f"{signals[s].config['effective']['lowpass_cutoff_cycles_per_mm']:.4f}" for s in SPEEDS_MM_S
        )
        cells = "  ".join(
            f"{np.nanmean(offsets[s]):+7.1f} ± {np.nanstd(offsets[s]):4.1f} mm" for s in SPEEDS_MM_S
        )
        print(f"{name:30s} {r:7.3f} {rms:8.3f}  {cells}  {spread:8.1f} mm  {cut}")
    print("peak-centre: maximum of the normalised signal within ± half a level spacing of each labelled")
    print("centre, minus that centre (mean ± SD over the 5 levels); peak spread: max − min over speeds of")
    print("each level's peak position, averaged over levels. The last row is not a preset: the authors' Wn")
    print("read as fractions of the 500 Hz wrench's Nyquist (2.5 and 12.5 Hz), for comparison only.")

    fig, axes = plt.subplots(len(PRESETS), 1, figsize=(10, 8.5), sharex=True)
    for ax, name in zip(axes, PRESETS, strict=True):
        signals = results[name]
        for level in labels.levels:
            if level.start_mm is not None and level.end_mm is not None:
                ax.axvspan(level.start_mm, level.end_mm, color="0.88", zorder=0)
                ax.text((level.start_mm + level.end_mm) / 2, 1.04, level.level, ha="center", fontsize=8)
        for speed in SPEEDS_MM_S:
            sig = signals[speed]
            ax.plot(sig.grid.positions_mm, sig.values, color=COLOURS[speed], lw=1.2, label=f"{speed:g} mm/s")
        r, rms = _agreement(signals)
        ax.set_title(f"{name}: mean pairwise r = {r:.3f}, RMS difference = {rms:.3f}", fontsize=10)
        ax.set_ylabel("force signal [0, 1]")
        ax.set_ylim(-0.05, 1.12)
    axes[0].legend(loc="lower right", fontsize=8, ncols=3)
    axes[-1].set_xlabel("position along the scan [mm]  (shaded: labelled spinous-process extents)")
    fig.suptitle(
        f"SIMULATED data: force signal of one simulated subject (BMI {subject.bmi:g}, 15 N) "
        "at 12, 20 and 40 mm/s"
    )
    fig.tight_layout()
    path = out / "force_speed_comparison.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"figure: {path}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent / "figures")
