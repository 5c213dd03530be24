"""Frame preprocessing in numpy (what the ONNX backends run) against torch's `Preprocessing.batch`."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from spinefuse.models.frames import Preprocessing
from spinefuse.models.resize import resize_bilinear, resize_weights


def _frames(kind: str, height: int, width: int, n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    if kind == "uint8":
        return [rng.integers(0, 256, (height, width), dtype=np.uint8) for _ in range(n)]
    if kind == "uint16":
        return [rng.integers(0, 65536, (height, width), dtype=np.uint16) for _ in range(n)]
    if kind == "float":
        return [rng.random((height, width), dtype=np.float32) for _ in range(n)]
    return [rng.integers(0, 256, (height, width, 3), dtype=np.uint8) for _ in range(n)]  # RGB


def _torch_batch(prep: Preprocessing, images: list[np.ndarray]) -> np.ndarray:
    with torch.inference_mode():
        return np.asarray(prep.batch(images).numpy())


@pytest.mark.parametrize("kind", ["uint8", "uint16", "float", "rgb"])
@pytest.mark.parametrize(
    ("frame_hw", "input_size"),
    [
        ((600, 800), (224, 224)),  # an 800×600 frame grabber at the paper's input size
        ((600, 800), (48, 48)),  # ... at the shipped CNN's
        ((800, 600), (128, 96)),  # portrait frames to a non-square input
        ((600, 800), (96, 128)),
        ((30, 40), (64, 64)),  # upsampling
        ((64, 300), (64, 48)),  # height kept: no antialias, the width downscaled plainly (torch's rule)
        ((50, 50), (100, 20)),  # up in one axis, down in the other
        ((600, 800), (600, 800)),  # the identity
    ],
)
def test_numpy_preprocessing_equals_torch(
    kind: str, frame_hw: tuple[int, int], input_size: tuple[int, int]
) -> None:
    prep = Preprocessing(input_size=input_size)
    images = _frames(kind, *frame_hw, n=3, seed=sum(frame_hw))
    got, expected = prep.batch_array(images), _torch_batch(prep, images)
    assert got.dtype == np.float32 and got.shape == expected.shape == (3, 3, *input_size)
    assert np.std(got) > 0.1  # real images, not constants
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-5)


def test_a_mixed_shape_batch_and_one_channel() -> None:
    images = _frames("uint8", 600, 800, 2, seed=1) + _frames("rgb", 90, 120, 1, seed=2)
    images = [images[0], images[2], images[1], *_frames("uint16", 40, 30, 1, seed=3)]
    for prep in (
        Preprocessing(input_size=(64, 64)),
        Preprocessing(input_size=(48, 40), channels=1),
        Preprocessing(input_size=(40, 48), standardise=True),
    ):
        got, expected = prep.batch_array(images), _torch_batch(prep, images)
        assert got.shape == (4, prep.channels, *prep.input_size)
        # standardised values run to several units; float32 sums of the mean and std differ in the 5th digit
        np.testing.assert_allclose(got, expected, rtol=0, atol=5e-5 if prep.standardise else 1e-5)


def test_weights_by_hand() -> None:
    # 2 → 4 (upsampling): source coordinates −0.25 (clamped to 0), 0.25, 0.75, 1.25 (the last pixel repeated)
    up = [[1.0, 0.0], [0.75, 0.25], [0.25, 0.75], [0.0, 1.0]]
    np.testing.assert_allclose(resize_weights(2, 4, False), up, atol=1e-7)
    np.testing.assert_allclose(resize_weights(2, 4, True), up, atol=1e-7)
    # 4 → 2 with antialias: a triangle of half-width 2 px centred on 1 and 3, normalised
    np.testing.assert_allclose(
        resize_weights(4, 2, True), [[3 / 7, 3 / 7, 1 / 7, 0.0], [0.0, 1 / 7, 3 / 7, 3 / 7]], atol=1e-7
    )
    # ... without: plain bilinear between pixels 0.5 → 0, 1 and 2.5 → 2, 3
    np.testing.assert_allclose(resize_weights(4, 2, False), [[0.5, 0.5, 0, 0], [0, 0, 0.5, 0.5]], atol=1e-7)
    for n_in, n_out in ((800, 224), (600, 48), (30, 64), (7, 3)):
        for antialias in (False, True):
            w = resize_weights(n_in, n_out, antialias)
            np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-6)
            assert w.min() >= 0.0 and not w.flags.writeable


def test_resize_applies_both_axes() -> None:
    rng = np.random.default_rng(0)
    x = rng.random((2, 37, 53), dtype=np.float32)
    out = resize_bilinear(x, (20, 70), antialias=True)
    rows, cols = resize_weights(37, 20, True), resize_weights(53, 70, True)
    np.testing.assert_allclose(out, rows @ x @ cols.T, rtol=0, atol=1e-6)  # the blocks give the full product


def test_standardised_frames_do_not_depend_on_gain_or_dynamic_range() -> None:
    rng = np.random.default_rng(5)
    frame = rng.random((96, 128)).astype(np.float32) * 0.5
    darker = 0.4 * frame + 0.1  # another gain and dynamic range: an affine map of the display level
    prep = Preprocessing(input_size=(48, 48), standardise=True)
    a, b = prep.batch_array([frame, darker])
    np.testing.assert_allclose(a, b, atol=2e-4)
    np.testing.assert_allclose(a.mean(axis=(1, 2)), 0.0, atol=1e-5)
    np.testing.assert_allclose(a.std(axis=(1, 2)), 1.0, atol=1e-4)
    imagenet = Preprocessing(input_size=(48, 48)).batch_array([frame, darker])
    assert np.abs(imagenet[0] - imagenet[1]).max() > 0.5  # what the ImageNet statistics leave in
    blank = prep.batch_array([np.full((20, 20), 0.3, dtype=np.float32)])
    assert np.abs(blank).max() < 1e-3  # a constant frame stays flat, not amplified rounding noise


def test_checkpoints_from_before_standardisation_read_as_not_standardised() -> None:
    """`standardise` is written only when set (`DICT_OMIT_DEFAULT`): a sidecar, and the fingerprint of a
    bundle, made before it existed stay as they were."""
    doc = Preprocessing(input_size=(48, 48)).to_dict()
    assert "standardise" not in doc and doc["input_size"] == [48, 48]
    assert Preprocessing.from_dict(doc) == Preprocessing(input_size=(48, 48))
    standardised = Preprocessing(input_size=(48, 48), standardise=True)
    assert standardised.to_dict() == doc | {"standardise": True}
    assert Preprocessing.from_dict(standardised.to_dict()) == standardised
