"""U-shape backbones: image (B, 3, S, S) -> shared feature (B, C, S/stride, S/stride).

- ``ResNetUNet``: ResNet34 encoder (written here; torchvision is unavailable) and decoder
  blocks that upsample x2 and fuse the encoder's skip features, down to stride 4 (or 2 for
  the lite preset, which adds one decoder block fed by the stem).
- ``Hourglass``: stacked hourglass (Newell et al. 2016) at stride 4, as in L-CNN and HAWP.
- ``TinyUNet``: a depth-wise separable encoder with the same U-shape, sized for a CPU.
- ``MobileNetV2Backbone`` (:mod:`elsd_core.model.mobilenet`): MobileNetV2 with M-LSD's
  decoder, at stride 4; it can start from M-LSD's public weights (``TrainConfig.init_backbone``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from elsd_core.model.layers import conv_bn_relu


class BasicBlock(nn.Module):
    """ResNet basic block: two 3x3 convolutions with an identity or 1x1 shortcut."""

    def __init__(self, cin: int, cout: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.shortcut = None
        if stride != 1 or cin != cout:
            self.shortcut = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)), inplace=True)
        y = self.bn2(self.conv2(y))
        return F.relu(y + (x if self.shortcut is None else self.shortcut(x)), inplace=True)


class DecoderBlock(nn.Module):
    """Upsample x2 (bilinear), concatenate the skip feature, two 3x3 conv-BN-ReLU
    (``separable``: a 1x1 fusion and one depth-wise separable block, for CPUs)."""

    def __init__(self, cin: int, cskip: int, cout: int, separable: bool = False) -> None:
        super().__init__()
        self.in_channels = cin  # of x; the first convolution's input is x's channels, then skip's
        if separable:
            self.fuse = nn.Sequential(conv_bn_relu(cin + cskip, cout, kernel=1), SeparableBlock(cout, cout))
        else:
            self.fuse = nn.Sequential(conv_bn_relu(cin + cskip, cout), conv_bn_relu(cout, cout))

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return self.fuse(torch.cat([x, skip], 1))


class UDecoder(nn.Module):
    """Decoder blocks from the deepest encoder feature up to the output stride.

    ``skips`` are encoder features ordered from shallow to deep; ``skip_channels`` their
    channels; the output has ``out_channels`` at the stride of ``skips[0]``.
    """

    def __init__(self, skip_channels: list[int], widths: list[int], out_channels: int, separable: bool = False) -> None:
        super().__init__()
        assert len(widths) == len(skip_channels) - 1
        blocks, cin = [], skip_channels[-1]
        for cskip, cout in zip(reversed(skip_channels[:-1]), widths):
            blocks.append(DecoderBlock(cin, cskip, cout, separable))
            cin = cout
        self.blocks = nn.ModuleList(blocks)
        self.out = conv_bn_relu(cin, out_channels, kernel=1)

    def forward(self, skips: list[torch.Tensor]) -> torch.Tensor:
        x = skips[-1]
        for block, skip in zip(self.blocks, reversed(skips[:-1])):
            x = block(x, skip)
        return self.out(x)


class ResNetUNet(nn.Module):
    """ResNet34 U-Net. (B, 3, S, S) -> (B, out_channels, S/stride, S/stride), stride 4 or 2."""

    LAYERS = (3, 4, 6, 3)
    WIDTHS = (64, 128, 256, 512)

    def __init__(self, out_channels: int = 128, stride: int = 4) -> None:
        super().__init__()
        if stride not in (2, 4):
            raise ValueError(f"ResNetUNet supports feature stride 2 or 4, not {stride}")
        self.stride = stride
        self.stem = conv_bn_relu(3, 64, kernel=7, stride=2)  # stride 2
        self.pool = nn.MaxPool2d(3, 2, 1)  # stride 4
        stages, cin = [], 64
        for i, (n, cout) in enumerate(zip(self.LAYERS, self.WIDTHS)):
            blocks = [BasicBlock(cin, cout, 1 if i == 0 else 2)]
            blocks += [BasicBlock(cout, cout) for _ in range(n - 1)]
            stages.append(nn.Sequential(*blocks))
            cin = cout
        self.stages = nn.ModuleList(stages)
        skip_ch = ([64] if stride == 2 else []) + list(self.WIDTHS)
        widths = [256, 128, 128] + ([64] if stride == 2 else [])
        self.decoder = UDecoder(skip_ch, widths, out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s2 = self.stem(x)
        y = self.pool(s2)
        feats = []
        for stage in self.stages:
            y = stage(y)
            feats.append(y)
        return self.decoder(([s2] if self.stride == 2 else []) + feats)


class Residual(nn.Module):
    """Bottleneck residual module of the hourglass network."""

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        mid = cout // 2
        self.body = nn.Sequential(
            nn.BatchNorm2d(cin),
            nn.ReLU(inplace=True),
            nn.Conv2d(cin, mid, 1),
            nn.BatchNorm2d(mid),
            nn.ReLU(inplace=True),
            nn.Conv2d(mid, mid, 3, padding=1),
            nn.BatchNorm2d(mid),
            nn.ReLU(inplace=True),
            nn.Conv2d(mid, cout, 1),
        )
        self.skip = nn.Identity() if cin == cout else nn.Conv2d(cin, cout, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x) + self.skip(x)


class HourglassModule(nn.Module):
    """One recursive hourglass of the given depth; keeps H, W and channels."""

    def __init__(self, depth: int, channels: int) -> None:
        super().__init__()
        self.up = Residual(channels, channels)
        self.down = nn.Sequential(nn.MaxPool2d(2), Residual(channels, channels))
        self.inner = HourglassModule(depth - 1, channels) if depth > 1 else Residual(channels, channels)
        self.after = Residual(channels, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.after(self.inner(self.down(x)))
        return self.up(x) + F.interpolate(y, size=x.shape[-2:], mode="nearest")


class Hourglass(nn.Module):
    """Stacked hourglass at stride 4. (B, 3, S, S) -> (B, out_channels, S/4, S/4)."""

    def __init__(self, out_channels: int = 128, stacks: int = 2, depth: int = 4, channels: int = 128) -> None:
        super().__init__()
        self.stem = nn.Sequential(
            conv_bn_relu(3, 64, kernel=7, stride=2),
            Residual(64, 128),
            nn.MaxPool2d(2),
            Residual(128, 128),
            Residual(128, channels),
        )
        self.hourglasses = nn.ModuleList(HourglassModule(depth, channels) for _ in range(stacks))
        self.features = nn.ModuleList(
            nn.Sequential(Residual(channels, channels), conv_bn_relu(channels, channels, 1)) for _ in range(stacks)
        )
        self.merges = nn.ModuleList(nn.Conv2d(channels, channels, 1) for _ in range(stacks - 1))
        self.out = conv_bn_relu(channels, out_channels, kernel=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.stem(x)
        for i, (hg, feat) in enumerate(zip(self.hourglasses, self.features)):
            y = feat(hg(x))
            if i < len(self.merges):
                x = x + self.merges[i](y)
        return self.out(y)


class SeparableBlock(nn.Module):
    """Depth-wise 3x3 (optionally strided) + point-wise 1x1, with a residual when shapes match."""

    def __init__(self, cin: int, cout: int, stride: int = 1) -> None:
        super().__init__()
        self.dw = conv_bn_relu(cin, cin, kernel=3, stride=stride, groups=cin)
        self.pw = nn.Sequential(nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout))
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.pw(self.dw(x))
        return F.relu(y + x if self.residual else y, inplace=True)


class TinyUNet(nn.Module):
    """CPU-sized U-Net: strided separable stages at strides 4, 8, 16 after a stride-2 stem.
    (B, 3, S, S) -> (B, out_channels, S/4, S/4)."""

    def __init__(self, out_channels: int = 64, widths: tuple[int, ...] = (16, 32, 64, 96)) -> None:
        super().__init__()
        w0, *ws = widths
        self.stem = conv_bn_relu(3, w0, kernel=3, stride=2)
        stages, cin = [], w0
        for cout in ws:
            stages.append(nn.Sequential(SeparableBlock(cin, cout, 2), SeparableBlock(cout, cout)))
            cin = cout
        self.stages = nn.ModuleList(stages)
        self.decoder = UDecoder(
            list(ws), [max(out_channels, w) for w in reversed(ws[:-1])], out_channels, separable=True
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.stem(x)
        feats = []
        for stage in self.stages:
            y = stage(y)
            feats.append(y)
        return self.decoder(feats)


def _stride4(name: str, config) -> None:
    if config.feature_stride != 4:
        raise ValueError(f"the {name} backbone works at feature stride 4")


def _resnet34(config) -> nn.Module:
    return ResNetUNet(config.feature_channels, config.feature_stride)


def _hourglass(config) -> nn.Module:
    _stride4("hourglass", config)
    return Hourglass(config.feature_channels, config.hourglass_stacks, config.hourglass_depth)


def _tiny(config) -> nn.Module:
    _stride4("tiny", config)
    return TinyUNet(config.feature_channels, tuple(config.tiny_widths))


def _mbv2(config) -> nn.Module:
    _stride4("mbv2", config)
    from elsd_core.model.mobilenet import MobileNetV2Backbone

    return MobileNetV2Backbone(config.feature_channels, maps=config.mlsd_maps)


BACKBONES = {"resnet34": _resnet34, "hourglass": _hourglass, "tiny": _tiny, "mbv2": _mbv2}
"""Backbone name (``ModelConfig.backbone``) -> builder taking the ``ModelConfig``."""


def build_backbone(config) -> nn.Module:
    """The backbone named by ``config.backbone`` (a ``ModelConfig``), from :data:`BACKBONES`."""
    try:
        builder = BACKBONES[config.backbone]
    except KeyError:
        raise ValueError(f"unknown backbone {config.backbone!r} ({', '.join(BACKBONES)})") from None
    return builder(config)
