"""Real frames, looked at: the image region, the bone cue and the frame CNN's score on every real frame.

    python examples/real_frames.py [--avi PATH] [--plus PATH] [--models BUNDLE] \
        [--out examples/figures/real_frames.png]

Reads the 36 real transverse frames of `../shared/external/spine-us/output_original.avi` (XviD; needs PyAV,
`pip install av`) and the 21 frames of the PLUS phantom sweep `SpinePhantomFreehand.igs.mha`. For each set
the image region is found once (`models.frame_region`), every frame is prepared and scored by the bundle's
frame CNN (default: the shipped bundle) and by the bone cue (`signals.bone_cue`). Each panel shows the
recorded frame with the region (red box), the midline band searched by the cue (dashed), the strongest
reflector per block column (dots: yellow where its bone evidence ≥ 0.3), the reflector the cue came from
(a cyan bar), and under it the cue and the CNN's vertebra probability. Prints one line per frame.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np
from bmode_vs_real import read_real  # examples/bmode_vs_real.py

from spinefuse.fusion.bundle import load_bundle
from spinefuse.io import open_session
from spinefuse.models import SHIPPED_BUNDLE
from spinefuse.models.frame_region import FrameRegion, find_frame_region, session_frame_region
from spinefuse.models.scoring import score_frames
from spinefuse.models.scoring_config import ScoringConfig
from spinefuse.signals.bone_cue import FrameCue, frame_cue

ROOT = Path(__file__).resolve().parents[1]
EXTERNAL = ROOT.parent / "shared" / "external" / "spine-us"


def cnn_scores(model: Any, images: list[np.ndarray]) -> np.ndarray:
    from spinefuse.io.session import CallableFrameSource, FrameStream

    t = np.arange(len(images), dtype=np.int64) * 33_333_333
    stream = FrameStream(CallableFrameSource(t, lambda i: images[i]))
    return score_frames(model, stream, ScoringConfig(stride=1)).per_frame()


def draw(ax: Any, image: np.ndarray, region: FrameRegion, cue: FrameCue, cnn: float, title: str) -> None:
    from matplotlib.patches import Rectangle

    ax.imshow(image, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
    r0, r1 = region.rows
    c0, c1 = region.cols
    ax.add_patch(Rectangle((c0 - 0.5, r0 - 0.5), c1 - c0, r1 - r0, fill=False, ec="red", lw=1.2))
    n = len(cue.column_depth)
    h, w = region.output_shape or (region.height, region.width)
    sy, sx = region.height / h, region.width / w  # prepared → recorded pixels
    x = c0 + (np.arange(n) + 0.5) / n * w * sx
    y = r0 + cue.column_depth * h * sy
    strong = cue.column_evidence >= 0.3
    ax.scatter(x[~strong], y[~strong], s=3, c="#6688ff", linewidths=0)
    ax.scatter(x[strong], y[strong], s=5, c="yellow", linewidths=0)
    for b in cue.band:
        xb = c0 + b / n * w * sx
        ax.plot([xb, xb], [r0, r1 - 1], ls="--", c="white", lw=0.6, alpha=0.7)
    if np.isfinite(cue.depth_fraction):
        yb = r0 + cue.depth_fraction * h * sy
        xl, xr = c0 + cue.band[0] / n * w * sx, c0 + cue.band[1] / n * w * sx
        ax.plot([xl, xr], [yb, yb], c="cyan", lw=1.5)
    ax.set_title(f"{title}\ncue {cue.cue:.2f}  CNN {cnn:.2f}", fontsize=7)
    ax.set_xticks([])
    ax.set_yticks([])


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--avi", type=Path, default=EXTERNAL / "output_original.avi")
    parser.add_argument("--plus", type=Path, default=EXTERNAL / "SpinePhantomFreehand.igs.mha")
    parser.add_argument("--models", type=Path, default=SHIPPED_BUNDLE)
    parser.add_argument("--out", type=Path, default=ROOT / "examples" / "figures" / "real_frames.png")
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    model = load_bundle(args.models).frame_model
    sets: list[tuple[str, list[np.ndarray], FrameRegion]] = []
    avi = list(read_real(args.avi))
    sets.append(("AVI", avi, find_frame_region(avi)))
    if args.plus.is_file():
        session = open_session(args.plus)
        assert session.frames is not None
        region = session_frame_region(session)
        assert region is not None
        sets.append(("PLUS", [f.image for f in session.frames], region))
    panels = sum(len(images) for _, images, _ in sets)
    ncols = 9
    nrows = sum(-(-len(images) // ncols) for _, images, _ in sets)
    fig, axes = plt.subplots(nrows, ncols, figsize=(ncols * 1.9, nrows * 2.25))
    flat = list(np.ravel(axes))
    k = 0
    for name, images, region in sets:
        print(f"{name}: region {region.summary()}")
        prepared = [region.prepare(img) for img in images]
        cues = [frame_cue(p) for p in prepared]
        cnn = cnn_scores(model, prepared)
        for i, (img, cue) in enumerate(zip(images, cues, strict=True)):
            draw(flat[k], img, region, cue, float(cnn[i]), f"{name} {i}")
            depth = f"{cue.depth_fraction:.2f}" if np.isfinite(cue.depth_fraction) else "—"
            print(f"{name} {i:2d}: cue {cue.cue:.3f} (reflector at {depth} of the depth)  CNN {cnn[i]:.3f}")
            k += 1
        while k % ncols:
            flat[k].axis("off")
            k += 1
        print(
            f"{name}: cue {np.mean([c.cue for c in cues]):.3f} ± {np.std([c.cue for c in cues]):.3f}, "
            f"CNN {cnn.mean():.3f} ± {cnn.std():.3f} (mean ± std over {len(images)} frames)"
        )
    for ax in flat[k:]:
        ax.axis("off")
    fig.suptitle(
        f"{panels} real frames: image region (red), cue midline band (dashed), strongest reflector per "
        "column "
        "(yellow: bone evidence ≥ 0.3), the cue's reflector (cyan); cue and shipped frame CNN score above "
        "each",
        fontsize=8,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.98))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=90)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
