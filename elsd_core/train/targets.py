"""Ground-truth segments -> dense training maps at the head resolution (paper Sec. 3.5).

All maps are for one image, numpy float32, in head-map coordinates (pixel centres at
integers). ``batch_targets`` stacks them into torch tensors for a batch.
"""

from __future__ import annotations

import math

import numpy as np

from elsd_core.geometry.lines import clip_segments, rescale_segments, segments_to_cal


def make_targets(
    lines: np.ndarray, size: int | tuple[int, int], sigma: float = 1.0, reg_radius: int = 0, line_angles: bool = False
) -> dict:
    """Training targets of one image.

    Args:
        lines: (N, 2, 2) GT segments in head-map coordinates.
        size: head map side, or (width, height).
        sigma: std of the Gaussian on the four pixels around each midpoint.
        reg_radius: 0 = regression targets at the midpoint pixel only (the paper); r > 0
            also writes them on the (2r+1)^2 pixels around it (offsets relative to each
            pixel), so a peak one pixel off still decodes the right segment.
        line_angles: also write each line's angle on every pixel it crosses (``line_mask``),
            an auxiliary dense orientation target.
    Returns:
        dict of numpy arrays, H x W = head size:
        ``mid`` (H, W) midpoint confidence in [0, 1], 1 at the pixel nearest each midpoint;
        ``cen`` (H, W) line-centerness (Eq. 2), max over overlapping lines;
        ``angle`` (H, W) theta / pi in [0, 1); ``length`` (H, W) rho / max(W, H);
        ``offset`` (2, H, W) sub-pixel midpoint minus pixel, in head pixels;
        ``mask`` (H, W) bool, where the regression losses apply (the mid == 1 pixels, and
        their neighbours when ``reg_radius`` > 0);
        ``line_mask`` (H, W) bool, on-line pixels carrying an angle target (all False
        unless ``line_angles``);
        ``num_lines`` int.
    """
    w, h = (size, size) if isinstance(size, int) else size
    lines = np.asarray(lines, np.float32).reshape(-1, 2, 2)
    lines, _ = clip_segments(lines, (w, h), min_length=1e-3)
    mid = np.zeros((h, w), np.float32)
    cen = np.zeros((h, w), np.float32)
    angle = np.zeros((h, w), np.float32)
    length = np.zeros((h, w), np.float32)
    offset = np.zeros((2, h, w), np.float32)
    mask = np.zeros((h, w), bool)
    line_mask = np.zeros((h, w), bool)
    out = dict(
        mid=mid,
        cen=cen,
        angle=angle,
        length=length,
        offset=offset,
        mask=mask,
        line_mask=line_mask,
        num_lines=len(lines),
    )
    if len(lines) == 0:
        return out

    centers, angles, lengths = segments_to_cal(lines.astype(np.float64))
    _draw_centerness(cen, lines.astype(np.float64))
    ix, iy = _draw_midpoints(mid, centers, sigma)

    # Regression targets. Writes go from the weakest claim to the strongest, later ones
    # winning a shared pixel: line pixels, then midpoint neighbours, then the midpoint
    # pixels themselves; within each, longer lines last.
    order = np.argsort(lengths, kind="stable")
    ix, iy, c = ix[order], iy[order], centers[order]
    a, rho = angles[order] / math.pi, lengths[order] / max(w, h)
    if line_angles:
        _draw_line_angles(angle, line_mask, lines[order].astype(np.float64), a)
    shifts = [
        (dx, dy)
        for dy in range(-reg_radius, reg_radius + 1)
        for dx in range(-reg_radius, reg_radius + 1)
        if (dx, dy) != (0, 0)
    ]
    for dx, dy in shifts + [(0, 0)]:
        px, py = ix + dx, iy + dy
        ok = (px >= 0) & (px < w) & (py >= 0) & (py < h)
        px, py = px[ok], py[ok]
        angle[py, px] = a[ok]
        length[py, px] = rho[ok]
        offset[0, py, px] = c[ok, 0] - px
        offset[1, py, px] = c[ok, 1] - py
        mask[py, px] = True
    if line_angles:
        line_mask |= mask
    cen[iy, ix] = 1.0  # the pixel of the midpoint itself is fully central
    return out


