"""Curved clutter: a training augmentation against line detections on natural texture.

Every edge of a synthetic scene is straight, so a network trained on them learns that any
edge is a line; on real photographs it then fires all over foliage, flowers and food
(docs/model-card.md, "Curved clutter"). This augmentation pastes shapes whose outlines are
curved, never straight, over a training image, and cuts the ground-truth lines they hide:

- *blobs*: filled star-convex shapes, radius r(phi) = r0 (1 + sum_k a_k cos(k phi + p_k))
  for k = 2..5, in a random colour modulated by fractal noise;
- *foliage*: clusters of small ellipses (leaves, petals) of similar colours.

Shapes are drawn anti-aliased and then softened a little, so their outlines look like
photographed ones. A ground-truth line loses the parts that lie under a shape (opacity
above one half); the visible pieces of at least ``min_length`` pixels remain.
"""

from __future__ import annotations

import cv2
import numpy as np

from elsd_core.data.synthetic.textures import noise_tile


def blob_outlines(centers: np.ndarray, radii: np.ndarray, rng: np.random.Generator, vertices: int = 64) -> np.ndarray:
    """Smooth star-convex closed outlines, one per centre. centers (K, 2), radii (K,) ->
    (K, vertices, 2) float32 xy."""
    centers, radii = np.asarray(centers, np.float64).reshape(-1, 2), np.asarray(radii).ravel()
    k = np.arange(2, 6)
    phi = np.linspace(0, 2 * np.pi, vertices, endpoint=False)
    amp = rng.uniform(0, 1, (len(radii), len(k))) * 0.7 / k  # (K, 4)
    phase = rng.uniform(0, 2 * np.pi, (len(radii), len(k)))
    r = 1 + (amp[:, :, None] * np.cos(k[None, :, None] * phi + phase[:, :, None])).sum(1)
    r = radii[:, None] * np.clip(r, 0.3, None)  # (K, V)
    squash = rng.uniform(0.5, 1.0, (len(radii), 1))
    x = centers[:, :1] + r * np.cos(phi)
    y = centers[:, 1:] + r * np.sin(phi) * squash
    return np.stack([x, y], -1).astype(np.float32)


def _fill(mask: np.ndarray, outline: np.ndarray) -> None:
    """Anti-aliased fill of a closed outline (xy float) into a uint8 mask, in place."""
    pts = np.round(outline * 16).astype(np.int32)[None]  # 4 fractional bits
    cv2.fillPoly(mask, pts, 255, cv2.LINE_AA, shift=4)


