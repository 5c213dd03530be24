"""Pieces the benchmarks share."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def make_bundle(root: Path, input_px: int = 64) -> Path:
    """A bundle with untrained weights of the real architectures (ResNet18 at `input_px`, paper MS-TCNs)."""
    from spinefuse.fusion.bundle import write_bundle
    from spinefuse.fusion.sequence import CHANNELS
    from spinefuse.levels.scheme import TRUSTED_FIRST
    from spinefuse.models.checkpoint import save_checkpoint
    from spinefuse.models.frames import CLASSES, Preprocessing, build_frame_model
    from spinefuse.models.mstcn import MSTCN, MSTCNConfig
    from spinefuse.signals.settings import SignalSettings

    root.mkdir(parents=True, exist_ok=True)
    settings = SignalSettings()
    cnn = save_checkpoint(
        root / "frame_cnn",
        build_frame_model("resnet18"),
        {
            "architecture": "resnet18",
            "classes": list(CLASSES),
            "preprocessing": Preprocessing(input_size=(input_px, input_px)).to_dict(),
        },
    )
    localisers = {}
    for variant in TRUSTED_FIRST:
        network = MSTCNConfig(in_channels=len(CHANNELS[variant]))
        localisers[variant] = save_checkpoint(
            root / variant,
            MSTCN(network),
            {
                "kind": "level-localiser",
                "variant": variant,
                "network": network.to_dict(),
                "signals": settings.to_dict(),
            },
        )
    write_bundle(root, localisers=localisers, settings=settings, frame_cnn=cnn)
    return root


def report_targets(results: dict[str, Any], out: Path | None) -> None:
    """Print each target `results["missed"]` lists as ``TARGET MISSED: ...`` and write `results` as JSON to
    `out` (when given)."""
    for line in results["missed"]:
        print(f"TARGET MISSED: {line}")
    if out:
        out.write_text(json.dumps(results, indent=2) + "\n")
