"""LW-DETR's P4 projector: the three ViT taps concatenated, one C2f block and a channels-first LayerNorm.

Keys follow LW-DETR's `MultiScaleProjector` (`stages.0.0` is the C2f, `stages.0.1` the LayerNorm); P4 has no
sampling stages, so none are created.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class ConvX(nn.Module):
    """Conv (no bias) -> BatchNorm -> SiLU."""

    def __init__(self, in_ch: int, out_ch: int, kernel: int = 1) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_ch, out_ch, kernel, padding=kernel // 2, bias=False)
        self.bn = nn.BatchNorm2d(out_ch)
        self.act = nn.SiLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))


class Bottleneck(nn.Module):
    """Two 3x3 ConvX; LW-DETR builds C2f with shortcut=False, so there is no residual."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.cv1 = ConvX(channels, channels, 3)
        self.cv2 = ConvX(channels, channels, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.cv2(self.cv1(x))


class C2f(nn.Module):
    """YOLOv8's C2f: split after cv1, chain n bottlenecks on the last chunk, concatenate everything."""

    def __init__(self, in_ch: int, out_ch: int, n: int = 3, expansion: float = 0.5) -> None:
        super().__init__()
        self.hidden = int(out_ch * expansion)
        self.cv1 = ConvX(in_ch, 2 * self.hidden, 1)
        self.cv2 = ConvX((2 + n) * self.hidden, out_ch, 1)
        self.m = nn.ModuleList(Bottleneck(self.hidden) for _ in range(n))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        chunks = list(self.cv1(x).split([self.hidden, self.hidden], dim=1))
        for block in self.m:
            chunks.append(block(chunks[-1]))
        return self.cv2(torch.cat(chunks, dim=1))


class ChannelsFirstLayerNorm(nn.Module):
    """LayerNorm over the channel axis of a (B, C, H, W) map."""

    def __init__(self, channels: int, eps: float = 1e-6) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.ones(channels))
        self.bias = nn.Parameter(torch.zeros(channels))
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.layer_norm(x.permute(0, 2, 3, 1), self.weight.shape, self.weight, self.bias, self.eps)
        return x.permute(0, 3, 1, 2)


class Projector(nn.Module):
    """(three (B, 192, h, w) taps) -> one (B, 256, h, w) map at stride 16."""

    def __init__(self, in_channels: int, num_taps: int, out_channels: int) -> None:
        super().__init__()
        self.stages = nn.ModuleList(
            [nn.Sequential(C2f(in_channels * num_taps, out_channels), ChannelsFirstLayerNorm(out_channels))]
        )

    def forward(self, features: list[torch.Tensor]) -> torch.Tensor:
        # Channels-last: oneDNN's native conv layout (no reorder per conv), and the closing LayerNorm and the
        # decoder's (B, h*w, C) memory become views instead of copies.
        stacked = torch.cat(features, dim=1).contiguous(memory_format=torch.channels_last)
        return self.stages[0](stacked)
