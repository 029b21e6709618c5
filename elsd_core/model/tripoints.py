"""Tri-point detector maps: M-LSD's line representation (a centre and the displacements
to the two endpoints, Gu et al., AAAI 2022) read as ELSD's maps.

With ``ModelConfig.detector_heads = "tripoints"`` the ``mbv2`` backbone keeps M-LSD's
output layer (``mlsd_maps``) and the network's detector maps are computed from its 16
maps, after the stride-2 deconvolution M-LSD ends with, instead of by ELSD's four heads:

- ``mid_logits`` = M-LSD's centre logits (map 7);
- the segment ``(d2 - d1)`` between the two displacements (maps 8-11, ``(dx1, dy1, dx2,
  dy2)`` in head pixels) gives ``angle`` (theta / pi), ``angle_vec`` (cos 2 theta,
  sin 2 theta) and ``length`` (rho / length_norm);
- its midpoint ``(d1 + d2) / 2`` is the ``offset`` of the midpoint from the pixel.

So ELSD's decoding (:mod:`elsd_core.inference.decode`), refinement, descriptor branch and
losses run unchanged on it, and a network started from M-LSD's weights detects what
M-LSD detects before any training. There is no centerness map: decode with
``centerness_power = 0``.
"""

from __future__ import annotations

import math

import torch
from torch import nn

MAPS = 16
"""Channels of M-LSD's output layer, the last channels of the backbone's feature."""
CENTER = 7
"""Index of the centre logits; 8-11 are the displacements to the endpoints."""


class TriPointMaps(nn.Module):
    """M-LSD's 16 maps (B, 16, h, w) at the feature stride -> ELSD's detector maps at
    the head resolution (B, *, 2h, 2w): ``mid_logits`` (B, 1), ``angle`` (B, 1),
    ``angle_vec`` (B, 2), ``length`` (B, 1, rho / ``length_norm`` head pixels),
    ``offset`` (B, 2).

    ``length_norm`` must be positive: a norm taken from the map's shape would be frozen
    into a traced graph (``elsd_core.model.frozen``) at the first input's shape."""

    def __init__(self, length_norm: float) -> None:
        super().__init__()
        if not length_norm > 0:
            raise ValueError(f"a tri-point network needs a positive length_norm, got {length_norm}")
        self.upsample = nn.ConvTranspose2d(MAPS, MAPS, 3, stride=2, padding=1, output_padding=1)
        self.length_norm = float(length_norm)

    def forward(self, maps: torch.Tensor) -> dict[str, torch.Tensor]:
        return tripoint_maps(self.upsample(maps), self.length_norm)


def tripoint_maps(up: torch.Tensor, length_norm: float) -> dict[str, torch.Tensor]:
    """M-LSD's 16 maps at the head resolution (B, 16, H, W) -> ELSD's detector maps
    (the keys of :class:`TriPointMaps`), each (B, C, H, W)."""
    d = up[:, CENTER + 1 : CENTER + 5]
    first, second = d[:, 0:2], d[:, 2:4]
    v = second - first  # (B, 2, H, W): the segment, first endpoint to second
    vx, vy = v[:, :1], v[:, 1:]
    sq = vx * vx + vy * vy
    # cal_to_segments puts the first endpoint at c + rho/2 (cos, sin): theta is the
    # direction from the second endpoint to the first, modulo pi either way.
    theta = torch.remainder(torch.atan2(-vy, -vx), math.pi)
    inv = 1.0 / (sq + 1e-12)
    return {
        "mid_logits": up[:, CENTER : CENTER + 1],
        "angle": theta / math.pi,
        "angle_vec": torch.cat(((vx * vx - vy * vy) * inv, 2 * vx * vy * inv), 1),
        "length": torch.sqrt(sq + 1e-12) / length_norm,
        "offset": (first + second) / 2,
    }
