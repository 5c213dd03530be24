"""Each randomisation family beside the real recordings: frames and force, with the same measurements.

Real data (not ours, read-only): the 36 transverse frames of `../shared/external/spine-us/output_original.avi`
(640 × 640, XviD; needs PyAV, `pip install av`) and the UR3 scan `Move_thread_output0.csv` (read with
`spinefuse.io.open_session`). For every family of `spinefuse.sim.families` it simulates SIMULATED sessions
(corruptions off, so that the family's own randomisation is what shows) at the real capture's frame size and,
for the force, at the real scan's set point and speed (median |Fz| and the pose's mean cruise speed), and
measures both sides with the same code:

* gray-level histogram of whole frames (what a model is given): mean, std, 1-D Wasserstein distance to the
  real histogram;
* speckle autocorrelation width: full width at half maximum [px] of the autocorrelation of the frame minus
  its Gaussian-smoothed self (σ = 6 px, which removes anatomy and keeps the grain), axial (rows) and lateral
  (columns), inside the scanner image (letterbox excluded);
* bright-echo contrast: in each central column of the scanner image, the brightest echo below the top 8 %
  (smoothed over 9 rows) minus the mean gray 2–10 % of the image height beneath it (the shadow under bone);
  median over columns and frames [gray levels];
* force: Fy and Fz ranges (1st–99th percentile) [N] over the moving part; noise, std of first differences /
  √2 at the real CSV's sample rate [N]; dominant period of Fy (peak of its spectrum in 0.05–3 Hz after the
  paper's drift removal, a 0.05 Hz Butterworth low-pass subtracted) [s] and the distance it spans [mm].

A family's row averages its sessions (the percentiles, widths and levels of each session, then their mean);
the gaps table gives the span of those family means and, beside it, the span over every simulated session
measured alone (a family's randomisation draws per session, so a mean of a few sessions shows its middle,
not its range). The families share their session seeds (100, 101, …), so sessions of the same index draw
the same contact and scan values in families that randomise them alike.

Nothing is tuned to match: the gaps are reported as they are. Writes `examples/figures/sim_vs_real.png` and
`examples/results/sim_vs_real.md`.

    python examples/sim_vs_real.py [--seeds 2] [--families invivo,phantom] [--out-dir examples]
"""

from __future__ import annotations

import argparse
import shlex
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter, uniform_filter1d
from scipy.signal import butter, periodogram, sosfiltfilt
from scipy.stats import wasserstein_distance

ROOT = Path(__file__).resolve().parents[1]
EXTERNAL = ROOT.parent / "shared" / "external" / "spine-us"
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bmode_vs_real import image_area, read_real  # noqa: E402  (the project's real-frame reader)

from spinefuse.studies.provenance import provenance  # noqa: E402


@dataclass
class Measures:
    """The measurements of one source (the real data or one family's sessions)."""

    name: str
    frames: np.ndarray  # a few frames for the figure
    hist: np.ndarray  # 256-bin density of whole frames
    mean: float
    std: float
    acf_axial_px: float
    acf_lateral_px: float
    contrast: float
    fy_range: tuple[float, float]
    fz_range: tuple[float, float]
    noise_fy_n: float
    noise_fz_n: float
    period_s: float
    period_mm: float
    fy_trace: tuple[np.ndarray, np.ndarray]  # position [mm], Fy [N]
    note: str = ""
    sessions: list[Measures] = field(default_factory=list)  # a family's sessions, each measured alone


def _fwhm(profile: np.ndarray) -> float:
    """Full width at half maximum [px] of a symmetric autocorrelation profile centred at index len // 2."""
    c = len(profile) // 2
    half = profile[c:] / profile[c]
    below = np.flatnonzero(half < 0.5)
    if below.size == 0:
        return float("nan")
    k = int(below[0])
    # linear interpolation between k - 1 (≥ 0.5) and k (< 0.5)
    x = (k - 1) + (half[k - 1] - 0.5) / (half[k - 1] - half[k])
    return float(2.0 * x)


