"""`spinefuse train cnn`: the paper's frame-CNN study on a cohort manifest."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from spinefuse.checks import check_at_least, check_option, check_options
from spinefuse.models.frames import TRAINING_MODES
from spinefuse.notice import simulated_notice
from spinefuse.studies.cnn import run_cnn_study, study_folds, table_ii_markdown, table_iii_markdown
from spinefuse.train.cnn import CNNTrainConfig

from .common import console, count_task, dataset_key, progress_bar, stage_bar, stage_task, user_errors

app = typer.Typer(help="Train the models on labelled sessions.", no_args_is_help=True)


@app.command("cnn")
def cnn_cmd(
    manifest: Annotated[
        Path, typer.Argument(help="Cohort manifest (data_schema/cohort_manifest.schema.json).")
    ],
    out: Annotated[Path, typer.Option("--out", help="Output folder: checkpoints, tables, study.json.")],
    arch: Annotated[
        list[str] | None,
        typer.Option("--arch", help="Architecture(s): resnet18, densenet121, vgg11_bn (default: all three)."),
    ] = None,
    mode: Annotated[
        list[str] | None,
        typer.Option("--mode", help="Training mode(s): finetune, last-layer, random (default: all three)."),
    ] = None,
    folds: Annotated[
        int | None,
        typer.Option(help="Cross-validation folds over the train+val subjects (default: 5; 2 with --quick)."),
    ] = None,
    epochs: Annotated[int | None, typer.Option(help="Epochs per run (paper: 30).")] = None,
    input_size: Annotated[int | None, typer.Option(help="Square input size [px] (paper: 224).")] = None,
    dataset: Annotated[str, typer.Option(help="Manifest dataset to train on (paper: 1).")] = "1",
    imagenet_weights: Annotated[
        str | None,
        typer.Option(
            help="ImageNet weights for finetune/last-layer: a local state-dict file, or 'download'."
        ),
    ] = None,
    quick: Annotated[
        bool,
        typer.Option(
            "--quick", help="Minutes on a CPU: 3 epochs, 64 px, ≤150 frames per class, 2 folds unless given."
        ),
    ] = False,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    threads: Annotated[int | None, typer.Option(help="Torch CPU threads.")] = None,
    augment: Annotated[
        bool,
        typer.Option(
            "--augment",
            help="Redraw each training frame's gain, contrast, zoom, shift and mirror (not the paper's).",
        ),
    ] = False,
) -> None:
    """Cross-validate the frame CNNs (Table II) and test the best on held-out subjects (Table III)."""
    with user_errors():
        modes = check_options("training mode", mode or TRAINING_MODES, TRAINING_MODES)
        base = CNNTrainConfig.preset("quick" if quick else "paper")
        from spinefuse.train.augment import FrameAugmentation

        overrides: dict[str, object] = {
            "seed": seed,
            "threads": threads,
            "imagenet": imagenet_weights,
            "augment": FrameAugmentation() if augment else None,
        }
        if epochs is not None:
            overrides["epochs"] = epochs
        if input_size is not None:
            overrides["input_size"] = (input_size, input_size)
        from dataclasses import replace

        base = replace(base, **overrides)  # type: ignore[arg-type]
        folds_used = study_folds(folds, quick=quick)
        with progress_bar() as bar:
            loading = count_task(bar, "reading labelled frames")
            result = run_cnn_study(
                manifest,
                out,
                architectures=arch or ["resnet18", "densenet121", "vgg11_bn"],
                modes=modes,
                folds=folds_used,
                base=base,
                dataset=dataset_key(dataset),
                progress=stage_task(bar, "training", visible=False),
                load_progress=loading,
            )
    assert result.best is not None and result.test is not None
    if result.simulated:
        console.print(f"Data: {simulated_notice()}.")
    console.print(table_ii_markdown(result, folds_used), markup=False)
    console.print(table_iii_markdown(result.test, result.best), markup=False)
    console.print(f"checkpoint: {result.checkpoint}; tables in {out / 'tables.md'}")


@app.command("fusion")
def fusion_cmd(
    manifest: Annotated[Path, typer.Argument(help="Cohort manifest with train/val/test subject splits.")],
    cnn: Annotated[
        Path, typer.Option("--cnn", help="Frame-CNN checkpoint (.safetensors) scoring the frames.")
    ],
    out: Annotated[Path, typer.Option("--out", help="Output folder: checkpoints, fusion.md, fusion.json.")],
    variant: Annotated[
        list[str] | None, typer.Option("--variant", help="fusion, force, us (default: all).")
    ] = None,
    seeds: Annotated[int, typer.Option(help="Seeds per variant (mean ± spread reported).")] = 3,
    epochs: Annotated[int, typer.Option(help="Epochs per run (paper: 110).")] = 110,
    dataset: Annotated[str, typer.Option(help="Manifest dataset (paper: 2).")] = "2",
    signals: Annotated[
        str, typer.Option(help="Filter preset of both signals: authors-code, paper, paper-causal, spatial.")
    ] = "authors-code",
    test_sessions: Annotated[
        str, typer.Option(help="Test sessions: 'optimal' (10/15 N by BMI, 20 mm/s, as the paper) or 'all'.")
    ] = "optimal",
) -> None:
    """Train force-only, US-only and fusion MS-TCNs alike and score held-out subjects (Table IV)."""
    from spinefuse.levels.scheme import TRUSTED_FIRST
    from spinefuse.signals.settings import SignalSettings
    from spinefuse.studies.fusion import TEST_SESSIONS, load_sequences, run_fusion_study, table_iv_markdown
    from spinefuse.train.fusion import FusionTrainConfig

    with user_errors():
        chosen = check_options("variant", variant or TRUSTED_FIRST, TRUSTED_FIRST)
        check_at_least("--seeds", seeds, 1)
        check_at_least("--epochs", epochs, 1)
        chosen_tests = check_option("test sessions", test_sessions, TEST_SESSIONS)
        settings = SignalSettings.preset(signals)
        with progress_bar() as bar:
            data = load_sequences(
                manifest,
                cnn,
                dataset_key(dataset),
                progress=count_task(bar, "signals of the sessions"),
                settings=settings,
                test_sessions=chosen_tests,
            )
            study = run_fusion_study(
                data.sequences,
                out,
                variants=chosen,
                seeds=tuple(range(seeds)),
                base=FusionTrainConfig(epochs=epochs),
                simulated=data.simulated,
                settings=settings,
                conditions=data.conditions,
                progress=stage_task(bar, "training"),
            )
    if data.simulated:
        console.print(f"Data: {simulated_notice()}.")
    console.print(table_iv_markdown(study, 0), markup=False)
    console.print(f"all seeds: {out / 'fusion.md'}")


@app.command("default")
def default_cmd(
    out: Annotated[
        Path | None,
        typer.Option(
            "--out", help="Bundle folder (default: $SPINEFUSE_MODELS or ~/.cache/spinefuse/models)."
        ),
    ] = None,
    subjects: Annotated[
        int, typer.Option(help="Simulated subjects per training family (train/val/test split by subject).")
    ] = 3,
    epochs: Annotated[int, typer.Option(help="Epochs of each level localiser.")] = 40,
    seed: Annotated[int, typer.Option(help="Random seed: the same seed gives the same cohort.")] = 0,
) -> None:
    """Train the default model bundle on small SIMULATED cohorts of several randomisation families (the
    recipe of the bundle shipped with spinefuse; minutes on a CPU). Refuses an --out that is not a bundle."""
    from dataclasses import replace

    from spinefuse.fusion.bundle import read_trained_on
    from spinefuse.train.default import DefaultModelsConfig, train_default_models

    with user_errors():
        check_at_least("--epochs", epochs, 1)
        config = replace(DefaultModelsConfig(), subjects=subjects, fusion_epochs=epochs, seed=seed)
        with stage_bar("simulating") as progress:
            path = train_default_models(out, config, progress=progress)
        trained_on = read_trained_on(path)
    held_out = trained_on["held_out"]
    console.print(f"Trained on {simulated_notice()}.")
    console.print(f"families trained on: {', '.join(trained_on['families'])}")
    console.print(f"held-out frame CNN accuracy: {held_out['frame_cnn_accuracy']:.3f}")
    for variant, r in held_out["localisers"].items():
        console.print(
            f"held-out {variant}: {r['correct_levels']}/{r['levels']} levels correctly classified "
            f"({r.get('abstained_levels', 0)} abstained, {r.get('wrong_levels', 0)} wrong, "
            f"{r.get('missed_levels', 0)} missed)"
        )
    for family, doc in trained_on["held_out_by_family"].items():
        if "test" in doc:
            counts = ", ".join(
                f"{v} {r['correct_levels']}/{r['levels']}" for v, r in doc["test"]["localisers"].items()
            )
            console.print(f"family {family} (never trained on): {counts}", markup=False)
    console.print(f"bundle: {path}", markup=False)


@app.command("facet")
def facet_cmd(
    manifest: Annotated[
        Path, typer.Argument(help="Cohort manifest with Dataset 3 sweeps and d3-train/val/test splits.")
    ],
    out: Annotated[
        Path, typer.Option("--out", help="Output folder: facet.safetensors, facets.md, facets.json.")
    ],
    quick: Annotated[
        bool, typer.Option("--quick", help="Minutes on a CPU: 3 epochs, 64 px, ≤150 frames per class.")
    ] = False,
    epochs: Annotated[int | None, typer.Option(help="Epochs (paper's CNN recipe: 30).")] = None,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    dataset: Annotated[str, typer.Option(help="Manifest dataset of the sweeps (paper: 3).")] = "3",
    imagenet_weights: Annotated[
        str | None,
        typer.Option(
            help="Start from ImageNet weights (a local state-dict file, or 'download'); default: random."
        ),
    ] = None,
    threads: Annotated[int | None, typer.Option(help="Torch CPU threads.")] = None,
) -> None:
    """Train the facet / non-facet ResNet18; score facet planes on the test subjects (paper: 37/40 < 5 mm)."""
    from spinefuse.facet.train import facet_train_config, train_facet

    with user_errors():
        if epochs is not None:
            check_at_least("--epochs", epochs, 1)
        overrides: dict[str, object] = {"seed": seed, "threads": threads}
        if epochs is not None:
            overrides["epochs"] = epochs
        if imagenet_weights is not None:
            overrides |= {"mode": "finetune", "imagenet": imagenet_weights}
        config = facet_train_config(quick, **overrides)
        with stage_bar("reading frames") as progress:
            result = train_facet(manifest, out, config, dataset_key(dataset), progress=progress)
    if result.simulated:
        console.print(f"Data: {simulated_notice()}.")
    console.print(result.table.markdown(), markup=False, soft_wrap=True)
    console.print(
        f"test facet-frame accuracy {result.test_frames['accuracy']:.3f}; mean plane error "
        f"{result.mean_error_mm:.2f} mm (chance {result.chance_mean_error_mm:.2f} mm)"
    )
    console.print(
        f"checkpoint: {result.checkpoint}; table in {out / 'facets.md'}", markup=False, soft_wrap=True
    )


@app.command("quantize")
def quantize_cmd(
    bundle: Annotated[
        Path, typer.Argument(help="Model bundle folder (bundle.json) whose frame CNN to quantise.")
    ],
    calibration: Annotated[
        list[Path],
        typer.Option(
            "--calibration",
            help="Recording(s) to take the calibration frames from (any format `inspect` reads; unlabelled "
            "is fine). Repeat for more.",
        ),
    ],
    frames: Annotated[
        int, typer.Option("--frames", help="Calibration frames in all, spread evenly over the recordings.")
    ] = 128,
    test: Annotated[
        list[Path] | None,
        typer.Option(
            "--test",
            help="Labelled recording(s) on which to measure the cost: frame accuracy, |Δp| and levels, "
            "fp32 vs int8. Repeat for more.",
        ),
    ] = None,
    backend: Annotated[
        str, typer.Option("--backend", help="Runtime of the fp32-vs-int8 test: auto, openvino, onnxruntime.")
    ] = "auto",
) -> None:
    """Quantise a bundle's frame CNN to int8 (post-training, calibrated on frames of the recordings) into
    the bundle (frame_cnn.int8.onnx); `analyze --precision int8` then runs it."""
    from spinefuse.train.quantize import QuantizeConfig, quantize_bundle

    with user_errors():
        check_at_least("--frames", frames, 1)
        config = QuantizeConfig(frames=frames, backend=backend)
        with stage_bar("quantising") as progress:
            result = quantize_bundle(bundle, calibration, config, test=test or (), progress=progress)
    record = result.record
    console.print(
        f"int8 model: {result.path} ({record['calibration_frames']} calibration frames from "
        f"{len(record['calibration_recordings'])} recording(s)); sidecar {result.sidecar}",
        markup=False,
        soft_wrap=True,
    )
    cost = result.cost
    if cost is None:
        console.print("cost not measured (give labelled --test recordings to measure it)")
        return
    if cost.simulated:
        console.print(f"Test data: {simulated_notice()}.")
    console.print(
        f"frame accuracy on {cost.frames} labelled scored frames ({cost.backend}): fp32 "
        f"{cost.accuracy_fp32:.4f}, int8 {cost.accuracy_int8:.4f}; |Δp| max {cost.max_abs_dp:.4f}, "
        f"mean {cost.mean_abs_dp:.4f}",
        markup=False,
    )
    for name, m in cost.methods.items():
        console.print(
            f"{name}: fp32 {m.correct_fp32}/{m.levels}, int8 {m.correct_int8}/{m.levels} levels correct "
            f"(same outcomes: {'yes' if m.same_outcomes else 'no'}; largest centre shift "
            f"{m.max_shift_mm:.1f} mm)",
            markup=False,
        )
    console.print(
        f"frame scoring: fp32 {cost.fp32_scoring_s:.2f} s, int8 {cost.int8_scoring_s:.2f} s", markup=False
    )


@app.command("adapt")
def adapt_cmd(
    bundle: Annotated[Path, typer.Argument(help="Model bundle folder (bundle.json) to adapt.")],
    recordings: Annotated[
        list[Path],
        typer.Argument(help="Unlabelled recordings of the lab's set-up (any format `analyze` reads)."),
    ],
    out: Annotated[
        Path, typer.Option("--out", help="Bundle folder to write (refused if it holds anything else).")
    ],
    epochs: Annotated[int, typer.Option(help="Fine-tuning epochs of the frame CNN.")] = 4,
    lr: Annotated[float, typer.Option(help="Learning rate of the frame CNN's fine-tuning.")] = 2e-4,
    localiser_epochs: Annotated[
        int, typer.Option(help="Fine-tuning epochs of the US-only localiser (0: keep the bundle's).")
    ] = 20,
    min_levels: Annotated[
        int, typer.Option(help="Levels the force localiser must find, none abstained, to label a recording.")
    ] = 2,
    val_fraction: Annotated[
        float, typer.Option(help="Share of the subjects that validate (at least one).")
    ] = 0.34,
    seed: Annotated[int, typer.Option(help="Random seed (split, shuffles).")] = 0,
    threads: Annotated[int | None, typer.Option(help="Torch CPU threads.")] = None,
) -> None:
    """Adapt a bundle to a lab's unlabelled scans: where the force localiser is confident its levels label
    the frames; the frame CNN (and the US-only localiser) are fine-tuned on them and kept only when
    validation on held-out subjects prefers them. Refused when the force is not informative."""
    from spinefuse.train.adapt.config import AdaptConfig
    from spinefuse.train.adapt.run import adapt_bundle

    with user_errors():
        config = AdaptConfig(
            epochs=epochs,
            lr=lr,
            localiser_epochs=localiser_epochs,
            min_levels=min_levels,
            val_fraction=val_fraction,
            seed=seed,
            threads=threads,
        )
        with stage_bar("analysing the recordings") as progress:
            path = adapt_bundle(bundle, recordings, out, config, progress=progress)
        from spinefuse.fusion.bundle import read_trained_on

        trained = read_trained_on(path)
    recs = trained["recordings"]
    if recs and all(r["simulated"] for r in recs):
        console.print(f"Data: {simulated_notice()}.")
    used = [r for r in recs if r["role"] != "left out"]
    console.print(
        f"force pseudo-labels on {len(used)} of {len(recs)} recording(s) (split by {trained['split_by']}: "
        f"{len(trained['subjects']['adapt'])} subject(s) adapt, {len(trained['subjects']['validate'])} "
        "validate)",
        markup=False,
    )
    for r in recs:
        if r["role"] == "left out":
            console.print(f"left out {r['path']}: {r['reason']}", markup=False, soft_wrap=True)
    console.print(trained["validation"]["why"], markup=False, soft_wrap=True)
    console.print("agreement with the force pseudo-labels, not accuracy: test on labelled recordings")
    console.print(f"bundle: {path}", markup=False)
