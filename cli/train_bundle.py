"""`spinefuse train bundle`: labelled recordings of a cohort manifest → a model bundle for `analyze`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import console, dataset_key, stage_bar, user_errors


def train_bundle_cmd(
    manifest: Annotated[Path, typer.Argument(help="Cohort manifest (data_schema) of labelled sessions.")],
    out: Annotated[
        Path, typer.Option("--out", help="Bundle folder to write (refused if it holds anything else).")
    ],
    folds: Annotated[int, typer.Option(help="Subject-level folds of the frame CNN's cross-validation.")] = 3,
    epochs: Annotated[int, typer.Option(help="Epochs of the frame CNN.")] = 6,
    fusion_epochs: Annotated[int, typer.Option(help="Epochs of each level localiser (paper: 110).")] = 40,
    input_size: Annotated[
        int | None,
        typer.Option(help="Square CNN input size in pixels (paper: 224; default: --init's, else 64)."),
    ] = None,
    arch: Annotated[
        str | None,
        typer.Option(
            "--arch",
            help="Frame CNN: resnet18, densenet121, vgg11_bn, small_resnet (default: --init's, or resnet18).",
        ),
    ] = None,
    dataset: Annotated[str | None, typer.Option(help="Only this manifest dataset (default: all).")] = None,
    seed: Annotated[int, typer.Option(help="Random seed (splits, initialisation, shuffles).")] = 0,
    augment: Annotated[
        bool,
        typer.Option(
            "--augment/--no-augment",
            help="Redraw each training frame's gain, contrast, zoom, shift and mirror (train.augment).",
        ),
    ] = True,
    init: Annotated[
        Path | None,
        typer.Option(
            "--init",
            help="Start every network from this bundle's weights (frame CNN, localisers) instead of random.",
        ),
    ] = None,
) -> None:
    """Train the frame CNN (with subject-level CV) and the three localisers; resumable when interrupted."""
    from dataclasses import replace

    from spinefuse.fusion.bundle import read_trained_on
    from spinefuse.train.augment import FrameAugmentation
    from spinefuse.train.bundle import BundleTrainConfig, train_bundle
    from spinefuse.train.cnn import CNNTrainConfig

    with user_errors():
        standardise = False
        if init is not None:
            init_arch, init_size, standardise = _init_frame_cnn(init)
            arch = arch or init_arch
            input_size = input_size or init_size
        arch = arch or "resnet18"
        input_size = input_size or 64
        base = BundleTrainConfig()
        config = replace(
            base,
            cnn=CNNTrainConfig.preset(
                "quick",
                architecture=arch,
                mode="random",
                epochs=epochs,
                input_size=(input_size, input_size),
                max_frames_per_class=base.cnn.max_frames_per_class,
                seed=seed,
                augment=FrameAugmentation() if augment else None,
                standardise=standardise,
            ),
            folds=folds,
            fusion_epochs=fusion_epochs,
            seed=seed,
            dataset=None if dataset is None else dataset_key(dataset),
            init=None if init is None else str(init),
        )
        with stage_bar("reading the manifest") as progress:
            path = train_bundle(manifest, out, config, progress=progress)
        trained = read_trained_on(path)
    cv = trained["frame_cnn_cv"]
    if cv.get("folds"):
        k = len(cv["folds"])
        console.print(f"frame CNN {k}-fold CV accuracy: {cv['mean_accuracy']:.3f} ± {cv['std_accuracy']:.3f}")
    if "init" in trained:
        console.print(f"started from the weights of {trained['init']['bundle']}", markup=False)
    held = trained["held_out"]
    console.print(f"held-out frame CNN accuracy: {held['frame_cnn_accuracy']:.3f}")
    for variant, r in held["localisers"].items():
        console.print(f"held-out {variant}: {r['correct_levels']}/{r['levels']} levels correctly classified")
    console.print(f"bundle: {path}", markup=False)


def _init_frame_cnn(init: Path) -> tuple[str, int, bool]:
    """Architecture, (square) input size [px] and whether frames are standardised, of the frame CNN of
    the bundle `init`."""
    from spinefuse.errors import ConfigError
    from spinefuse.fusion.bundle import read_bundle_document
    from spinefuse.models.checkpoint import read_sidecar
    from spinefuse.models.frames import Preprocessing

    doc = read_bundle_document(init)
    if doc.frame_cnn is None:
        raise ConfigError(f"{init}: --init needs a bundle with a frame CNN")
    side = read_sidecar(init / doc.frame_cnn)
    height, width = (int(v) for v in side["preprocessing"]["input_size"])
    if height != width:
        raise ConfigError(
            f"{init}: its frame CNN reads {height}×{width} px frames; train bundle trains square ones"
        )
    return str(side["architecture"]), height, Preprocessing.from_dict(side["preprocessing"]).standardise
