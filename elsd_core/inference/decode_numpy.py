"""Dense maps -> scored segments in NumPy (no torch): :mod:`elsd_core.inference.decode`'s
steps, for the onnxruntime backend (:mod:`elsd_core.deploy.backends.onnx`).

The same arithmetic in float32, step for step: NCS score (Eq. 3), line NMS (when the
decoding config asks for it), 3x3 max-pool NMS, top-K, score threshold, sub-pixel offsets
and endpoints by Eq. 1. The results equal the PyTorch decoding's up to float rounding
(``sigmoid``, ``cos`` and ``sin`` may differ in the last bit); top-K breaks ties between
equal scores by the lower pixel index (PyTorch's ``topk`` leaves their order open).

>>> dec = decode(maps, config.decode, config.length_norm)   # maps: name -> (B, C, H, W)
>>> dec["lines"][0][dec["valid"][0]]                        # (N, 2, 2) in head pixels
"""

from __future__ import annotations

import math

import numpy as np

from elsd_core.geometry.lines import cal_to_segments
from elsd_core.model.config import DecodeConfig

OFFSET_LIMIT = 1.5
"""Sub-pixel offsets are clamped to this many head pixels (as in :mod:`elsd_core.inference.decode`)."""


def sigmoid(x: np.ndarray) -> np.ndarray:
    """``1 / (1 + exp(-x))`` in float32 (0 for very negative x, without a warning). Any shape."""
    x = np.asarray(x, np.float32)
    with np.errstate(over="ignore"):
        return np.float32(1.0) / (np.float32(1.0) + np.exp(-x))


def ncs_score(mid_logits: np.ndarray, cen_logits: np.ndarray | None, power: float = 0.5) -> np.ndarray:
    """Non-centerness suppression: P = sigmoid(mid) * sigmoid(cen) ** power.
    (B, 1, H, W) -> (B, 1, H, W) float32; ``cen_logits`` may be None when ``power`` is 0."""
    p = sigmoid(mid_logits)
    if power:
        if cen_logits is None:
            raise ValueError(
                "NCS (centerness_power > 0) needs the centerness map, but the "
                "network was exported without its centerness head"
            )
        p = p * sigmoid(cen_logits) ** np.float32(power)
    return p


def max_filter(x: np.ndarray, kernel: int = 3) -> np.ndarray:
    """Maximum over each kernel x kernel window (odd kernel, borders padded with -inf),
    separably with shifted maxima, as :func:`elsd_core.inference.decode.max_filter`.
    (B, C, H, W) -> (B, C, H, W)."""
    if kernel % 2 == 0 or kernel < 1:
        raise ValueError(f"NMS kernel must be odd and positive, got {kernel}")
    r = kernel // 2
    h, w = x.shape[-2:]
    pad = [(0, 0)] * (x.ndim - 2) + [(r, r), (r, r)]
    padded = np.pad(x, pad, constant_values=-np.inf)
    rows = padded[..., :, :w]
    for dx in range(1, kernel):
        rows = np.maximum(rows, padded[..., :, dx : dx + w])
    out = rows[..., :h, :]
    for dy in range(1, kernel):
        out = np.maximum(out, rows[..., dy : dy + h, :])
    return out


def nms(score: np.ndarray, kernel: int = 3) -> np.ndarray:
    """Only the local maxima of ``score`` (B, 1, H, W) in a kernel x kernel window (the
    others 0). -> (B, 1, H, W)."""
    return score * (score == max_filter(score, kernel))