def _draw_midpoints(mid: np.ndarray, centers: np.ndarray, sigma: float):
    """Max-merge a max-normalised Gaussian on the 4 floor/ceil pixels of each centre.

    Exactly one pixel per line gets confidence 1 (ties, e.g. a centre at x = 10.5, go to
    the first of the floor/ceil candidates); the others stay below 1, so each line has one
    focal-loss positive and one pixel of regression targets. Returns that pixel (ix, iy).
    """
    h, w = mid.shape
    fx = np.clip(np.floor(centers[:, 0]), 0, w - 1)
    fy = np.clip(np.floor(centers[:, 1]), 0, h - 1)
    cand_x = np.stack([fx, fx + 1, fx, fx + 1], 1)  # (N, 4)
    cand_y = np.stack([fy, fy, fy + 1, fy + 1], 1)
    inside = (cand_x < w) & (cand_y < h)
    d2 = (cand_x - centers[:, :1]) ** 2 + (cand_y - centers[:, 1:]) ** 2
    g = np.where(inside, np.exp(-d2 / (2 * sigma**2)), 0.0)
    best = g.argmax(1)
    g = np.minimum(g / g.max(1, keepdims=True), 1 - 1e-3)
    rows = np.arange(len(centers))
    g[rows, best] = 1.0
    np.maximum.at(mid, (cand_y[inside].astype(np.int64), cand_x[inside].astype(np.int64)), g[inside].astype(np.float32))
    return cand_x[rows, best].astype(np.int64), cand_y[rows, best].astype(np.int64)


def _line_pixels(lines: np.ndarray, shape: tuple[int, int]):
    """Two samples per pixel along every segment, rounded to pixels inside the map.
    Returns (line index, t in [0, 1], ix, iy) of the kept samples, in line order."""
    h, w = shape
    lengths = np.linalg.norm(lines[:, 1] - lines[:, 0], axis=-1)
    counts = np.ceil(lengths * 2).astype(np.int64) + 2  # two samples per pixel
    line_idx = np.repeat(np.arange(len(lines)), counts)
    starts = np.cumsum(counts) - counts
    t = (np.arange(counts.sum()) - starts[line_idx]) / (counts[line_idx] - 1)
    pts = lines[line_idx, 0] * (1 - t)[:, None] + lines[line_idx, 1] * t[:, None]
    ix, iy = np.rint(pts[:, 0]).astype(np.int64), np.rint(pts[:, 1]).astype(np.int64)
    ok = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    return line_idx[ok], t[ok], ix[ok], iy[ok]


def _draw_centerness(cen: np.ndarray, lines: np.ndarray) -> None:
    """Rasterise sqrt(min(d1, d2) / max(d1, d2)) along every segment (Eq. 2)."""
    _, t, ix, iy = _line_pixels(lines, cen.shape)
    value = np.sqrt(np.minimum(t, 1 - t) / np.maximum(np.maximum(t, 1 - t), 1e-12))
    np.maximum.at(cen, (iy, ix), value.astype(np.float32))


def _draw_line_angles(angle: np.ndarray, line_mask: np.ndarray, lines: np.ndarray, values: np.ndarray) -> None:
    """Write ``values[i]`` (theta / pi) on every pixel segment i crosses; later lines win
    (fancy assignment with repeated indices keeps the last write)."""
    line_idx, _, ix, iy = _line_pixels(lines, angle.shape)
    angle[iy, ix] = values[line_idx]
    line_mask[iy, ix] = True


def targets_for_image(
    lines: np.ndarray,
    image_size: tuple[int, int],
    head_size: int,
    sigma: float = 1.0,
    reg_radius: int = 0,
    line_angles: bool = False,
) -> dict:
    """``make_targets`` for GT given in image pixels of an image of size (w, h)."""
    head = rescale_segments(np.asarray(lines, np.float32).reshape(-1, 2, 2), image_size, (head_size, head_size))
    return make_targets(head, head_size, sigma, reg_radius, line_angles)


def batch_targets(targets: list[dict]):
    """Stack per-image targets into torch tensors: ``mid``, ``cen``, ``angle``, ``length``,
    ``mask``, ``line_mask`` (B, 1, H, W); ``offset`` (B, 2, H, W); ``num_lines`` (B,)."""
    import torch

    out = {}
    for key in ("mid", "cen", "angle", "length", "mask", "line_mask"):
        out[key] = torch.from_numpy(np.stack([t[key] for t in targets]))[:, None]
    out["offset"] = torch.from_numpy(np.stack([t["offset"] for t in targets]))
    out["num_lines"] = torch.tensor([t["num_lines"] for t in targets])
    return out


def targets_as_maps(targets: dict, eps: float = 1e-6) -> dict:
    """The network output a perfect model would give for these targets (one image):
    torch maps shaped like ``ELSD.forward``'s, batch of 1. Used to test decoding and
    losses against ground truth."""
    import torch

    def logit(p: np.ndarray) -> torch.Tensor:
        p = np.clip(p, eps, 1 - eps)
        return torch.from_numpy(np.log(p / (1 - p)).astype(np.float32))[None, None]

    return {
        "mid_logits": logit(targets["mid"]),
        "cen_logits": logit(targets["cen"]),
        "angle": torch.from_numpy(targets["angle"])[None, None],
        "length": torch.from_numpy(targets["length"])[None, None],
        "offset": torch.from_numpy(targets["offset"])[None],
    }
