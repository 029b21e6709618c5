"""Refinement of detected segments against the image gradient, in original pixels.

The network predicts each segment on a head map of 128x128 for a 256x256 input: one head
pixel is 4 image pixels of a 512x512 image, and the regressed length is often off by
more. Classical detectors (LSD) are precise there, because they follow the gradient. This
step keeps the network's decision of *which* segments exist and moves each one onto the
edge that supports it:

1. **Position and angle.** At ``samples`` points spread over the inner 80 % of the
   segment, the response ``|grad I . n|`` (n the segment's normal) is sampled at offsets
   ``-radius..radius`` along n; each point moves to its strongest response (sub-pixel by
   a parabola). A weighted total-least-squares line through the points that agree with
   their median offset replaces the segment's line, if it turns by at most
   ``max_turn_deg``; the endpoints are projected onto it.
2. **Endpoints.** Along the (new) line, at ``end_samples`` points spread over
   ``extend`` x length (at least ``min_extend`` px) on both sides of each endpoint (so
   the spacing grows with the length, as the tolerance of sAP), a sample is *supported*
   when its response (the maximum over the line and one pixel to either side) reaches
   ``support`` x the median response of the segment's interior. Walking outwards from the
   innermost supported sample, the endpoint becomes the last supported sample before a
   run of ``gap`` unsupported ones.

3. **Duplicates.** Two predictions often land on the same edge once refined; a segment
   whose two endpoints both lie within ``duplicate_distance`` px of a higher-scored
   segment's endpoints is dropped (:func:`suppress_duplicates`).

Scores are unchanged. Vectorised over segments with OpenCV bilinear sampling; measured
cost and effect on sAP in docs/model-card.md.
"""
from __future__ import annotations

import cv2
import numpy as np

from elsd_core.config import RefineConfig


def image_gradients(image: np.ndarray) -> np.ndarray:
    """3x3 Sobel gradient of the grey image (``cv2.spatialGradient``).
    (H, W[, 3]) uint8 RGB -> (H, W, 2) int16 (d/dx, d/dy)."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    return cv2.merge(list(cv2.spatialGradient(np.ascontiguousarray(gray, np.uint8))))


def sample_bilinear(image: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Bilinear samples of a (H, W[, C]) image at (..., 2) xy points; 0 outside.
    Returns (...[, C]) float32 (rounded to the image's type first, as cv2.remap does)."""
    shape = points.shape[:-1] + image.shape[2:]
    p = points.reshape(-1, 2).astype(np.float32)
    m, width = len(p), 1024  # cv2.remap maps must be narrower than 32767 pixels
    p = np.concatenate([p, np.zeros(((-m) % width, 2), np.float32)]).reshape(-1, width, 2)
    out = cv2.remap(image, p, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                    borderValue=0)
    return out.reshape((-1,) + image.shape[2:])[:m].reshape(shape).astype(np.float32)


