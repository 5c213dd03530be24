"""Frame augmentation: reproducible draws, each transform doing what it says, ranges checked."""

from __future__ import annotations

import json

import pytest
import torch

from spinefuse.errors import ConfigError
from spinefuse.train.augment import FrameAugmentation, augment_frames

IDENTITY = FrameAugmentation(
    zoom=(1.0, 1.0), shift=0.0, mirror_probability=0.0, gamma=(1.0, 1.0), contrast=(1.0, 1.0),
    gain=(0.0, 0.0), noise_std=0.0,
)  # fmt: skip


def _frames(n: int = 6, seed: int = 0) -> torch.Tensor:
    return torch.rand(n, 1, 24, 32, generator=torch.Generator().manual_seed(seed))


def test_the_same_generator_state_gives_the_same_frames() -> None:
    x = _frames()
    a = augment_frames(x, FrameAugmentation(), torch.Generator().manual_seed(3))
    b = augment_frames(x, FrameAugmentation(), torch.Generator().manual_seed(3))
    c = augment_frames(x, FrameAugmentation(), torch.Generator().manual_seed(4))
    assert a.shape == x.shape and torch.equal(a, b)
    assert (a - c).abs().mean() > 0.02
    assert float(a.min()) >= 0.0 and float(a.max()) <= 1.0


def test_no_range_leaves_the_frames_as_they_are() -> None:
    x = _frames()
    torch.testing.assert_close(augment_frames(x, IDENTITY, torch.Generator()), x, atol=1e-5, rtol=0)


def test_mirror_gain_and_contrast_act_as_named() -> None:
    from dataclasses import replace

    x = _frames() * 0.5 + 0.25
    mirrored = augment_frames(x, replace(IDENTITY, mirror_probability=1.0), torch.Generator())
    torch.testing.assert_close(mirrored, x.flip(-1), atol=1e-5, rtol=0)
    brighter = augment_frames(x, replace(IDENTITY, gain=(0.1, 0.1)), torch.Generator())
    torch.testing.assert_close(brighter, x + 0.1, atol=1e-5, rtol=0)
    flat = augment_frames(x, replace(IDENTITY, contrast=(0.0, 0.0)), torch.Generator())
    torch.testing.assert_close(flat, x.mean(dim=(2, 3), keepdim=True).expand_as(x), atol=1e-5, rtol=0)


def test_zoom_magnifies_about_the_centre() -> None:
    from dataclasses import replace

    x = torch.zeros(1, 1, 40, 40)
    x[..., 15:25, 15:25] = 1.0  # a 10×10 bright square in the middle
    zoomed = augment_frames(x, replace(IDENTITY, zoom=(2.0, 2.0)), torch.Generator())
    bright = zoomed > 0.5
    assert int(bright.sum()) == pytest.approx(400, abs=40)  # 20×20 px
    rows = bright[0, 0].any(dim=1).nonzero().ravel()
    assert int(rows.min()) == pytest.approx(10, abs=1) and int(rows.max()) == pytest.approx(29, abs=1)


def test_backwards_or_impossible_ranges_are_refused() -> None:
    with pytest.raises(ConfigError, match="gamma"):
        FrameAugmentation(gamma=(1.4, 0.7))
    with pytest.raises(ConfigError, match="mirror"):
        FrameAugmentation(mirror_probability=1.5)
    with pytest.raises(ConfigError, match="positive"):
        FrameAugmentation(zoom=(0.0, 1.0))


def test_the_record_in_a_checkpoint_gives_back_the_same_ranges() -> None:
    custom = FrameAugmentation(zoom=(0.9, 1.3), shift=0.05, gain=(-0.2, 0.1), noise_std=0.0)
    doc = json.loads(json.dumps(custom.to_dict()))  # as a sidecar holds it: lists, not tuples
    assert doc["zoom"] == [0.9, 1.3]
    assert FrameAugmentation.from_dict(doc) == custom
    assert FrameAugmentation.from_dict({**doc, "from_a_later_version": 1}) == custom
