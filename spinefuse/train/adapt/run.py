"""`adapt_bundle`: a bundle adapted to a lab's unlabelled scans (`train.adapt`), stage by stage in
`.<out>.building/` (a rerun with the same source bundle, recordings and recipe skips the finished stages),
swapped into `out` only when complete."""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from ...errors import ConfigError
from ...fsutil import swap_folder
from ...fusion.bundle import BUNDLE_FILE, ModelBundle, check_bundle_target, load_bundle, models_sha256
from ...fusion.localiser import load_localiser
from ...log import logger
from ...models.loading import load_frame_model
from ...progress import StageProgress
from ..bundle import ResumableStages
from .choice import CHOICE_RULE, Candidate, choose, validation_figures
from .config import AdaptConfig
from .fine_tune import fine_tune_cnn, fine_tune_config, fine_tune_us
from .pseudo_labels import PseudoLabelled, pseudo_label_all, refusal_reason, split_recordings
from .write import write_adapted


def adapt_bundle(
    bundle_dir: str | Path,
    recordings: Sequence[str | Path],
    out_dir: str | Path,
    config: AdaptConfig | None = None,
    *,
    progress: StageProgress | None = None,
) -> Path:
    """Adapt the bundle in `bundle_dir` to the unlabelled `recordings` (`train.adapt`) into `out_dir`;
    returns the new bundle.json's path.

    Raises `ConfigError` when the force is not informative on enough recordings (the reason per
    recording), when the source bundle has no frame CNN or no force-only localiser, or when `out_dir`
    exists and is not a bundle."""
    config = config or AdaptConfig()
    source_dir = Path(bundle_dir)
    out = Path(out_dir)
    paths = [Path(p) for p in recordings]
    check_bundle_target(out)
    if not paths:
        raise ConfigError("train adapt needs at least two recordings (one to adapt on, one to validate)")
    missing = [str(p) for p in paths if not p.exists()]
    if missing:
        raise ConfigError(f"recording(s) not found: {', '.join(missing)}")
    source = load_bundle(source_dir)
    doc = source.info
    if source.frame_model is None or doc.frame_cnn is None:
        raise ConfigError(f"{source_dir / BUNDLE_FILE}: the bundle has no frame CNN to adapt")
    if "force" not in source.localisers:
        raise ConfigError(
            f"{source_dir / BUNDLE_FILE}: the bundle has no force-only localiser, whose levels would label "
            "the frames"
        )

    def report(stage: str, done: int, total: int) -> None:
        if progress:
            progress(stage, done, total)

    work = out.with_name(f".{out.name}.building")
    work.mkdir(parents=True, exist_ok=True)
    stages = ResumableStages(work, _recipe_key(source, paths, config))

    done_pseudo = stages.get("pseudo_labels")
    if done_pseudo is None:
        done_pseudo = [r.to_dict() for r in pseudo_label_all(paths, source, config, report)]
        stages.finish("pseudo_labels", done_pseudo)
    recs = [PseudoLabelled.from_dict(d) for d in done_pseudo]
    usable = [r for r in recs if r.usable]
    if len(usable) < 2:  # two subjects, or two recordings of one: one to adapt on, one to validate
        shutil.rmtree(work, ignore_errors=True)
        raise ConfigError(refusal_reason(recs, config))
    adapt, val, split_by = split_recordings(usable, config)
    for r in recs:
        if not r.usable:
            logger.info("train adapt: %s left out: %s", r.path, r.reason)

    cnn = fine_tune_config(source, config)
    source_cnn = source.root / doc.frame_cnn
    cnn_path = work / "frame_cnn.safetensors"
    cnn_doc = stages.get("frame_cnn")
    retrained = False  # a stage run again makes every later stage's record stale
    if cnn_doc is None or not cnn_path.is_file():
        retrained = True
        cnn_doc = fine_tune_cnn(source_cnn, adapt, val, cnn, config, work / "cnn", cnn_path, report)
        stages.finish("frame_cnn", cnn_doc)
        shutil.rmtree(work / "cnn", ignore_errors=True)
    adapted_cnn = replace(source, frame_model=load_frame_model(cnn_path), source="adaptation candidate")
    candidates = [Candidate("source", source), Candidate("frame CNN", adapted_cnn)]

    us_path = work / "us_localiser.safetensors"
    us_doc = None if retrained else stages.get("us_localiser")
    if config.localiser_epochs > 0 and "us" in source.localisers:
        if us_doc is None or (us_doc.get("trained") and not us_path.is_file()):
            retrained = True
            us_doc = fine_tune_us(source, adapted_cnn, adapt, val, config, us_path, report)
            stages.finish("us_localiser", us_doc)
        if us_doc.get("trained"):
            both = replace(
                adapted_cnn, localisers=dict(adapted_cnn.localisers) | {"us": load_localiser(us_path)}
            )
            candidates.append(Candidate("frame CNN + US localiser", both))
    else:
        us_doc = {
            "trained": False,
            "why": "localiser_epochs is 0"
            if config.localiser_epochs <= 0
            else "the source bundle has no US-only localiser",
        }

    validation = None if retrained else stages.get("validation")
    if validation is None:
        agreement = {"source": cnn_doc["source_val_agreement"], "frame CNN": cnn_doc["val_agreement"]}
        frames = sum(int(n) for n in cnn_doc["val_frames"].values())
        figures = validation_figures(candidates, val, agreement, frames, report)
        chosen, why = choose(figures)
        validation = {"rule": CHOICE_RULE, "candidates": figures, "chosen": chosen, "why": why}
        stages.finish("validation", validation)
    chosen = str(validation["chosen"])

    bundle_json = write_adapted(
        source,
        work,
        chosen,
        cnn_path,
        us_path,
        recs,
        adapt,
        val,
        split_by,
        config,
        cnn_doc,
        us_doc,
        validation,
    )
    check_bundle_target(out)
    swap_folder(bundle_json.parent, out)
    shutil.rmtree(work, ignore_errors=True)
    return out / BUNDLE_FILE


def _recipe_key(source: ModelBundle, recordings: Sequence[Path], config: AdaptConfig) -> str:
    doc = {
        "config": config.to_dict(),
        "source": models_sha256(source.describe()),
        "recordings": [[str(p.resolve()), p.stat().st_size if p.is_file() else None] for p in recordings],
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]