def normal_response(grads: np.ndarray, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """``|grad I . n|`` at (..., 2) points, with normals (..., 2) broadcast to them.
    ``grads``: (H, W, 2) from :func:`image_gradients`. Returns (...) float32."""
    normals = normals.astype(np.float32)
    g = sample_bilinear(grads, points)
    return np.abs(g[..., 0] * normals[..., 0] + g[..., 1] * normals[..., 1])


def _frames(lines: np.ndarray):
    """(N, 2, 2) -> lengths (N,), unit directions (N, 2), unit normals (N, 2)."""
    v = lines[:, 1] - lines[:, 0]
    length = np.linalg.norm(v, axis=1)
    d = v / np.maximum(length, 1e-9)[:, None]
    return length, d, np.stack([-d[:, 1], d[:, 0]], 1)


def refine_position(lines: np.ndarray, grads, cfg: RefineConfig) -> np.ndarray:
    """Step 1 of the module docstring. (N, 2, 2) float32 -> (N, 2, 2) float32."""
    p0, p1 = lines[:, 0], lines[:, 1]
    _, d, n = _frames(lines)
    t = np.linspace(0.1, 0.9, cfg.samples, dtype=np.float32)
    pts = p0[:, None] + t[None, :, None] * (p1 - p0)[:, None]  # (N, M, 2)
    offsets = np.arange(-cfg.radius, cfg.radius + 1e-6, cfg.radius_step, dtype=np.float32)
    probe = pts[:, :, None] + offsets[None, None, :, None] * n[:, None, None]  # (N, M, K, 2)
    resp = normal_response(grads, probe, n[:, None, None])  # (N, M, K)
    k = resp.argmax(2)
    weight = np.take_along_axis(resp, k[..., None], 2)[..., 0]  # (N, M)
    # Sub-pixel peak: a parabola through the best offset and its two neighbours.
    kc = np.clip(k, 1, len(offsets) - 2)
    a, b, c = (np.take_along_axis(resp, (kc + s)[..., None], 2)[..., 0] for s in (-1, 0, 1))
    curv = a - 2 * b + c
    inner = (k == kc) & (curv < -1e-6)
    sub = np.where(inner, 0.5 * (a - c) / np.where(inner, curv, -1.0), 0.0)
    shift = offsets[k] + np.clip(sub, -0.5, 0.5) * cfg.radius_step  # (N, M)
    # Points that agree with the segment's median offset and have some edge response.
    agree = np.abs(shift - np.median(shift, 1, keepdims=True)) <= 1.0
    strong = weight > 0.3 * np.median(weight, 1, keepdims=True)
    w = np.where(agree & strong, weight, 0.0)  # (N, M)
    q = pts + shift[..., None] * n[:, None]  # (N, M, 2)
    wsum = w.sum(1)
    ok = ((agree & strong).sum(1) >= max(3, cfg.samples // 3)) & (wsum > 0)
    wn = w / np.maximum(wsum, 1e-12)[:, None]
    centre = (q * wn[..., None]).sum(1)  # (N, 2)
    r = q - centre[:, None]
    cxx = (wn * r[..., 0] ** 2).sum(1)
    cyy = (wn * r[..., 1] ** 2).sum(1)
    cxy = (wn * r[..., 0] * r[..., 1]).sum(1)
    theta = 0.5 * np.arctan2(2 * cxy, cxx - cyy)  # principal axis of the weighted points
    new_d = np.stack([np.cos(theta), np.sin(theta)], 1)
    new_d *= np.sign((new_d * d).sum(1, keepdims=True) + 1e-12)
    ok &= (new_d * d).sum(1) >= np.cos(np.deg2rad(cfg.max_turn_deg))
    t0 = ((p0 - centre) * new_d).sum(1, keepdims=True)
    t1 = ((p1 - centre) * new_d).sum(1, keepdims=True)
    moved = np.stack([centre + t0 * new_d, centre + t1 * new_d], 1)
    return np.where(ok[:, None, None], moved, lines)


def _last_supported(ok: np.ndarray, gap: int) -> np.ndarray:
    """Per row of ``ok`` (N, S) bool: the index of the last True before the first run of
    ``gap`` Falses that follows the row's first True (the row's last True if no such
    run); -1 for rows without any True."""
    n, s = ok.shape
    first = np.where(ok.any(1), ok.argmax(1), s)
    misses = np.concatenate([np.zeros((n, 1), np.int64), np.cumsum(~ok, 1)], 1)
    if s >= gap:
        run = (misses[:, gap:] - misses[:, :-gap]) == gap  # (N, S - gap + 1): window at j
        run &= np.arange(s - gap + 1)[None] > first[:, None]
        has_run = run.any(1)
        brk = np.where(has_run, run.argmax(1), s)
    else:
        has_run, brk = np.zeros(n, bool), np.full(n, s)
    last_true = s - 1 - ok[:, ::-1].argmax(1)
    out = np.where(has_run, brk - 1, last_true)
    return np.where(first < s, out, -1)


def refine_endpoints(lines: np.ndarray, grads, cfg: RefineConfig) -> np.ndarray:
    """Step 2 of the module docstring. (N, 2, 2) float32 -> (N, 2, 2) float32."""
    length, d, n = _frames(lines)
    across = np.array([-cfg.band, 0.0, cfg.band] if cfg.band > 0 else [0.0], np.float32)
    # Interior reference: median response over the inner 60 % of each segment.
    t = np.linspace(0.2, 0.8, 16, dtype=np.float32)
    inner = lines[:, None, 0] + t[None, :, None] * (lines[:, 1] - lines[:, 0])[:, None]
    probe = inner[:, :, None] + across[None, None, :, None] * n[:, None, None]
    ref = np.median(normal_response(grads, probe, n[:, None, None]).max(2), 1)  # (N,)
    reach = np.maximum(cfg.min_extend, cfg.extend * length)  # (N,) px on each side
    # s: signed distance from the endpoint, outwards positive, from -reach to +reach.
    s = np.linspace(-1.0, 1.0, cfg.end_samples, dtype=np.float32)[None] * reach[:, None]
    out = lines.copy()
    for end, sign in ((0, -1.0), (1, 1.0)):
        pts = lines[:, end, None] + (sign * s)[..., None] * d[:, None]  # (N, S, 2)
        probe = pts[:, :, None] + across[None, None, :, None] * n[:, None, None]
        resp = normal_response(grads, probe, n[:, None, None]).max(2)  # (N, S)
        ok = (resp >= cfg.support * ref[:, None]) & (ref[:, None] > 0)
        j = _last_supported(ok, cfg.gap)
        moved = np.where(j >= 0, s[np.arange(len(s)), np.maximum(j, 0)], 0.0)
        out[:, end] = lines[:, end] + (sign * moved)[:, None] * d
    return out


def refine_segments(image: np.ndarray, lines: np.ndarray, cfg: RefineConfig = RefineConfig(),
                    grads=None) -> np.ndarray:
    """Move segments onto the image edges that support them (module docstring).

    Args:
        image: (H, W, 3) uint8 RGB or (H, W) grey, in the segments' pixel frame.
        lines: (N, 2, 2) xy segments.
        grads: precomputed :func:`image_gradients` of ``image`` (optional).
    Returns:
        (N, 2, 2) float32 refined segments, same order (not clipped to the image).
    """
    lines = np.asarray(lines, np.float32).reshape(-1, 2, 2)
    if len(lines) == 0:
        return lines.astype(np.float32)
    grads = grads if grads is not None else image_gradients(image)
    for _ in range(cfg.passes):
        lines = refine_endpoints(refine_position(lines, grads, cfg), grads, cfg)
    return lines.astype(np.float32)


def suppress_duplicates(lines: np.ndarray, distance: float) -> np.ndarray:
    """Keep-mask of segments that do not duplicate a higher-ranked one.

    Args:
        lines: (N, 2, 2) segments, in descending score order.
        distance: a segment is a duplicate of an earlier one when both its endpoints lie
            within this distance of that segment's endpoints (either order).
    Returns:
        (N,) bool, True for the segments to keep (the first one always).
    """
    lines = np.asarray(lines, np.float32).reshape(-1, 2, 2)
    n = len(lines)
    if n < 2 or distance <= 0:
        return np.ones(n, bool)
    p, q = lines[:, 0], lines[:, 1]

    def sq(u: np.ndarray, v: np.ndarray) -> np.ndarray:  # (N, 2), (N, 2) -> (N, N)
        return (u[:, None, 0] - v[None, :, 0]) ** 2 + (u[:, None, 1] - v[None, :, 1]) ** 2

    same = np.maximum(sq(p, p), sq(q, q))  # the farther endpoint pair decides
    swapped = np.maximum(sq(p, q), sq(q, p))
    close = np.minimum(same, swapped) < distance ** 2  # (N, N)
    earlier = np.tri(n, k=-1, dtype=bool)  # [i, j]: j ranks above i
    return ~(close & earlier).any(1)