def line_nms(score: np.ndarray, maps: dict[str, np.ndarray], distance: float, angle_deg: float = 10.0) -> np.ndarray:
    """:func:`elsd_core.inference.decode.line_nms` in NumPy: zero the score of every pixel
    whose decoded segment lies on the line of a better-scored 8-neighbour's segment
    (directions within ``angle_deg``, the neighbour's midpoint within ``distance`` head
    pixels of the pixel's line); ties go to the neighbour earlier in raster order.
    (B, 1, H, W) -> (B, 1, H, W)."""
    h, w = score.shape[-2:]
    dtype = score.dtype
    ys, xs = np.meshgrid(np.arange(h, dtype=dtype), np.arange(w, dtype=dtype), indexing="ij")
    offset = np.clip(maps["offset"], -OFFSET_LIMIT, OFFSET_LIMIT).astype(dtype)
    theta = maps["angle"][:, 0].astype(dtype) * math.pi
    geo = np.stack([xs + offset[:, 0], ys + offset[:, 1], np.cos(theta), np.sin(theta)], 1)  # (B, 4, H, W)
    geo_pad = np.pad(geo, [(0, 0), (0, 0), (1, 1), (1, 1)])
    score_pad = np.pad(score, [(0, 0), (0, 0), (1, 1), (1, 1)], constant_values=-np.inf)
    cx, cy, ux, uy = (geo[:, i] for i in range(4))
    s = score[:, 0]
    min_cos = math.cos(math.radians(angle_deg))
    suppressed = np.zeros(s.shape, bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy == 0 and dx == 0:
                continue
            n_geo = geo_pad[:, :, 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
            n_score = score_pad[:, 0, 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
            parallel = np.abs(ux * n_geo[:, 2] + uy * n_geo[:, 3]) >= min_cos
            across = np.abs((n_geo[:, 0] - cx) * -uy + (n_geo[:, 1] - cy) * ux) < distance
            earlier = dy < 0 or (dy == 0 and dx < 0)
            better = (n_score > s) | ((n_score == s) & earlier)
            suppressed |= better & parallel & across
    return score * ~suppressed[:, None]


def top_k(score: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` largest values of each row of ``score`` (B, N), in descending order, ties
    by ascending index: ``(values (B, k), indices (B, k) int64)``, 1 <= k <= N."""
    n_batch, n = score.shape
    values = np.empty((n_batch, k), score.dtype)
    index = np.empty((n_batch, k), np.int64)
    for b, row in enumerate(score):
        if k < n:
            kth = np.partition(row, n - k)[n - k]  # the k-th largest value
            above = np.flatnonzero(row > kth)
            cand = np.concatenate([above, np.flatnonzero(row == kth)[: k - len(above)]])
        else:
            cand = np.arange(n)
        order = np.lexsort((cand, -row[cand]))
        index[b] = cand[order]
        values[b] = row[index[b]]
    return values, index


def gather_maps(
    maps: dict[str, np.ndarray], index: np.ndarray, names: tuple[str, ...] = ("offset", "angle", "length")
) -> dict[str, np.ndarray]:
    """The dense maps ``names`` (each (B, C, H, W)) at flat pixel indices (B, K) -> each
    (B, C, K)."""
    out = {}
    for name in names:
        m = maps[name]
        flat = m.reshape(m.shape[0], m.shape[1], -1)
        out[name] = np.take_along_axis(flat, index[:, None, :], axis=2)
    return out


def decode(maps: dict[str, np.ndarray], cfg: DecodeConfig = DecodeConfig(), length_norm: float = 0.0) -> dict:
    """Segments from a batch of dense maps (the outputs of an ``elsd export`` graph:
    ``mid_logits``, ``cen_logits`` if the decoding uses NCS, ``angle``, ``length``,
    ``offset``, each (B, C, H, W) float32), as :func:`elsd_core.inference.decode.decode`.

    ``length_norm``: head pixels per unit of the length map (``ModelConfig.length_norm``);
    0 = the longer side of the maps.

    Returns a dict of NumPy arrays, K = min(cfg.max_lines, H*W):
        ``lines`` (B, K, 2, 2) float32 in head-map pixels, ``scores`` (B, K) float32
        descending, ``valid`` (B, K) bool (score > threshold and length >= min_length),
        ``index`` (B, K) int64 flat index of each midpoint pixel.
    """
    score = ncs_score(maps["mid_logits"], maps.get("cen_logits"), cfg.centerness_power)
    if cfg.line_nms > 0:
        score = line_nms(score, maps, cfg.line_nms, cfg.line_nms_angle)
    score = nms(score, cfg.nms_kernel)
    n_batch, _, h, w = score.shape
    k = min(cfg.max_lines, h * w)
    scores, index = top_k(score.reshape(n_batch, -1), k)

    peaks = gather_maps(maps, index)
    offset = np.clip(peaks["offset"].transpose(0, 2, 1), -OFFSET_LIMIT, OFFSET_LIMIT)  # (B, K, 2)
    centers = np.stack([(index % w).astype(score.dtype), (index // w).astype(score.dtype)], -1) + offset
    angles = peaks["angle"][:, 0] * np.float32(math.pi)
    lengths = peaks["length"][:, 0] * np.float32(length_norm or max(h, w))
    lines = cal_to_segments(centers, angles, lengths)
    valid = (scores > cfg.threshold) & (lengths >= cfg.min_length)
    return {"lines": lines, "scores": scores, "valid": valid, "index": index}
