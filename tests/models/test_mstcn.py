"""MS-TCN: shapes, receptive field, parameter count, and the loss against a hand computation."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F  # noqa: N812

from spinefuse.models.mstcn import MSTCN, MSTCNConfig, count_parameters, mstcn_loss


def test_reference_design_has_113458_parameters() -> None:
    assert count_parameters(MSTCN(MSTCNConfig(in_channels=2, n_classes=6))) == 113_458


def test_our_class_scheme_parameter_count() -> None:
    # 7 classes (background, L5…L1, gap): stage 1 = 96 + 9·4160 + 231, stages 2–3 = 256 + 9·4160 + 231 each
    assert count_parameters(MSTCN(MSTCNConfig(in_channels=2, n_classes=7))) == 37_767 + 2 * 37_927 == 113_621
    assert count_parameters(MSTCN(MSTCNConfig(in_channels=1, n_classes=7))) == 113_621 - 32


def test_shapes_and_receptive_field() -> None:
    config = MSTCNConfig()
    assert config.receptive_field == 1023
    model = MSTCN(config).eval()
    x = torch.randn(1, 2, 300)
    out = model(x)
    assert out.shape == (3, 1, 7, 300)
    # one stage: changing the input far outside the receptive field leaves an output sample unchanged
    single = model.stages[0]
    mask = torch.ones(1, 1, 1200)
    a = torch.randn(1, 2, 1200)
    b = a.clone()
    b[:, :, 1100:] += 5.0
    with torch.inference_mode():
        ya, yb = single(a, mask), single(b, mask)
    assert torch.allclose(
        ya[..., :588], yb[..., :588]
    )  # 1100 - 511 - 1 = 588 is the first sample that sees it
    assert not torch.allclose(ya[..., 589:600], yb[..., 589:600])


def test_loss_equals_a_hand_computation() -> None:
    logits = torch.tensor([[[2.0, 0.0, 1.0], [0.0, 1.0, 3.0]]])  # N=1, C=2, T=3
    outputs = logits[None]  # one stage
    target = torch.tensor([[0, 1, 1]])
    mask = torch.ones(1, 1, 3)
    # cross-entropy by hand
    rows = logits[0].tolist()  # rows[c][t]
    ce = 0.0
    for t, cls in enumerate([0, 1, 1]):
        ce -= rows[cls][t] - math.log(math.exp(rows[0][t]) + math.exp(rows[1][t]))
    ce /= 3
    logp = [
        [rows[c][t] - math.log(math.exp(rows[0][t]) + math.exp(rows[1][t])) for t in range(3)]
        for c in range(2)
    ]
    squares = [(logp[c][t] - logp[c][t - 1]) ** 2 for c in range(2) for t in (1, 2)]
    smooth = sum(min(v, 16.0) for v in squares) / 4
    expected = ce + 0.15 * smooth
    assert float(mstcn_loss(outputs, target, mask)) == pytest.approx(expected, rel=1e-6)


def test_loss_truncates_and_sums_stages() -> None:
    logits = torch.tensor([[[30.0, -30.0], [-30.0, 30.0]]])  # a jump of 60 in log-probability
    target = torch.tensor([[0, 1]])
    mask = torch.ones(1, 1, 2)
    one = float(mstcn_loss(logits[None], target, mask))
    ce = float(F.cross_entropy(logits.transpose(2, 1).reshape(-1, 2), target.reshape(-1)))
    assert one == pytest.approx(ce + 0.15 * 16.0, rel=1e-6)  # both squared differences clamp at 16
    assert float(mstcn_loss(torch.stack([logits, logits]), target, mask)) == pytest.approx(2 * one, rel=1e-6)


def test_the_previous_sample_is_detached() -> None:
    logits = torch.zeros(1, 2, 2, requires_grad=True)
    with torch.no_grad():
        logits[0, 0, 1] = 2.0
    mask = torch.ones(1, 1, 2)
    loss = mstcn_loss(logits[None], torch.tensor([[-100, -100]]), mask)  # no labels: only the smoothing term
    loss.backward()
    assert logits.grad is not None
    assert torch.all(logits.grad[0, :, 0] == 0)  # the earlier sample gets no gradient
    assert torch.any(logits.grad[0, :, 1] != 0)
