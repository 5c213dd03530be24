"""The numpy MS-TCN (what analysis runs) against the torch MS-TCN (what training runs) in eval mode."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from spinefuse.errors import ConfigError
from spinefuse.models.mstcn import MSTCN
from spinefuse.models.mstcn_numpy import MSTCNConfig, NumpyMSTCN


def _pair(config: MSTCNConfig, seed: int) -> tuple[MSTCN, NumpyMSTCN]:
    """A torch MS-TCN with random weights (biases too, larger than their init) and its numpy twin."""
    torch.manual_seed(seed)
    model = MSTCN(config).eval()
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith("bias"):
                p.normal_(0.0, 0.3)
    state = {k: v.numpy() for k, v in model.state_dict().items()}
    return model, NumpyMSTCN.from_state(config, state)


def _mask(n: int, t: int, rng: np.random.Generator) -> np.ndarray:
    """N×1×T masks with invalid samples at both ends and a run in the middle (and one all valid)."""
    mask = np.ones((n, 1, t), dtype=np.float32)
    if t >= 8:
        mask[0, 0, :3] = 0.0
        mask[0, 0, -2:] = 0.0
        mask[0, 0, t // 3 : t // 3 + max(1, t // 10)] = 0.0
    if n > 1:
        mask[1, 0, rng.random(t) < 0.2] = 0.0
    return mask


@pytest.mark.parametrize(
    "config",
    [
        MSTCNConfig(),  # the shipped localisers: 2 inputs, 3 stages, 9 layers, 32 maps
        MSTCNConfig(in_channels=1),
        MSTCNConfig(in_channels=1, n_stages=2, n_layers=4, n_maps=8),
        MSTCNConfig(in_channels=2, n_classes=5, n_stages=4, n_layers=3, n_maps=16),
    ],
)
@pytest.mark.parametrize("t", [1, 7, 130, 600, 2000])
def test_numpy_logits_equal_torch_in_eval_mode(config: MSTCNConfig, t: int) -> None:
    model, net = _pair(config, seed=t)
    rng = np.random.default_rng(t)
    mask = _mask(3, t, rng)
    x = (rng.normal(size=(3, config.in_channels, t)) * mask).astype(np.float32)  # invalid inputs are 0
    with torch.inference_mode():
        expected = model(torch.from_numpy(x), torch.from_numpy(mask)).numpy()
    got = net(x, mask)
    assert got.dtype == np.float32 and got.shape == (config.n_stages, 3, config.n_classes, t)
    assert np.abs(got).max() > 0.1  # the comparison is not between zeros
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-5)
    assert np.all(np.where(mask[None] == 0, got, 0.0) == 0)  # masked samples give zero logits
    # no mask: every sample valid, as torch's default
    with torch.inference_mode():
        unmasked = model(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(net(x), unmasked, rtol=0, atol=1e-5)


def test_a_mask_shared_by_the_batch_broadcasts() -> None:
    config = MSTCNConfig(in_channels=2, n_layers=5)
    model, net = _pair(config, seed=3)
    rng = np.random.default_rng(3)
    mask = _mask(1, 200, rng)
    x = rng.normal(size=(2, 2, 200)).astype(np.float32) * mask
    with torch.inference_mode():
        expected = model(torch.from_numpy(x), torch.from_numpy(np.repeat(mask, 2, axis=0))).numpy()
    np.testing.assert_allclose(net(x, mask), expected, rtol=0, atol=1e-5)


def test_weights_that_do_not_fit_are_named() -> None:
    config = MSTCNConfig(in_channels=2, n_layers=2)
    _, net = _pair(config, seed=0)
    state = {k: v.numpy() for k, v in MSTCN(config).state_dict().items()}
    with pytest.raises(ConfigError, match=r"missing stages\.0\.conv_in\.bias"):
        NumpyMSTCN.from_state(config, {k: v for k, v in state.items() if k != "stages.0.conv_in.bias"})
    with pytest.raises(ConfigError, match=r"unexpected stages\.0\.layers\.2\.conv_1x1\.weight"):
        NumpyMSTCN.from_state(config, state | {"stages.0.layers.2.conv_1x1.weight": np.zeros((32, 32, 1))})
    with pytest.raises(ConfigError, match=r"stages\.0\.conv_in\.weight is \(32, 2, 1\), not \(32, 1, 1\)"):
        NumpyMSTCN.from_state(MSTCNConfig(in_channels=1, n_layers=2), state)
    assert set(config.weight_shapes()) == set(state)
    with pytest.raises(ConfigError, match=r"N×2×T"):
        net(np.zeros((1, 1, 10), dtype=np.float32))
