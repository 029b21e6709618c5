"""The M-LSD tiny network (Gu et al., AAAI 2022) and the loading of its public PyTorch
weights, for use as a peer baseline and as a teacher (:mod:`elsd_core.peers.mlsd`).

M-LSD predicts a line's centre and the displacements from it to the two endpoints
("tri-points"). Its output has 16 maps at half the input resolution; this code reads
maps 7 (centre logits) and 8-11 (the displacements to the first and second endpoints,
(dx1, dy1, dx2, dy2), in output-map pixels), as the weights' own evaluation does.

The weights are M-LSD authors' and lhwcv/mlsd_pytorch's (Apache-2.0); none ship with this
package.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from elsd_core.model.mobilenet import MLSDDecoder, MobileNetV2Encoder

CENTER_MAP = 7
"""Index of the centre-logit map in the network's output; 8-11 are the displacements."""
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
PREFIXES = (
    ("backbone.", "encoder."),
    ("block17.", "upsample."),
    *((f"block{i}.", f"decoder.block{i}.") for i in range(12, 17)),
)
"""(prefix in the public weights, prefix here)."""


class MLSDNet(nn.Module):
    """(B, 3, S, S) ImageNet-normalised RGB -> (B, 16, S/2, S/2) M-LSD maps."""

    def __init__(self) -> None:
        super().__init__()
        self.encoder = MobileNetV2Encoder()
        self.decoder = MLSDDecoder(head=True)
        self.upsample = nn.ConvTranspose2d(16, 16, 3, stride=2, padding=1, output_padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _, maps = self.decoder(self.encoder(x))
        return self.upsample(maps)


def mlsd_state_dict(path: str | Path) -> dict[str, torch.Tensor]:
    """The public M-LSD tiny PyTorch weights at ``path``, renamed to :class:`MLSDNet`'s
    parameter names (loaded with ``weights_only=True``).

    Raises:
        ValueError: the file does not hold M-LSD tiny weights (one line).
    """
    raw = torch.load(Path(path), map_location="cpu", weights_only=True)
    if isinstance(raw, dict) and "state_dict" in raw and isinstance(raw["state_dict"], dict):
        raw = raw["state_dict"]
    if not isinstance(raw, dict) or not any(str(k).startswith("backbone.features.") for k in raw):
        raise ValueError(f"{path}: not M-LSD tiny PyTorch weights (no backbone.features.* tensors)")
    out = {}
    for key, value in raw.items():
        key = str(key).removeprefix("module.")
        for old, new in PREFIXES:
            if key.startswith(old):
                out[new + key[len(old) :]] = value
                break
    return out


def load_mlsd_net(path: str | Path) -> MLSDNet:
    """An :class:`MLSDNet` in eval mode with the weights at ``path``.

    Raises:
        ValueError: missing or unexpected tensors (one line naming a few).
    """
    net = MLSDNet()
    missing, unexpected = net.load_state_dict(mlsd_state_dict(path), strict=False)
    if missing or unexpected:
        raise ValueError(f"{path}: weights do not fit M-LSD tiny (missing {missing[:3]}, unexpected {unexpected[:3]})")
    return net.eval()


def init_backbone_from_mlsd(net: nn.Module, path: str | Path) -> int:
    """Copy M-LSD's encoder and decoder weights into the ``mbv2`` backbone of an ELSD
    network ``net`` (its output layer too for a backbone with ``mlsd_maps``, and the
    final deconvolution for a tri-point network, ``detector_heads="tripoints"``); returns
    the number of tensors copied.

    Raises:
        ValueError: ``net`` has no ``mbv2`` backbone, or a tensor does not fit (one line).
    """
    from elsd_core.model.mobilenet import MobileNetV2Backbone

    backbone = getattr(net, "backbone", None)
    if not isinstance(backbone, MobileNetV2Backbone):
        raise ValueError("init_backbone needs a model with the mbv2 backbone")
    target = backbone.state_dict()
    state = mlsd_state_dict(path)
    weights = {k: v for k, v in state.items() if k in target}
    bad = [k for k, v in weights.items() if v.shape != target[k].shape]
    missing = [k for k in target if k not in weights and not k.startswith("project.")]
    if bad or missing:
        raise ValueError(
            f"{path}: M-LSD weights do not fit the mbv2 backbone (shape differs: {bad[:3]}, missing: {missing[:3]})"
        )
    backbone.load_state_dict(weights, strict=False)
    tripoints = getattr(net, "tripoints", None)
    if tripoints is not None:  # M-LSD's last layer too: the network then detects as M-LSD
        up = {k.removeprefix("upsample."): v for k, v in state.items() if k.startswith("upsample.")}
        tripoints.upsample.load_state_dict(up)
        return len(weights) + len(up)
    return len(weights)
