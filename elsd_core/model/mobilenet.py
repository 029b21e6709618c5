"""MobileNetV2 encoder and the M-LSD decoder (Gu et al., AAAI 2022), shared by the M-LSD
peer network (:mod:`elsd_core.model.mlsd`) and ELSD's ``mbv2`` backbone.

- ``MobileNetV2Encoder``: MobileNetV2 (Sandler et al. 2018) cut after its 64-channel
  stage, as M-LSD uses it: (B, 3, S, S) -> features at strides 2, 4, 8 and 16 with 16, 24,
  32 and 64 channels.
- ``MLSDDecoder``: M-LSD's top-down blocks, which fuse the stride-16, 8 and 4 features and
  add a dilated context block: -> (B, 64, S/4, S/4), and with ``head=True`` M-LSD's own
  16-channel output map at S/4 as well.

Module names follow the layout of M-LSD's public PyTorch weights, so that those weights
load by a plain renaming of their prefixes (:func:`elsd_core.model.mlsd.mlsd_state_dict`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

# MobileNetV2's inverted-residual stages up to M-LSD's cut: (expansion t, channels c,
# blocks n, first stride s).
STAGES = ((1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2))
TAPS = (1, 3, 6, 10)
"""Indices in ``features`` of the blocks whose outputs are the four encoder features."""


def _conv_bn_relu6(cin: int, cout: int, kernel: int = 3, stride: int = 1, groups: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, kernel, stride, (kernel - 1) // 2, groups=groups, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU6(inplace=True),
    )


class InvertedResidual(nn.Module):
    """1x1 expansion (unless t = 1), 3x3 depth-wise, linear 1x1 projection; a residual
    when the stride is 1 and the channels match."""

    def __init__(self, cin: int, cout: int, stride: int, expansion: int) -> None:
        super().__init__()
        hidden = cin * expansion
        layers = [] if expansion == 1 else [_conv_bn_relu6(cin, hidden, kernel=1)]
        layers += [
            _conv_bn_relu6(hidden, hidden, stride=stride, groups=hidden),
            nn.Conv2d(hidden, cout, 1, bias=False),
            nn.BatchNorm2d(cout),
        ]
        self.conv = nn.Sequential(*layers)
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.conv(x) if self.residual else self.conv(x)


class MobileNetV2Encoder(nn.Module):
    """(B, 3, S, S) normalised RGB -> [(B, 16, S/2), (B, 24, S/4), (B, 32, S/8), (B, 64, S/16)]."""

    def __init__(self) -> None:
        super().__init__()
        blocks: list[nn.Module] = [_conv_bn_relu6(3, 32, stride=2)]
        cin = 32
        for t, c, n, s in STAGES:
            for i in range(n):
                blocks.append(InvertedResidual(cin, c, s if i == 0 else 1, t))
                cin = c
        self.features = nn.Sequential(*blocks)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        taps = []
        for i, block in enumerate(self.features):
            x = block(x)
            if i in TAPS:
                taps.append(x)
        return taps


def _conv_bn_relu(cin: int, cout: int, kernel: int, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, kernel, padding=dilation * (kernel - 1) // 2, dilation=dilation),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class Fuse(nn.Module):
    """1x1 projections of a shallow and a deeper feature, the deeper one upsampled x2,
    concatenated: (B, c_shallow, 2h, 2w), (B, c_deep, h, w) -> (B, out_shallow + out_deep, 2h, 2w)."""

    def __init__(self, c_shallow: int, c_deep: int, out_shallow: int, out_deep: int) -> None:
        super().__init__()
        self.conv1 = _conv_bn_relu(c_deep, out_deep, 1)
        self.conv2 = _conv_bn_relu(c_shallow, out_shallow, 1)

    def forward(self, shallow: torch.Tensor, deep: torch.Tensor) -> torch.Tensor:
        deep = F.interpolate(self.conv1(deep), size=shallow.shape[-2:], mode="bilinear", align_corners=True)
        return torch.cat((self.conv2(shallow), deep), 1)


class Refine(nn.Module):
    """Two 3x3 convolutions, the first with a residual: (B, cin, h, w) -> (B, cout, h, w)."""

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        self.conv1 = _conv_bn_relu(cin, cin, 3)
        self.conv2 = _conv_bn_relu(cin, cout, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv2(self.conv1(x) + x)


class Context(nn.Module):
    """A dilated (5) and a plain 3x3 convolution, then (``head``) a 1x1 to ``out`` maps."""

    def __init__(self, channels: int, out: int, head: bool) -> None:
        super().__init__()
        self.conv1 = _conv_bn_relu(channels, channels, 3, dilation=5)
        self.conv2 = _conv_bn_relu(channels, channels, 3)
        self.conv3 = nn.Conv2d(channels, out, 1) if head else None

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        feat = self.conv2(self.conv1(x))
        return feat, (self.conv3(feat) if self.conv3 is not None else None)


class MLSDDecoder(nn.Module):
    """Encoder features -> (feature (B, 64, S/4, S/4), M-LSD maps (B, 16, S/4, S/4) or None)."""

    CHANNELS = 64

    def __init__(self, head: bool = True) -> None:
        super().__init__()
        self.block12 = Fuse(32, 64, 64, 64)
        self.block13 = Refine(128, 64)
        self.block14 = Fuse(24, 64, 32, 32)
        self.block15 = Refine(64, 64)
        self.block16 = Context(64, 16, head)

    def forward(self, feats: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor | None]:
        _, c2, c3, c4 = feats
        x = self.block13(self.block12(c3, c4))
        x = self.block15(self.block14(c2, x))
        return self.block16(x)


class MobileNetV2Backbone(nn.Module):
    """ELSD's ``mbv2`` backbone: the encoder and the M-LSD decoder, without its output
    layer, or (``maps``) with it, its 16 maps appended to the 64 feature channels.
    (B, 3, S, S) -> (B, out_channels, S/4, S/4) (a 1x1 projection when ``out_channels``
    is not 64, or 80 with ``maps``)."""

    MAPS = 16

    def __init__(self, out_channels: int = 64, maps: bool = False) -> None:
        super().__init__()
        self.encoder = MobileNetV2Encoder()
        self.decoder = MLSDDecoder(head=maps)
        self.maps = maps
        width = MLSDDecoder.CHANNELS + (self.MAPS if maps else 0)
        self.project = None if out_channels == width else _conv_bn_relu(width, out_channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        feat, maps = self.decoder(self.encoder(x))
        if self.maps:
            feat = torch.cat((feat, maps), 1)
        return feat if self.project is None else self.project(feat)
