"""Inference-time rewrites of a network that keep its outputs: BatchNorm folded into the
preceding convolution, and the detector heads merged into one."""
from __future__ import annotations

from typing import TYPE_CHECKING

from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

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
                if (isinstance(items[i], nn.Conv2d) and i + 1 < len(items)
                        and isinstance(items[i + 1], nn.BatchNorm2d)):
                    layers.append(fuse_conv_bn_eval(items[i], items[i + 1]))
                    i += 2
                else:
                    layers.append(items[i])
                    i += 1
            child = nn.Sequential(*layers)
            setattr(module, name, child)
        fuse_batchnorm(child)
    return module


def fuse_for_inference(net: "ELSD", centerness: bool = True) -> "ELSD":
    """BatchNorm folding plus, for plain (non-deformable) heads, the merged detector heads
    (:class:`elsd_core.model.fuse_heads.FusedDetectorHeads`), in place; eval mode only.
    ``centerness=False`` leaves the centerness head out of the merged heads: the outputs
    then have no ``cen_logits`` (for decodings without NCS, ``centerness_power == 0``).
    The result cannot be trained or saved as a training checkpoint. Returns ``net``."""
    from elsd_core.model.fuse_heads import FusedDetectorHeads

    fuse_batchnorm(net.eval())
    if isinstance(net.midpoint.first, nn.Conv2d) and isinstance(net.centerness.first, nn.Conv2d):
        net.fused_heads = FusedDetectorHeads(net.midpoint, net.centerness if centerness else None,
                                             net.geometry, net.offset).eval()
    return net