def speckle_acf_px(frames: np.ndarray, box: tuple[slice, slice]) -> tuple[float, float]:
    """Median FWHM [px] of the speckle autocorrelation, axial and lateral (see the module docstring)."""
    axial, lateral = [], []
    for f in frames:
        a = f[box].astype(np.float64)
        hp = a - gaussian_filter(a, 6.0)
        spec = np.abs(np.fft.fft2(hp)) ** 2
        acf = np.fft.fftshift(np.real(np.fft.ifft2(spec)))
        r, c = acf.shape[0] // 2, acf.shape[1] // 2
        axial.append(_fwhm(acf[:, c]))
        lateral.append(_fwhm(acf[r, :]))
    return float(np.nanmedian(axial)), float(np.nanmedian(lateral))


def echo_contrast(frames: np.ndarray, box: tuple[slice, slice]) -> float:
    """Median over central columns and frames of brightest echo minus the mean 2–10 % of the height below."""
    values = []
    for f in frames:
        a = f[box].astype(np.float64)
        h, w = a.shape
        cols = a[:, w // 4 : 3 * w // 4]
        smooth = uniform_filter1d(cols, 9, axis=0)
        top = int(0.08 * h)
        peak_rows = top + np.argmax(smooth[top:], axis=0)
        lo, hi = int(0.02 * h), int(0.10 * h)
        for j, r in enumerate(peak_rows):
            if r + hi >= h:
                continue
            values.append(smooth[r, j] - cols[r + lo : r + hi, j].mean())
    return float(np.median(values)) if values else float("nan")


def force_measures(
    t_s: np.ndarray, s_mm: np.ndarray, force: np.ndarray, rate_hz: float
) -> tuple[tuple[float, float], tuple[float, float], float, float, float, float, np.ndarray, np.ndarray]:
    """Ranges, noise, dominant period of the force while the probe moves (see the module docstring)."""
    v = np.gradient(s_mm, t_s)
    moving = v > 0.3 * np.percentile(v, 95)
    idx = np.flatnonzero(moving)
    sel = slice(int(idx[0]), int(idx[-1]) + 1)
    t, s, f = t_s[sel], s_mm[sel], force[sel]
    # resample at the real CSV's rate (white noise keeps its per-sample std when decimated)
    tg = np.arange(t[0], t[-1], 1.0 / rate_hz)
    fy = np.interp(tg, t, f[:, 1])
    fz = np.interp(tg, t, f[:, 2])
    sg = np.interp(tg, t, s)
    noise = [float(np.std(np.diff(x)) / np.sqrt(2.0)) for x in (fy, fz)]
    # the paper's drift removal: subtract a 2nd-order Butterworth low-pass at 0.05 Hz (zero phase)
    drift = sosfiltfilt(butter(2, 0.05, fs=rate_hz, output="sos"), fy)
    freq, power = periodogram(fy - drift, fs=rate_hz)
    band = (freq >= 0.05) & (freq <= 3.0)
    peak = float(freq[band][int(np.argmax(power[band]))])
    speed = float((sg[-1] - sg[0]) / (tg[-1] - tg[0]))
    ranges = [tuple(float(v) for v in np.percentile(x, [1, 99])) for x in (fy, fz)]
    return (
        (ranges[0][0], ranges[0][1]),
        (ranges[1][0], ranges[1][1]),
        noise[0],
        noise[1],
        1.0 / peak,
        speed / peak,
        sg - sg[0],
        fy,
    )


def measure_frames(
    frames: np.ndarray, box: tuple[slice, slice]
) -> tuple[np.ndarray, float, float, float, float, float]:
    hist = np.bincount(frames.ravel(), minlength=256).astype(np.float64)
    hist /= hist.sum()
    ax, lat = speckle_acf_px(frames, box)
    return hist, float(frames.mean()), float(frames.std()), ax, lat, echo_contrast(frames, box)


def measure_real(avi: Path, csv: Path) -> tuple[Measures, float, float, float]:
    """The real frames and force; also the CSV's set point [N], cruise speed [mm/s] and sample rate [Hz]."""
    from spinefuse.io import open_session

    frames = read_real(avi)
    box = image_area(frames)
    hist, mean, std, ax, lat, con = measure_frames(frames, box)
    session = open_session(csv)
    assert session.wrench is not None and session.pose is not None
    t_w = (session.wrench.t_ns - session.wrench.t_ns[0]) * 1e-9
    p = session.pose.position_m
    axis = (p[-1] - p[0]) / np.linalg.norm(p[-1] - p[0])
    s_pose = (p - p[0]) @ axis * 1e3
    s = np.interp(session.wrench.t_ns, session.pose.t_ns, s_pose)
    rate = 1.0 / float(np.median(np.diff(t_w)))
    fy_r, fz_r, n_y, n_z, per_s, per_mm, sg, fy = force_measures(t_w, s, session.wrench.force_n, rate)
    v = np.gradient(s, t_w)
    speed = float(np.median(v[v > 0.3 * np.percentile(v, 95)]))
    setpoint = float(np.median(np.abs(session.wrench.force_n[:, 2])))
    m = Measures(
        "REAL",
        frames[[0, 12, 24]],
        hist,
        mean,
        std,
        ax,
        lat,
        con,
        fy_r,
        fz_r,
        n_y,
        n_z,
        per_s,
        per_mm,
        (sg, fy),
    )
    return m, setpoint, speed, rate


def measure_family(
    name: str, seeds: int, frame_size: tuple[int, int], setpoint: float, speed: float, rate: float
) -> Measures:
    """SIMULATED sessions of family `name` (seeds 0 … seeds − 1), measured like the real data."""
    from spinefuse.io import open_session
    from spinefuse.sim.anatomy import sample_subject
    from spinefuse.sim.corruptions import CorruptionRates
    from spinefuse.sim.dynamics import ScanProtocol
    from spinefuse.sim.families import get_family
    from spinefuse.sim.randomise import draw_session_config, session_rng
    from spinefuse.sim.session import SensorConfig, SimulationConfig, simulate_session

    fam = get_family(name)
    all_frames, boxes, force_parts, notes = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(seeds):
            subject = sample_subject(np.random.default_rng(100 + seed), f"{name}-{seed}", ranges=fam.anatomy)
            base = SimulationConfig(
                protocol=ScanProtocol(force_setpoint_n=round(setpoint, 1), speed_mm_s=round(speed, 1)),
                sensors=replace(SensorConfig(), frame_rate_hz=2.0),  # frames every 0.5 s: enough to measure
                corruptions=CorruptionRates(),
                frame_size=frame_size,
            )
            config = draw_session_config(fam, subject, base, session_rng(100 + seed))
            path = Path(tmp) / f"{seed}.mcap"
            simulate_session(subject, path, config=config, seed=100 + seed)
            session = open_session(path)
            assert session.frames is not None and session.wrench is not None and session.pose is not None
            frames = np.stack([f.image for f in session.frames])
            box = (slice(None), slice(None))
            if config.display is not None:
                left, top, right, bottom = config.display.image_box
                w, h = frame_size
                box = (slice(round(top * h), round(bottom * h)), slice(round(left * w) + 2, round(right * w)))
            all_frames.append(frames)
            boxes.append(box)
            t_w = (session.wrench.t_ns - session.wrench.t_ns[0]) * 1e-9
            p = session.pose.position_m
            axis = (p[-1] - p[0]) / np.linalg.norm(p[-1] - p[0])
            s = np.interp(session.wrench.t_ns, session.pose.t_ns, (p - p[0]) @ axis * 1e3)
            force_parts.append(force_measures(t_w, s, session.wrench.force_n, rate))
            if config.randomisation is not None:
                im = config.randomisation.get("image", {})
                notes.append(f"{im.get('appearance', '')} {im.get('frequency_mhz', 7.5)} MHz")
    per = [measure_frames(f, b) for f, b in zip(all_frames, boxes, strict=True)]
    hist = np.mean([p[0] for p in per], axis=0)
    fp = force_parts
    sessions = [
        Measures(
            f"{name}-{i}",
            frames[:1],
            p[0],
            p[1],
            p[2],
            p[3],
            p[4],
            p[5],
            x[0],
            x[1],
            x[2],
            x[3],
            x[4],
            x[5],
            (x[6], x[7]),
        )
        for i, (frames, p, x) in enumerate(zip(all_frames, per, fp, strict=True))
    ]
    return Measures(
        name,
        all_frames[0][np.linspace(len(all_frames[0]) * 0.3, len(all_frames[0]) * 0.7, 3).astype(int)],
        hist,
        float(np.mean([p[1] for p in per])),
        float(np.mean([p[2] for p in per])),
        float(np.mean([p[3] for p in per])),
        float(np.mean([p[4] for p in per])),
        float(np.mean([p[5] for p in per])),
        (float(np.mean([x[0][0] for x in fp])), float(np.mean([x[0][1] for x in fp]))),
        (float(np.mean([x[1][0] for x in fp])), float(np.mean([x[1][1] for x in fp]))),
        float(np.mean([x[2] for x in fp])),
        float(np.mean([x[3] for x in fp])),
        float(np.median([x[4] for x in fp])),
        float(np.median([x[5] for x in fp])),
        (fp[0][6], fp[0][7]),
        "; ".join(notes),
        sessions,
    )


def w1(hist: np.ndarray, ref: np.ndarray) -> float:
    levels = np.arange(256)
    return float(wasserstein_distance(levels, levels, hist + 1e-12, ref + 1e-12))


def gaps(real: Measures, sims: list[Measures]) -> str:
    """Per measure: the real value, the families' span, and whether the real value lies inside it."""
    measures: dict[str, Callable[[Measures], float]] = {
        "gray mean": lambda m: m.mean,
        "gray std": lambda m: m.std,
        "speckle ACF FWHM axial [px]": lambda m: m.acf_axial_px,
        "speckle ACF FWHM lateral [px]": lambda m: m.acf_lateral_px,
        "bright-echo contrast [gray]": lambda m: m.contrast,
        "Fy p1 [N]": lambda m: m.fy_range[0],
        "Fy p99 [N]": lambda m: m.fy_range[1],
        "Fz p1–p99 span [N]": lambda m: m.fz_range[1] - m.fz_range[0],
        "noise Fy [N]": lambda m: m.noise_fy_n,
        "noise Fz [N]": lambda m: m.noise_fz_n,
        "Fy period [mm]": lambda m: m.period_mm,
    }
    lines = [
        "| measure | REAL | SIMULATED families (min … max) | REAL inside? | closest family "
        "| SIMULATED sessions (min … max) | REAL inside the sessions? |",
        "|---|---|---|---|---|---|---|",
    ]

    def where(r: float, lo: float, hi: float) -> str:
        return "yes" if lo <= r <= hi else ("no (above)" if r > hi else "no (below)")

    for label, get in measures.items():
        values = {m.name: float(get(m)) for m in sims}
        lo, hi = min(values.values()), max(values.values())
        r = float(get(real))
        closest = min(values, key=lambda k: abs(values[k] - r))
        each = [float(get(x)) for m in sims for x in m.sessions] or list(values.values())
        s_lo, s_hi = min(each), max(each)
        lines.append(
            f"| {label} | {r:.3g} | {lo:.3g} … {hi:.3g} | {where(r, lo, hi)} "
            f"| {closest} ({values[closest]:.3g}) | {s_lo:.3g} … {s_hi:.3g} | {where(r, s_lo, s_hi)} |"
        )
    w = {m.name: w1(m.hist, real.hist) for m in sims}
    best = min(w, key=lambda k: w[k])
    lines.append(
        f"\nHistogram distance W1 to the real frames: {min(w.values()):.1f} ({best}) … {max(w.values()):.1f} "
        f"({max(w, key=lambda k: w[k])}) gray levels; the unrandomised `paper` family: "
        f"{w.get('paper', float('nan')):.1f}."
    )
    return "\n".join(lines) + "\n"


def table(real: Measures, sims: list[Measures], meta: str) -> str:
    head = (
        "| source | gray mean | gray std | W1 to real [gray] | speckle ACF FWHM axial / lateral [px] "
        "| bright-echo contrast [gray] | Fy p1–p99 [N] | Fz p1–p99 [N] | noise Fy / Fz [N] "
        "| Fy period [s] (mm) |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )
    rows = []
    for m in [real, *sims]:
        rows.append(
            f"| {m.name} | {m.mean:.1f} | {m.std:.1f} | {w1(m.hist, real.hist):.1f} | "
            f"{m.acf_axial_px:.1f} / {m.acf_lateral_px:.1f} | {m.contrast:.0f} | "
            f"{m.fy_range[0]:.2f} … {m.fy_range[1]:.2f} | {m.fz_range[0]:.2f} … {m.fz_range[1]:.2f} | "
            f"{m.noise_fy_n:.3f} / {m.noise_fz_n:.3f} | {m.period_s:.1f} ({m.period_mm:.0f}) |"
        )
    return (
        "# Randomisation families vs the real recordings (SIMULATED vs REAL)\n\n"
        + meta
        + "\n\n"
        + head
        + "\n".join(rows)
        + "\n\n## Gaps (computed from the table above)\n\n"
        + gaps(real, sims)
    )


def figure(real: Measures, sims: list[Measures], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = 1 + len(sims)
    fig = plt.figure(figsize=(max(14.0, 1.6 * n), 10.5), dpi=90)
    grid = fig.add_gridspec(
        4,
        n,
        height_ratios=[1.0, 1.0, 1.25, 1.25],
        hspace=0.5,
        wspace=0.1,
        top=0.93,
        bottom=0.08,
        left=0.05,
        right=0.98,
    )
    for i, m in enumerate([real, *sims]):
        for r in range(2):
            ax = fig.add_subplot(grid[r, i])
            ax.imshow(m.frames[r + (1 if r and len(m.frames) > 2 else 0)], cmap="gray", vmin=0, vmax=255)
            ax.axis("off")
            if r == 0:
                ax.set_title(m.name if m is real else f"SIM {m.name}", fontsize=8)
    third = max(1, n // 3)
    ax = fig.add_subplot(grid[2, :third])
    for m in [real, *sims]:
        ax.plot(
            np.arange(256),
            m.hist,
            lw=2.0 if m is real else 0.9,
            color="k" if m is real else None,
            label=m.name,
        )
    ax.set_yscale("log")
    ax.set_ylim(1e-5, 1.0)
    ax.set_xlabel("gray level")
    ax.set_ylabel("density (log)")
    ax.set_title("histograms (whole frames)", fontsize=9)
    ax.legend(fontsize=6, ncol=2)
    ax = fig.add_subplot(grid[2, third : 2 * third])
    names = [m.name for m in [real, *sims]]
    x = np.arange(len(names))
    ax.bar(x - 0.2, [m.acf_axial_px for m in [real, *sims]], 0.4, label="axial")
    ax.bar(x + 0.2, [m.acf_lateral_px for m in [real, *sims]], 0.4, label="lateral")
    ax.set_xticks(x, names, rotation=60, fontsize=7)
    ax.set_ylabel("ACF FWHM [px]")
    ax.set_title("speckle size", fontsize=9)
    ax.legend(fontsize=7)
    ax = fig.add_subplot(grid[2, 2 * third :])
    ax.bar(x, [m.contrast for m in [real, *sims]], color=["k"] + ["tab:blue"] * len(sims))
    ax.set_xticks(x, names, rotation=60, fontsize=7)
    ax.set_ylabel("gray levels")
    ax.set_title("bright-echo contrast", fontsize=9)
    ax = fig.add_subplot(grid[3, : n // 2])
    for m in [real, *sims]:
        s, fy = m.fy_trace
        ax.plot(s, fy, lw=1.6 if m is real else 0.7, color="k" if m is real else None, label=m.name)
    ax.set_xlabel("position along the scan [mm]")
    ax.set_ylabel("Fy [N]")
    ax.set_title("Fy along the scan (sensor frame; each family's first session)", fontsize=9)
    ax.legend(fontsize=6, ncol=3)
    ax = fig.add_subplot(grid[3, n // 2 :])
    ax.bar(x - 0.2, [m.noise_fy_n for m in [real, *sims]], 0.4, label="noise Fy")
    ax.bar(x + 0.2, [m.noise_fz_n for m in [real, *sims]], 0.4, label="noise Fz")
    ax.set_yscale("log")
    ax.set_xticks(x, names, rotation=60, fontsize=7)
    ax.set_ylabel("N (log)")
    ax.set_title("force noise at the real CSV's rate", fontsize=9)
    ax.legend(fontsize=7)
    fig.suptitle(
        "REAL (spine-us: output_original.avi, Move_thread_output0.csv) vs SIMULATED families", fontsize=10
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--avi", type=Path, default=EXTERNAL / "output_original.avi")
    parser.add_argument("--csv", type=Path, default=EXTERNAL / "Move_thread_output0.csv")
    parser.add_argument("--seeds", type=int, default=2, help="sessions per family")
    parser.add_argument("--families", default="", help="comma-separated (default: all)")
    parser.add_argument("--out-dir", type=Path, default=ROOT / "examples")
    args = parser.parse_args()
    from spinefuse.sim.families import list_families

    names = [n for n in args.families.split(",") if n] or list(list_families())
    started = time.time()
    real, setpoint, speed, rate = measure_real(args.avi, args.csv)
    size = (real.frames.shape[2], real.frames.shape[1])
    sims = []
    for name in names:
        sims.append(measure_family(name, args.seeds, size, setpoint, speed, rate))
        print(f"{name}: done ({time.time() - started:.0f} s)", flush=True)
    meta = (
        f"Real frames: {args.avi.name}, {len(read_real(args.avi))} frames {size[0]}×{size[1]}. Real force: "
        f"{args.csv.name} ({rate:.1f} Hz; set point ≈ {setpoint:.1f} N from median |Fz|, cruise ≈ "
        f"{speed:.1f} mm/s from the pose). SIMULATED: {args.seeds} session(s) per family at "
        f"{size[0]}×{size[1]} px, "
        f"{round(setpoint, 1)} N, {round(speed, 1)} mm/s, corruptions off, seeds 100…{99 + args.seeds}; "
        "frames measured every 0.5 s. Measures as in examples/sim_vs_real.py's docstring; px are px of "
        "each frame (the real capture's mm per px is unknown). Nothing was tuned to match."
    )
    md = table(real, sims, meta)
    header = provenance("python examples/sim_vs_real.py " + shlex.join(sys.argv[1:])).markdown()
    md = md.replace("\n\n", "\n\n" + header + "\n", 1)  # below the title
    (args.out_dir / "results").mkdir(parents=True, exist_ok=True)
    (args.out_dir / "results" / "sim_vs_real.md").write_text(md)
    figure(real, sims, args.out_dir / "figures" / "sim_vs_real.png")
    print(md)
    print(
        f"wrote {args.out_dir / 'results' / 'sim_vs_real.md'}, {args.out_dir / 'figures' / 'sim_vs_real.png'}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
