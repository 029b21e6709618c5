"""The detector heads' regression (angle, length, offset) at the decoded midpoints only.

The decoding reads the geometry and offset maps at no more than ``max_lines`` midpoints
(``elsd_core.inference.decode``), but the network computes them at every pixel of the head
map: the regression heads end in a 4x4 stride-2 transposed convolution, which at 512x384
(a 256x192 head map) took about 4 ms of the 27 ms network on the 2-core development CPU
(docs/model-card.md). On the CPU, ``Detector`` runs the network without that layer (the
regression features, ``ELSD.forward(..., dense_regression=False)``) and this module
computes the transposed convolution at the midpoints the decoding keeps:

an output pixel ``o`` of a transposed convolution with kernel 4, stride 2 and padding 1
receives input pixel ``i`` through tap ``k = o + 1 - 2 i``, so along each axis exactly two
input pixels reach it (taps ``(o + 1) % 2`` and that + 2); a midpoint's G values are the
bias plus the four products of those input pixels' C features with the tap's (C, G)
weights. The values equal the dense layer's up to float rounding
(tests/inference/test_peak_regression.py).
"""

from __future__ import annotations

import numpy as np
import torch

from elsd_core.compiled import compiled as _compiled


def regression_taps(weight: torch.Tensor) -> np.ndarray:
    """A transposed convolution's weight (C, G, 4, 4) -> (4, 4, G, C) float32 [ky, kx, out, in],
    the layout :func:`regress_at` reads. (The fused heads' layer is block-diagonal, so half
    its products are with zeros; skipping them by channel ranges made the loop slower, as
    it then no longer vectorises.)"""
    if weight.dim() != 4 or tuple(weight.shape[2:]) != (4, 4):
        raise ValueError(f"expected a (C, G, 4, 4) transposed-convolution weight, got {tuple(weight.shape)}")
    return np.ascontiguousarray(weight.detach().float().cpu().permute(2, 3, 1, 0).numpy())


@_compiled(fastmath={"reassoc", "contract"})
def _tap_products(
    features: np.ndarray, index: np.ndarray, head_width: int, taps: np.ndarray, bias: np.ndarray
) -> np.ndarray:
    """(B, h, w, C) float32, (B, K) int64, head width 2w, (4, 4, G, C), (G,) -> (B, G, K)."""
    n_batch, h, w, n_channels = features.shape
    groups = taps.shape[2]
    out = np.empty((n_batch, groups, index.shape[1]), np.float32)
    for b in range(n_batch):
        for j in range(index.shape[1]):
            oy, ox = index[b, j] // head_width, index[b, j] % head_width
            for g in range(groups):
                out[b, g, j] = bias[g]
            for ky in range((oy + 1) % 2, 4, 2):
                iy = (oy + 1 - ky) // 2
                if iy < 0 or iy >= h:
                    continue
                for kx in range((ox + 1) % 2, 4, 2):
                    ix = (ox + 1 - kx) // 2
                    if ix < 0 or ix >= w:
                        continue
                    f = features[b, iy, ix]
                    for g in range(groups):
                        t = taps[ky, kx, g]
                        acc = np.float32(0.0)
                        for c in range(n_channels):
                            acc += f[c] * t[c]
                        out[b, g, j] += acc
    return out


def regress_at(features: torch.Tensor, index: torch.Tensor, taps: np.ndarray, bias: np.ndarray) -> torch.Tensor:
    """The 4x4 stride-2 (padding 1) transposed convolution of ``features`` at some of its
    output pixels.

    Args:
        features: (B, C, h, w) float32 on the CPU (channels-last is read without a copy).
        index: (B, K) flat indices into the (2h, 2w) output.
        taps: :func:`regression_taps` of the layer's weight; bias: (G,) float32.
    Returns:
        (B, G, K) float32: the layer's output at those pixels.
    """
    if features.device.type != "cpu":
        raise ValueError(
            "the regression at the midpoints runs on the CPU; on another device run the network's dense regression"
        )
    b, c, h, w = features.shape
    if taps.shape[3] != c:
        raise ValueError(f"the taps take {taps.shape[3]} channels, the features have {c}")
    feats = np.ascontiguousarray(features.detach().float().permute(0, 2, 3, 1).numpy())
    idx = np.ascontiguousarray(index.detach().cpu().numpy(), np.int64).reshape(b, -1)
    if idx.size and (idx.min() < 0 or idx.max() >= 4 * h * w):
        raise ValueError(f"indices outside the {2 * w}x{2 * h} output")
    return torch.from_numpy(_tap_products(feats, idx, 2 * w, taps, np.ascontiguousarray(bias, np.float32)))
