"""Small building blocks shared by the backbones and heads."""

from __future__ import annotations

from torch import nn


def conv_bn_relu(
    cin: int, cout: int, kernel: int = 3, stride: int = 1, dilation: int = 1, groups: int = 1
) -> nn.Sequential:
    """Conv -> BatchNorm -> ReLU with 'same' padding for odd kernels."""
    pad = dilation * (kernel - 1) // 2
    return nn.Sequential(
        nn.Conv2d(cin, cout, kernel, stride, pad, dilation=dilation, groups=groups, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


def upsample_deconv(cin: int, cout: int) -> nn.ConvTranspose2d:
    """A 4x4 stride-2 transposed convolution: exactly doubles H and W."""
    return nn.ConvTranspose2d(cin, cout, kernel_size=4, stride=2, padding=1)
