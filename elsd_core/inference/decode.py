"""Dense maps -> scored segments (paper Sec. 3.3): NCS (Eq. 3), line NMS (optional, not in
the paper), max-pool NMS, top-K, score threshold, sub-pixel offsets, endpoints by Eq. 1.
Vectorised over pixels, lines and the batch; shared by evaluation, detection and
training's dynamic lines."""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
import torch.nn.functional as F

from elsd_core.geometry.lines import cal_to_segments
from elsd_core.model.config import DecodeConfig

# Sub-pixel offsets are clamped to this many head pixels (reg_radius 1 trains up to 1.5).
OFFSET_LIMIT = 1.5


def ncs_score(mid_logits: torch.Tensor, cen_logits: torch.Tensor | None, power: float = 0.5) -> torch.Tensor:
    """Non-centerness suppression: P = sigmoid(mid) * sigmoid(cen) ** power. (B,1,H,W) -> same.
    ``cen_logits`` may be None when ``power`` is 0."""
    p = torch.sigmoid(mid_logits)
    if power:
        if cen_logits is None:
            raise ValueError(
                "NCS (centerness_power > 0) needs the centerness map, but the "
                "network was fused without its centerness head"
            )
        p = p * torch.sigmoid(cen_logits).pow(power)
    return p


def max_filter(x: torch.Tensor, kernel: int = 3) -> torch.Tensor:
    """Maximum over each kernel x kernel window (odd kernel, borders padded with -inf):
    exactly ``F.max_pool2d(x, kernel, 1, kernel // 2)``, computed separably with shifted
    maxima, which is several times faster than max_pool2d's stride-1 CPU kernel.
    (B, C, H, W) -> same."""
    r = kernel // 2
    if kernel % 2 == 0 or kernel < 1:
        raise ValueError(f"NMS kernel must be odd and positive, got {kernel}")
    h, w = x.shape[-2:]
    padded = F.pad(x, (r, r, r, r), value=float("-inf"))
    rows = padded[..., :, :w]
    for dx in range(1, kernel):
        rows = torch.maximum(rows, padded[..., :, dx : dx + w])
    out = rows[..., :h, :]
    for dy in range(1, kernel):
        out = torch.maximum(out, rows[..., dy : dy + h, :])
    return out


def nms(score: torch.Tensor, kernel: int = 3) -> torch.Tensor:
    """Keep only local maxima of ``score`` (B, 1, H, W) in a kernel x kernel window."""
    return score * (score == max_filter(score, kernel))


