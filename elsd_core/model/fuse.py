"""Inference-time folding of BatchNorm into the preceding convolution."""
from __future__ import annotations

from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval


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
