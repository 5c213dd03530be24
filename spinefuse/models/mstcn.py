"""Multi-stage temporal convolutional network (MS-TCN, Farha & Gall, CVPR 2019) over signals along the spine.

Reference semantics (yabufarha/ms-tcn), the paper's settings as defaults: 3 stages; each stage a 1×1
convolution to 32 feature maps, 9 dilated residual layers (kernel 3, dilation 1, 2, 4 … 256; each layer
dilated conv → ReLU → 1×1 conv → dropout 0.5 → + input), a 1×1 convolution to the classes; stage s > 1
takes the softmax of stage s − 1. Inputs: 2 channels (force, US probability) for fusion, 1 for the
single-modality baselines. The loss per stage is cross-entropy plus 0.15 × the truncated mean squared
difference (τ = 4, i.e. clamped at 16) of the log-softmax between neighbouring samples, the previous
sample detached; stage losses are summed.

This torch network is what training runs; analysis runs the same network in numpy (`models.mstcn_numpy`,
where `MSTCNConfig` is defined so that it needs no torch).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812
from torch import nn

from .mstcn_numpy import MSTCNConfig

__all__ = ["MSTCN", "MSTCNConfig", "count_parameters", "mstcn_loss"]


class DilatedResidualLayer(nn.Module):
    def __init__(self, dilation: int, maps: int, dropout: float) -> None:
        super().__init__()
        self.conv_dilated = nn.Conv1d(maps, maps, 3, padding=dilation, dilation=dilation)
        self.conv_1x1 = nn.Conv1d(maps, maps, 1)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.dropout(self.conv_1x1(F.relu(self.conv_dilated(x))))
        return (x + out) * mask


class SingleStage(nn.Module):
    def __init__(self, config: MSTCNConfig, in_channels: int) -> None:
        super().__init__()
        self.conv_in = nn.Conv1d(in_channels, config.n_maps, 1)
        self.layers = nn.ModuleList(
            DilatedResidualLayer(2**i, config.n_maps, config.dropout) for i in range(config.n_layers)
        )
        self.conv_out = nn.Conv1d(config.n_maps, config.n_classes, 1)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.conv_in(x)
        for layer in self.layers:
            out = layer(out, mask)
        logits: torch.Tensor = self.conv_out(out)
        return logits * mask


class MSTCN(nn.Module):
    """Input N×C×T (T grid samples) and a mask N×1×T; output stages×N×classes×T logits."""

    def __init__(self, config: MSTCNConfig | None = None) -> None:
        super().__init__()
        self.config = config or MSTCNConfig()
        self.stages = nn.ModuleList(
            [SingleStage(self.config, self.config.in_channels)]
            + [SingleStage(self.config, self.config.n_classes) for _ in range(self.config.n_stages - 1)]
        )

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        if mask is None:
            mask = torch.ones_like(x[:, :1])
        outputs = []
        out = x
        for k, stage in enumerate(self.stages):
            out = stage(out if k == 0 else F.softmax(out, dim=1) * mask, mask)
            outputs.append(out)
        return torch.stack(outputs)


def mstcn_loss(
    outputs: torch.Tensor,
    target: torch.Tensor,
    mask: torch.Tensor,
    smoothing: float = 0.15,
    clamp: float = 16.0,
    ignore_index: int = -100,
) -> torch.Tensor:
    """Σ over stages of CE + `smoothing` × mean(clamp(MSE(log p[t], log p[t−1].detach()), 0, `clamp`) × mask).

    outputs: stages×N×C×T logits; target: N×T class indices (`ignore_index` where unlabelled); mask N×1×T.
    """
    total = outputs.new_zeros(())
    n_classes = outputs.shape[2]
    for p in outputs:
        total = total + F.cross_entropy(
            p.transpose(2, 1).reshape(-1, n_classes), target.reshape(-1), ignore_index=ignore_index
        )
        diff = F.mse_loss(
            F.log_softmax(p[:, :, 1:], dim=1), F.log_softmax(p.detach()[:, :, :-1], dim=1), reduction="none"
        )
        total = total + smoothing * torch.mean(torch.clamp(diff, min=0, max=clamp) * mask[:, :, 1:])
    return total


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