def _paint(image: np.ndarray, alpha: np.ndarray, colors: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Blend a noise-modulated colour image ``colors`` (HxWx3) into ``image`` (float32
    HxWx3) with ``alpha`` (HxW in [0, 1])."""
    h, w = alpha.shape
    tile = noise_tile()
    ox, oy = rng.integers(0, tile.shape[0], 2)
    reps = (-(-h // tile.shape[0]) + 1, -(-w // tile.shape[1]) + 1)
    tex = np.tile(tile, reps)[oy : oy + h, ox : ox + w]
    shade = 1.0 + rng.uniform(0.1, 0.5) * tex[..., None]
    fill = np.clip(colors.astype(np.float32) * shade, 0, 255)
    a = alpha[..., None]
    return image * (1 - a) + fill * a


def add_clutter(
    image: np.ndarray, lines: np.ndarray, rng: np.random.Generator, max_shapes: int = 12, min_length: float = 4.0
) -> tuple[np.ndarray, np.ndarray]:
    """Paste curved shapes over an image and cut the lines they hide (module docstring).

    Args:
        image: (S, S, 3) uint8 RGB; lines: (N, 2, 2) float32 xy in its pixels.
        max_shapes: at most this many blobs or foliage clusters (at least one).
        min_length: visible pieces shorter than this (pixels) are dropped.
    Returns:
        ``(image (S, S, 3) uint8, lines (M, 2, 2) float32)``.
    """
    h, w = image.shape[:2]
    side = min(h, w)
    out = image.astype(np.float32)
    hidden = np.zeros((h, w), np.float32)
    for _ in range(int(rng.integers(1, max_shapes + 1))):
        center = np.array([rng.uniform(0, w), rng.uniform(0, h)])
        color = rng.uniform(0, 255, 3)
        if rng.random() < 0.5:
            outlines = blob_outlines(center, side * rng.uniform(0.02, 0.15), rng)
            colors = [color]
        else:  # foliage: a cluster of small ellipses, each a shade of the cluster's colour
            spread = side * rng.uniform(0.02, 0.1)
            n = int(rng.integers(10, 60))
            outlines = blob_outlines(
                center + rng.normal(0, spread, (n, 2)), side * rng.uniform(0.008, 0.03, n), rng, vertices=16
            )
            colors = [np.clip(color * rng.uniform(0.5, 1.3) + rng.normal(0, 20, 3), 0, 255) for _ in range(n)]
        # Work in the shape's bounding box (plus the blur's reach), clipped to the image.
        pts = outlines.reshape(-1, 2)
        x0, y0 = np.maximum(np.floor(pts.min(0)).astype(int) - 3, 0)
        x1, y1 = np.minimum(np.ceil(pts.max(0)).astype(int) + 4, [w, h])
        if x1 <= x0 or y1 <= y0:
            continue
        offset = np.array([x0, y0], np.float32)
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        canvas = np.zeros((y1 - y0, x1 - x0, 3), np.uint8)
        for outline, c in zip(outlines, colors):
            _fill(mask, outline - offset)
            poly = np.round((outline - offset) * 16).astype(np.int32)[None]
            cv2.fillPoly(canvas, poly, np.asarray(c).tolist(), cv2.LINE_8, shift=4)
        alpha = cv2.GaussianBlur(mask.astype(np.float32) / 255.0, (0, 0), rng.uniform(0.3, 1.0))
        out[y0:y1, x0:x1] = _paint(out[y0:y1, x0:x1], alpha, canvas, rng)
        hidden[y0:y1, x0:x1] = np.maximum(hidden[y0:y1, x0:x1], alpha)
    return np.clip(out, 0, 255).astype(np.uint8), visible_parts(lines, hidden > 0.5, min_length)


def visible_parts(lines: np.ndarray, hidden: np.ndarray, min_length: float = 4.0) -> np.ndarray:
    """The pieces of segments outside a mask, sampled twice per pixel along each segment.

    Args:
        lines: (N, 2, 2) xy; hidden: (H, W) bool, True where the lines are hidden.
        min_length: pieces shorter than this are dropped.
    Returns:
        (M, 2, 2) float32, in the order of ``lines``; a segment entirely visible is
        returned unchanged.
    """
    lines = np.asarray(lines, np.float32).reshape(-1, 2, 2)
    if len(lines) == 0:
        return lines
    h, w = hidden.shape
    p, d = lines[:, 0], lines[:, 1] - lines[:, 0]
    counts = np.maximum(2, np.ceil(np.linalg.norm(d, axis=1) * 2).astype(int) + 1)
    seg = np.repeat(np.arange(len(lines)), counts)  # segment of every sample
    first = np.cumsum(counts) - counts
    t = (np.arange(len(seg)) - first[seg]) / (counts[seg] - 1)
    pts = p[seg] + t[:, None] * d[seg]
    xi = np.clip(np.round(pts[:, 0]).astype(int), 0, w - 1)
    yi = np.clip(np.round(pts[:, 1]).astype(int), 0, h - 1)
    vis = ~hidden[yi, xi]
    # Runs of visible samples that stay within one segment.
    starts = vis & np.concatenate([[True], ~vis[:-1] | (seg[1:] != seg[:-1])])
    ends = vis & np.concatenate([~vis[1:] | (seg[1:] != seg[:-1]), [True]])
    a, b = np.flatnonzero(starts), np.flatnonzero(ends)
    pieces = np.stack([pts[a], pts[b]], 1).astype(np.float32)
    whole = (a == first[seg[a]]) & (b == first[seg[a]] + counts[seg[a]] - 1)
    pieces[whole] = lines[seg[a][whole]]  # exactly as given
    keep = np.linalg.norm(pieces[:, 1] - pieces[:, 0], axis=1) >= min_length
    return pieces[keep | whole].reshape(-1, 2, 2)
