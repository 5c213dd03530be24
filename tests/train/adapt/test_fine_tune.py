"""The fine-tuning recipe follows the source bundle's frame CNN: architecture, input size, preprocessing and
the augmentation it was trained with (as recorded in its sidecar)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from spinefuse.fusion.bundle import load_bundle
from spinefuse.models import SHIPPED_BUNDLE
from spinefuse.train.adapt.config import AdaptConfig
from spinefuse.train.adapt.fine_tune import fine_tune_config
from spinefuse.train.augment import FrameAugmentation


def test_the_shipped_bundle_is_fine_tuned_as_it_was_trained() -> None:
    config = fine_tune_config(load_bundle(SHIPPED_BUNDLE), AdaptConfig(epochs=3, threads=1))
    assert (config.architecture, config.input_size, config.epochs) == ("small_resnet", (48, 48), 3)
    assert config.augment == FrameAugmentation() and config.standardise is False


def test_recorded_ranges_and_no_augmentation_are_kept(tmp_path: Path) -> None:
    root = tmp_path / "bundle"
    shutil.copytree(SHIPPED_BUNDLE, root)
    sidecar = root / "frame_cnn.json"
    doc = json.loads(sidecar.read_text())
    custom = FrameAugmentation(zoom=(0.9, 1.2), noise_std=0.01)
    doc["training"]["config"]["augment"] = custom.to_dict()
    doc["preprocessing"]["standardise"] = True
    sidecar.write_text(json.dumps(doc))
    config = fine_tune_config(load_bundle(root), AdaptConfig())
    assert config.augment == custom and config.standardise is True
    doc["training"]["config"]["augment"] = None
    sidecar.write_text(json.dumps(doc))
    assert fine_tune_config(load_bundle(root), AdaptConfig()).augment is None
