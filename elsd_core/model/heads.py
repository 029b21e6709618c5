"""Detector and descriptor heads (paper Sec. 3.3-3.4). Each takes the shared feature
(B, C, h, w) at the feature stride and returns maps at the head resolution (B, *, 2h, 2w)."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from elsd_core.model.deform_conv import DeformConv2d
from elsd_core.model.layers import upsample_deconv

PRIOR = 0.01  # initial probability of the midpoint / centerness logits (focal-loss practice)


class LocalizationHead(nn.Module):
    """Midpoint (or centerness) head: a deformable 3x3 convolution, two atrous 3x3
    convolutions with dilation 2 and a standard 3x3 convolution, followed by the same
    deconvolution as the regression heads so every map is at the head resolution.
    (B, C, h, w) -> logits (B, 1, 2h, 2w)."""

    def __init__(self, cin: int, channels: int, deformable: bool = True) -> None:
        super().__init__()
        self.first = DeformConv2d(cin, channels) if deformable else nn.Conv2d(cin, channels, 3, padding=1)
        self.body = nn.Sequential(
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 3, padding=2, dilation=2),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 3, padding=2, dilation=2),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 3, padding=1),
            nn.ReLU(inplace=True),
        )
        self.up = upsample_deconv(channels, 1)
        nn.init.constant_(self.up.bias, -math.log((1 - PRIOR) / PRIOR))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.up(self.body(self.first(x)))


class RegressionHead(nn.Module):
    """Two 3x3, one 1x1 convolution and a deconvolution to the head resolution.
    (B, C, h, w) -> (B, out, 2h, 2w)."""

    def __init__(self, cin: int, channels: int, out: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(cin, channels, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 1),
            nn.ReLU(inplace=True),
        )
        self.up = upsample_deconv(channels, out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.up(self.body(x))


class DescriptorHead(nn.Module):
    """Two 3x3 stride-1 convolutions, then bilinear resize to the head resolution: the
    dense descriptor map, centred by BatchNorm and L2-normalised per pixel.
    (B, C, h, w) -> (B, D_map, 2h, 2w)."""

    def __init__(self, cin: int, channels: int) -> None:
        super().__init__()
        # BatchNorm centres the channels: features after ReLUs share a large common
        # component that would make every descriptor nearly the same vector.
        self.body = nn.Sequential(
            nn.Conv2d(cin, channels, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 3, padding=1, bias=False),
            nn.BatchNorm2d(channels),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.normalize(self.body(x), dim=1)
        return F.interpolate(y, scale_factor=2.0, mode="bilinear", align_corners=False)
