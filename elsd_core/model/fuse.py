"""Inference-time rewrites of a network that keep its outputs: BatchNorm folded into the
preceding convolution, the separable decoder blocks without their concatenation
(:class:`FusedDecoderBlock`), and the detector heads merged into one."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from elsd_core.model.onednn import ConvAct

if TYPE_CHECKING:
    from elsd_core.model.elsd import ELSD


def fuse_batchnorm(module: nn.Module) -> nn.Module:
    """Fold every ``Conv2d -> BatchNorm2d`` pair inside ``nn.Sequential`` containers into one
    convolution, in place. Only for eval mode: the result has no BatchNorm statistics left
    to update. Returns ``module``."""
    for name, child in module.named_children():
        if isinstance(child, nn.Sequential):
            layers, i, items = [], 0, list(child)
            while i < len(items):
                if isinstance(items[i], nn.Conv2d) and i + 1 < len(items) and isinstance(items[i + 1], nn.BatchNorm2d):
                    layers.append(fuse_conv_bn_eval(items[i], items[i + 1]))
                    i += 2
                else:
                    layers.append(items[i])
                    i += 1
            child = nn.Sequential(*layers)
            setattr(module, name, child)
        fuse_batchnorm(child)
    return module


class FusedDecoderBlock(nn.Module):
    """A separable :class:`~elsd_core.model.backbone.DecoderBlock` (BatchNorm folded)
    without its concatenation: ``conv1x1(cat[up(x), skip])`` computed as
    ``up(conv1x1_x(x)) + conv1x1_skip(skip)``, the weights split by input channel.

    Bilinear interpolation weighs each output by a convex combination of inputs, so it
    commutes with a 1x1 convolution, bias included: the result is the block's up to float
    rounding. The x half then runs at the low resolution (a quarter of the pixels) and the
    interpolation moves the block's output channels instead of x's, and no concatenated
    tensor is written (measured: docs/model-card.md). (B, C_x, h, w), (B, C_skip, H, W)
    -> (B, C_out, H, W).
    """

    def __init__(self, block: nn.Module) -> None:
        super().__init__()
        conv = block.fuse[0][0]
        cin = block.in_channels
        self.low = nn.Conv2d(cin, conv.out_channels, 1)
        skip = nn.Conv2d(conv.in_channels - cin, conv.out_channels, 1, bias=False)
        with torch.no_grad():
            self.low.weight.copy_(conv.weight[:, :cin])
            self.low.bias.copy_(conv.bias)
            skip.weight.copy_(conv.weight[:, cin:])
        self.skip = ConvAct(skip, relu=True)  # relu(conv(skip) + up)
        self.rest = block.fuse[1]

    @staticmethod
    def applies(block: nn.Module) -> bool:
        """Whether ``block`` (BatchNorm folded) starts with the 1x1 convolution + ReLU that
        this rewrite splits."""
        first = getattr(block, "fuse", [None])[0]
        return (
            isinstance(first, nn.Sequential)
            and len(first) == 2
            and isinstance(first[0], nn.Conv2d)
            and first[0].kernel_size == (1, 1)
            and first[0].groups == 1
            and first[0].bias is not None
            and isinstance(first[1], nn.ReLU)
            and hasattr(block, "in_channels")
        )

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        up = F.interpolate(self.low(x), size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return self.rest(self.skip(skip, up))


def fuse_decoder(module: nn.Module) -> nn.Module:
    """Replace every separable decoder block (BatchNorm folded) inside ``module``'s
    ``blocks`` lists by a :class:`FusedDecoderBlock`, in place. Returns ``module``."""
    from elsd_core.model.backbone import DecoderBlock

    for child in module.modules():
        blocks = getattr(child, "blocks", None)
        if isinstance(blocks, nn.ModuleList):
            for i, block in enumerate(blocks):
                if isinstance(block, DecoderBlock) and FusedDecoderBlock.applies(block):
                    blocks[i] = FusedDecoderBlock(block).eval()
    return module


def fuse_for_inference(net: ELSD, centerness: bool = True) -> ELSD:
    """BatchNorm folding, the separable decoder blocks without concatenation
    (:func:`fuse_decoder`) and, for plain (non-deformable) heads, the merged detector heads
    (:class:`elsd_core.model.fuse_heads.FusedDetectorHeads`), in place; eval mode only.
    ``centerness=False`` leaves the centerness head out of the merged heads: the outputs
    then have no ``cen_logits`` (for decodings without NCS, ``centerness_power == 0``).
    The result cannot be trained or saved as a training checkpoint. A tri-point network
    (``detector_heads="tripoints"``) has no heads to merge. Returns ``net``."""
    from elsd_core.model.fuse_heads import FusedDetectorHeads

    fuse_decoder(fuse_batchnorm(net.eval()))
    if (
        net.tripoints is None
        and isinstance(net.midpoint.first, nn.Conv2d)
        and isinstance(net.centerness.first, nn.Conv2d)
    ):
        net.fused_heads = FusedDetectorHeads(
            net.midpoint, net.centerness if centerness else None, net.geometry, net.offset
        ).eval()
    return net
