"""Real transverse spine frames beside simulated ones, with their gray-level statistics.

Reads the 36 real frames of `../shared/external/spine-us/output_original.avi` (XviD; needs PyAV, `av`),
renders a vertebra, a gap and a sacrum frame of a simulated subject with `spinefuse.sim.bmode`, and writes
`examples/bmode_vs_real.png`: real frames on top, simulated below, and the histograms of both. Prints mean,
std and percentiles of the real frames (their image area) and of a simulated sweep.

    python examples/bmode_vs_real.py [--avi PATH] [--out PATH] [--bmi 20] [--seed 3]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_AVI = ROOT.parent / "shared" / "external" / "spine-us" / "output_original.avi"
REAL_FRAMES = (0, 24, 30)  # a spinous process with its shadow; two frames with deeper structures
DISPLAY = (380, 400)  # width, height [px] of each panel: the simulated field is 38 mm × 40 mm


def read_real(path: Path) -> np.ndarray:
    """All frames of the AVI as (n, H, W) uint8, gray."""
    try:
        import av
    except ImportError:
        sys.exit("Error: PyAV (`pip install av`) is needed to read the real AVI; it is not installed.")
    if not path.is_file():
        sys.exit(f"Error: real frames not found at {path} (pass --avi PATH).")
    with av.open(str(path)) as container:
        frames = [f.to_ndarray(format="gray") for f in container.decode(video=0)]
    return np.stack(frames)


def image_area(frames: np.ndarray) -> tuple[slice, slice]:
    """Rows and columns of the scan area: the real frames carry a black band (a few marks on it) at left."""
    mean = frames.mean(axis=0)
    cols = np.flatnonzero(np.median(mean, axis=0) > 3.0)
    rows = np.flatnonzero(np.median(mean[:, cols], axis=1) > 3.0)
    return slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]) + 2, int(cols[-1]) + 1)


def stats(pixels: np.ndarray) -> str:
    p = np.percentile(pixels, [1, 5, 25, 50, 75, 95, 99])
    return f"mean {pixels.mean():6.1f}  std {pixels.std():5.1f}  p1/5/25/50/75/95/99 " + "/".join(
        f"{v:.0f}" for v in p
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--avi", type=Path, default=DEFAULT_AVI)
    parser.add_argument("--out", type=Path, default=ROOT / "examples" / "bmode_vs_real.png")
    parser.add_argument("--bmi", type=float, default=20.0)
    parser.add_argument("--seed", type=int, default=3)
    args = parser.parse_args()

    real = read_real(args.avi)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    from spinefuse.sim.anatomy import cross_section, sample_subject
    from spinefuse.sim.bmode import BModeRenderer
    from spinefuse.sim.bmode_config import BModeConfig

    rows, cols = image_area(real)
    real_area = real[:, rows, cols]

    subject = sample_subject(np.random.default_rng(args.seed), "example", bmi=args.bmi)
    renderer = BModeRenderer(BModeConfig(), seed=args.seed)
    v = subject.vertebrae[1]
    gap_s = 0.5 * (v.end_mm + subject.vertebrae[2].start_mm)
    shown = [
        ("vertebra", cross_section(subject, v.centre_mm, 2.0)),
        ("gap", cross_section(subject, gap_s, 2.0)),
        ("sacrum", cross_section(subject, 0.5 * subject.sacrum_end_mm, 2.0)),
    ]
    sim_shown = [renderer.render(sec) for _, sec in shown]
    sweep = np.arange(0.0, subject.span_mm, subject.span_mm / 36)
    sim_sweep = np.stack([renderer.render(cross_section(subject, float(s), 2.0)) for s in sweep])

    def panel(a: np.ndarray) -> np.ndarray:
        return np.asarray(Image.fromarray(a).resize(DISPLAY, Image.Resampling.BILINEAR))

    fig = plt.figure(figsize=(11.4, 10.4), dpi=100)
    grid = fig.add_gridspec(3, 3, height_ratios=[1.0, 1.0, 0.55], hspace=0.28, wspace=0.06)
    for i, idx in enumerate(REAL_FRAMES):
        ax = fig.add_subplot(grid[0, i])
        ax.imshow(panel(real_area[idx]), cmap="gray", vmin=0, vmax=255)
        ax.set_title(f"REAL  {args.avi.name}  frame {idx}", fontsize=9)
        ax.axis("off")
    for i, ((kind, sec), frame) in enumerate(zip(shown, sim_shown, strict=True)):
        ax = fig.add_subplot(grid[1, i])
        ax.imshow(panel(frame), cmap="gray", vmin=0, vmax=255)
        depth = {"vertebra": sec.tip_depth_mm, "gap": sec.lamina_depth_mm, "sacrum": sec.sacrum_depth_mm}[
            kind
        ]
        what = {"vertebra": "tip", "gap": "lamina", "sacrum": "sacrum"}[kind]
        ax.set_title(f"SIMULATED  {kind}  (BMI {subject.bmi:.0f}, {what} {depth:.1f} mm)", fontsize=9)
        ax.axis("off")
    ax = fig.add_subplot(grid[2, :])
    bins = np.arange(257)
    ax.hist(real_area.ravel(), bins=bins, density=True, histtype="step", color="k", label="real, 36 frames")
    ax.hist(
        sim_sweep.ravel(), bins=bins, density=True, histtype="step", color="tab:red", label="simulated sweep"
    )
    ax.set_xlim(0, 255)
    ax.set_xlabel("gray level")
    ax.set_ylabel("density")
    ax.legend(fontsize=9)
    ax.set_title(
        "gray-level histograms (real: scan area, black band excluded; simulated: 36 frames)", fontsize=9
    )
    fig.suptitle(
        "Top: real transverse frames (robotic spine scan, maryviktory/Polyu_navigation). "
        "Bottom: spinefuse.sim.bmode, 800×600, from geometry only",
        fontsize=10,
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    plt.close(fig)

    print(
        f"real      ({len(real_area)} frames, {real_area.shape[2]}x{real_area.shape[1]}): {stats(real_area)}"
    )
    print(f"simulated ({len(sim_sweep)} frames, sweep):            {stats(sim_sweep)}")
    for idx in REAL_FRAMES:
        print(f"real frame {idx:2d}:       {stats(real_area[idx])}")
    for (kind, _), frame in zip(shown, sim_shown, strict=True):
        print(f"simulated {kind:9s}: {stats(frame)}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
