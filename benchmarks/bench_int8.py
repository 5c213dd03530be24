"""int8 from the command line: the accuracy cost of `spinefuse train quantize`'s int8 model.

    python benchmarks/bench_int8.py [--workdir DIR] [--out r.json] [--train-per-class 150] [--epochs 3]

Everything runs on SIMULATED sessions (`spinefuse simulate session`, run as commands and printed):

1. the shipped bundle (48-px compact CNN): calibrated on one 128×96 session of each of its training
   families (paper, invivo, phantom, lowcontrast; seeds 7101–7104), tested on two held-out subjects of
   each of those families and of `grabber` (never trained on; seeds 7201–7210):
   `spinefuse train quantize B --calibration … --test …`;
2. a ResNet18 at the paper's 224 px, trained briefly here (random init; `--train-per-class` frames a class
   of one 320×240 session of each training family, seeds 7301–7304, validation on seed 7305,
   `--epochs` epochs), put in a copy of the shipped bundle in place of its CNN, calibrated on its
   training sessions and tested on one held-out subject of each of five families (seeds 7401–7405);
Its speed is measured by `bench_analyze.py` (`--precisions fp32,int8`), which quantises its 224-px
bundle the same way.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

TRAIN_FAMILIES = ("paper", "invivo", "phantom", "lowcontrast")
TEST_FAMILIES = (*TRAIN_FAMILIES, "grabber")
SPINEFUSE = str(Path(sys.executable).parent / "spinefuse")


def command(args: list[str], log: list[str]) -> str:
    """Run `spinefuse ARGS`; record and return its output."""
    line = "spinefuse " + shlex.join(args)
    log.append(line)
    print(f"$ {line}", flush=True)
    done = subprocess.run([SPINEFUSE, *args], capture_output=True, text=True, env=os.environ)
    if done.returncode:
        raise SystemExit(f"{line} failed:\n{done.stdout}\n{done.stderr}")
    return done.stdout


def session(root: Path, family: str, seed: int, size: str, log: list[str]) -> Path:
    """A simulated session of `family` (cached in `root`)."""
    path = root / f"{family}-{seed}-{size}.mcap"
    if not path.is_file():
        args = ["simulate", "session", "--out", str(path), "--family", family, "--seed", str(seed)]
        command([*args, "--frame-size", size, "--subject-id", f"{family}-{seed}"], log)
    return path


def quantize(bundle: Path, calibration: list[Path], test: list[Path], log: list[str]) -> dict[str, Any]:
    """`spinefuse train quantize` of `bundle`; its printed summary, sidecar and wall time."""
    args = ["train", "quantize", str(bundle)]
    for path in calibration:
        args += ["--calibration", str(path)]
    for path in test:
        args += ["--test", str(path)]
    start = time.perf_counter()
    printed = command(args, log)
    wall = time.perf_counter() - start
    print(printed, flush=True)
    side = json.loads((bundle / "frame_cnn.int8.json").read_text())
    return {"wall_s": wall, "printed": printed, "sidecar": side}


def train_resnet(root: Path, sessions: list[Path], val: Path, per_class: int, epochs: int) -> dict[str, Any]:
    """A ResNet18 at 224 px trained from random weights on `sessions` (library trainer); its checkpoint."""
    from spinefuse.io.manifest import ManifestSession
    from spinefuse.train.cnn import CNNTrainConfig, train_model
    from spinefuse.train.data import balanced, load_frames

    def entries(paths: list[Path]) -> list[ManifestSession]:
        return [ManifestSession(p.stem, p.stem, p, None) for p in paths]

    config = CNNTrainConfig(
        architecture="resnet18",
        mode="random",
        epochs=epochs,
        lr=5e-4,
        lr_step_epochs=max(1, epochs - 1),
        batch_size=16,
        input_size=(224, 224),
        max_frames_per_class=per_class,
        seed=0,
    )
    start = time.perf_counter()
    train = balanced(load_frames(entries(sessions), (224, 224)), 0, per_class)
    valid = balanced(load_frames(entries([val]), (224, 224)), 0, per_class // 2)
    load_s = time.perf_counter() - start
    start = time.perf_counter()
    result = train_model(train, valid, config, root / "resnet18-224")
    train_s = time.perf_counter() - start
    assert result.checkpoint is not None
    return {
        "checkpoint": str(result.checkpoint),
        "train_frames": train.counts(),
        "val_frames": valid.counts(),
        "val_accuracy": result.val_accuracy,
        "best_epoch": result.best_epoch,
        "epochs": epochs,
        "history": result.history,
        "load_s": load_s,
        "train_s": train_s,
        "config": config.to_dict(),
    }


def resnet_bundle(target: Path, checkpoint: Path) -> Path:
    """A copy of the shipped bundle with `checkpoint` as its frame CNN (its localisers unchanged)."""
    from spinefuse.fusion.bundle import SHIPPED_BUNDLE

    shutil.rmtree(target, ignore_errors=True)
    shutil.copytree(SHIPPED_BUNDLE, target)
    shutil.copyfile(checkpoint, target / "frame_cnn.safetensors")
    shutil.copyfile(checkpoint.with_suffix(".json"), target / "frame_cnn.json")
    return target


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir()) / "spinefuse-bench-int8")
    parser.add_argument("--out", type=Path)
    parser.add_argument("--train-per-class", type=int, default=150)
    parser.add_argument("--epochs", type=int, default=3)
    args = parser.parse_args()
    root: Path = args.workdir
    root.mkdir(parents=True, exist_ok=True)
    os.environ["SPINEFUSE_EXPORT_CACHE"] = str(root / "export")
    log: list[str] = []
    results: dict[str, Any] = {
        "data": "SIMULATED",
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "load_before": os.getloadavg()},
        "commands": log,
    }
    sims = root / "sessions"
    sims.mkdir(exist_ok=True)
    # 1. the shipped bundle
    from spinefuse.fusion.bundle import SHIPPED_BUNDLE

    calibration = [session(sims, f, 7101 + i, "128x96", log) for i, f in enumerate(TRAIN_FAMILIES)]
    test = [
        session(sims, f, 7201 + 2 * i + k, "128x96", log) for i, f in enumerate(TEST_FAMILIES) for k in (0, 1)
    ]
    shipped = root / "shipped-bundle"
    shutil.rmtree(shipped, ignore_errors=True)
    shutil.copytree(SHIPPED_BUNDLE, shipped)
    results["shipped"] = quantize(shipped, calibration, test, log)
    # 2. ResNet18 at 224 px
    train_sessions = [session(sims, f, 7301 + i, "320x240", log) for i, f in enumerate(TRAIN_FAMILIES)]
    val = session(sims, "paper", 7305, "320x240", log)
    test224 = [session(sims, f, 7401 + i, "320x240", log) for i, f in enumerate(TEST_FAMILIES)]
    trained = train_resnet(root, train_sessions, val, args.train_per_class, args.epochs)
    print(
        f"ResNet18 224 px: trained {trained['train_s']:.0f} s on {trained['train_frames']}, val accuracy "
        f"{trained['val_accuracy']:.3f}",
        flush=True,
    )
    results["resnet18_224_training"] = trained
    bundle224 = resnet_bundle(root / "resnet18-224-bundle", Path(trained["checkpoint"]))
    results["resnet18_224"] = quantize(bundle224, train_sessions, test224, log)
    results["machine"]["load_after"] = os.getloadavg()
    if args.out:
        args.out.write_text(json.dumps(results, indent=2, default=str) + "\n")


if __name__ == "__main__":
    main()