def line_nms(
    score: torch.Tensor, maps: dict[str, torch.Tensor], distance: float, angle_deg: float = 10.0
) -> torch.Tensor:
    """Line NMS on the dense maps (not in the paper): zero the score of every pixel whose
    decoded segment lies on the line of a better-scored 8-neighbour's segment: directions
    within ``angle_deg`` and the neighbour's midpoint within ``distance`` head pixels of
    the pixel's line (measured along its normal). The dense regression targets train the
    3x3 block around a midpoint to decode its segment, so such near-copies are common,
    while a max-pooling NMS also removes *different* segments whose midpoints are
    neighbours (parallel edges, crossings, short segments side by side).

    Ties go to the neighbour earlier in raster order. (B, 1, H, W) -> (B, 1, H, W).
    """
    h, w = score.shape[-2:]
    ys, xs = torch.meshgrid(
        torch.arange(h, device=score.device, dtype=score.dtype),
        torch.arange(w, device=score.device, dtype=score.dtype),
        indexing="ij",
    )
    offset = maps["offset"].clamp(-OFFSET_LIMIT, OFFSET_LIMIT).to(score.dtype)
    theta = maps["angle"][:, 0].to(score.dtype) * math.pi
    # Per pixel: midpoint (cx, cy) and direction (ux, uy).
    geo = torch.stack([xs + offset[:, 0], ys + offset[:, 1], torch.cos(theta), torch.sin(theta)], 1)  # (B, 4, H, W)
    geo_pad = F.pad(geo, (1, 1, 1, 1))
    score_pad = F.pad(score, (1, 1, 1, 1), value=float("-inf"))
    cx, cy, ux, uy = geo.unbind(1)
    min_cos = math.cos(math.radians(angle_deg))
    suppressed = torch.zeros_like(score[:, 0], dtype=torch.bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy == 0 and dx == 0:
                continue
            n_geo = geo_pad[:, :, 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
            n_score = score_pad[:, 0, 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
            parallel = (ux * n_geo[:, 2] + uy * n_geo[:, 3]).abs() >= min_cos
            across = ((n_geo[:, 0] - cx) * -uy + (n_geo[:, 1] - cy) * ux).abs() < distance
            earlier = dy < 0 or (dy == 0 and dx < 0)
            better = (n_score > score[:, 0]) | ((n_score == score[:, 0]) & earlier)
            suppressed |= better & parallel & across
    return score * ~suppressed[:, None]


def gather_maps(
    maps: dict[str, torch.Tensor], index: torch.Tensor, names: tuple[str, ...] = ("offset", "angle", "length")
) -> dict[str, torch.Tensor]:
    """The dense maps ``names`` (each (B, C, H, W)) at flat pixel indices (B, K) ->
    each (B, C, K)."""
    out = {}
    for name in names:
        m = maps[name].flatten(2)
        out[name] = m.gather(2, index[:, None].expand(-1, m.shape[1], -1))
    return out


def decode(
    maps: dict[str, torch.Tensor],
    cfg: DecodeConfig = DecodeConfig(),
    length_norm: float = 0.0,
    at_index: Callable[[torch.Tensor], dict[str, torch.Tensor]] | None = None,
) -> dict[str, torch.Tensor]:
    """Segments from a batch of dense maps (the keys of ``ELSD.forward``).

    ``length_norm``: head pixels per unit of the length map (``ModelConfig.length_norm``);
    0 = the longer side of the maps. ``at_index``: for maps without the regression maps
    (``ELSD.forward(..., dense_regression=False)``), a function from the midpoints' flat
    indices (B, K) to ``offset``, ``angle`` and ``length`` there, each (B, C, K)
    (``functools.partial(net.regression_at, maps)``); default: :func:`gather_maps`.

    Returns a dict of padded tensors, K = min(cfg.max_lines, H*W):
        ``lines`` (B, K, 2, 2) in head-map pixels, ``scores`` (B, K) descending,
        ``valid`` (B, K) bool (score > threshold and length >= min_length),
        ``index`` (B, K) flat index of each midpoint pixel.
    """
    score = ncs_score(maps["mid_logits"], maps.get("cen_logits"), cfg.centerness_power)
    if cfg.line_nms > 0:
        score = line_nms(score, maps, cfg.line_nms, cfg.line_nms_angle)
    score = nms(score, cfg.nms_kernel)
    _b, _, h, w = score.shape
    k = min(cfg.max_lines, h * w)
    scores, index = score.flatten(1).topk(k, dim=1)

    peaks = gather_maps(maps, index) if at_index is None else at_index(index)
    offset = peaks["offset"].transpose(1, 2)  # (B, K, 2)
    centers = torch.stack([(index % w).to(score.dtype), (index // w).to(score.dtype)], -1)
    centers = centers + offset.clamp(-OFFSET_LIMIT, OFFSET_LIMIT)
    angles = peaks["angle"][:, 0] * math.pi
    lengths = peaks["length"][:, 0] * (length_norm or max(h, w))
    lines = cal_to_segments(centers, angles, lengths)
    valid = (scores > cfg.threshold) & (lengths >= cfg.min_length)
    return {"lines": lines, "scores": scores, "valid": valid, "index": index}


def split_valid(decoded: dict[str, torch.Tensor]) -> list[dict[str, torch.Tensor]]:
    """Per-image dicts with ``lines`` (N_b, 2, 2) and ``scores`` (N_b,) of valid segments."""
    return [
        {"lines": lines[v], "scores": scores[v]}
        for lines, scores, v in zip(decoded["lines"], decoded["scores"], decoded["valid"])
    ]
