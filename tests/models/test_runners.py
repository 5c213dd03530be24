"""Where the frame CNN runs: the device is resolved without importing torch where no GPU can be."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from spinefuse.errors import ConfigError
from spinefuse.models.runners import resolve_device


def test_device_resolution() -> None:
    assert resolve_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ConfigError, match="unknown device"):
        resolve_device("tpu")


def test_auto_device_asks_torch_only_where_a_driver_is(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import ctypes.util

    from spinefuse.models import runners

    asked: list[bool] = []
    monkeypatch.setattr(torch.cuda, "is_available", lambda: asked.append(True) or True)
    monkeypatch.setattr(runners, "NVIDIA_DRIVER", tmp_path / "absent")
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: None)
    runners._libcuda_found.cache_clear()  # looked up once per process: forget this process's answer
    monkeypatch.setattr(runners, "_libcuda_found", runners._libcuda_found.__wrapped__)
    assert not runners.cuda_may_be_present()
    assert resolve_device("auto") == "cpu" and asked == []  # no driver: torch not asked
    assert resolve_device("cpu") == "cpu" and asked == []
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: "libcuda.so.1" if name == "cuda" else None)
    assert resolve_device("auto") == "cuda" and asked == [True]  # libcuda found: torch decides
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: None)
    (tmp_path / "version").write_text("NVRM version: 550\n")
    monkeypatch.setattr(runners, "NVIDIA_DRIVER", tmp_path / "version")
    assert resolve_device("auto") == "cuda" and asked == [True, True]  # a loaded driver: torch decides
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError, match="torch sees no CUDA GPU"):
        resolve_device("cuda:0")  # an explicit CUDA device is always checked through torch
