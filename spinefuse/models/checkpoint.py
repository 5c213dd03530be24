"""Model checkpoints: weights as safetensors, everything else in a JSON sidecar beside them.

`model.safetensors` + `model.json` (architecture, classes, preprocessing, training data, metrics,
software version). Loading never unpickles anything: safetensors holds tensors only.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from .. import __version__
from ..errors import ConfigError
from ..fsutil import temp_sibling, write_json

SIDECAR_SUFFIX = ".json"


def sidecar_of(weights: Path) -> Path:
    return weights.with_suffix(SIDECAR_SUFFIX)


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file (what reports record as the model hash)."""
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def save_checkpoint(path: str | Path, model: Any, sidecar: dict[str, Any]) -> Path:
    """Write a model's weights to `path` (.safetensors) and its sidecar, atomically; returns that path."""
    return save_tensors(path, model.state_dict(), sidecar)


def save_tensors(path: str | Path, tensors: dict[str, Any], sidecar: dict[str, Any]) -> Path:
    """Write named tensors to `path` (.safetensors) and the sidecar beside it, atomically."""
    from safetensors.torch import save_file

    weights = Path(path).with_suffix(".safetensors")
    weights.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
    tmp = temp_sibling(weights)
    try:
        save_file(state, str(tmp), metadata={"format": "pt", "spinefuse": __version__})
        doc = dict(sidecar) | {"software": {"spinefuse": __version__}, "weights_sha256": file_sha256(tmp)}
        os.replace(tmp, weights)
    finally:
        tmp.unlink(missing_ok=True)
    write_json(sidecar_of(weights), doc, sort_keys=True, default=str)  # names the weights by their hash
    return weights


def read_sidecar(path: str | Path) -> dict[str, Any]:
    weights = Path(path).with_suffix(".safetensors")
    side = sidecar_of(weights)
    try:
        doc: dict[str, Any] = json.loads(side.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{side}: cannot read the checkpoint sidecar ({exc})") from exc
    return doc


def load_state(path: str | Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """Tensors and sidecar of a checkpoint; the weights' hash must match the sidecar's."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    weights = Path(path).with_suffix(".safetensors")
    if not weights.is_file():
        raise ConfigError(f"checkpoint {weights} not found")
    doc = read_sidecar(weights)
    expected = doc.get("weights_sha256")
    if expected and expected != file_sha256(weights):
        raise ConfigError(f"{weights}: weights do not match the hash in {sidecar_of(weights).name}")
    try:
        state = dict(load_file(str(weights)))
    except (SafetensorError, OSError) as exc:
        raise ConfigError(f"{weights}: not a readable safetensors file ({exc})") from exc
    return state, doc
