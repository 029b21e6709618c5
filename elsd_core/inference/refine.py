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
   when its response (the maximum over the line and ``band`` px to either side) reaches
   ``support`` x the median response of the segment's interior and, when ``align_deg`` >
   0, its gradient points within ``align_deg`` of the segment's normal (as LSD's region
   growing asks; without it a faint segment grows across texture). Walking outwards from the
   innermost supported sample, the endpoint becomes the last supported sample before a
   run of ``gap`` unsupported ones.

3. **Duplicates.** Two predictions often land on the same edge once refined; a segment
   whose two endpoints both lie within ``duplicate_distance`` px of a higher-scored
   segment's endpoints is dropped (:func:`suppress_duplicates`).

Steps 1 and 2 run ``passes`` times (:func:`refine_passes`): a short piece of a long edge
grows by up to ``extend`` x its length per pass and is refitted on its longer support;
segments that have settled are not refined again, and duplicates are dropped between
passes. On real photos more passes make the lines both more accurate and more repeatable
(docs/model-card.md).

Images larger than ``max_side`` are refined reduced to it (the distances above are meant
at that scale) and the segments mapped back. Scores are unchanged. Vectorised over
segments with OpenCV bilinear sampling; measured cost and effect on sAP in
docs/model-card.md. Collinear pieces are then merged when ``merge_gap`` > 0
(:mod:`elsd_core.inference.collinear`).
"""
from __future__ import annotations

import threading
from contextlib import contextmanager

import cv2
import numpy as np

from elsd_core.model.config import RefineConfig
from elsd_core.geometry.lines import clip_segments, rescale_segments


def image_gradients(image: np.ndarray) -> np.ndarray:
    """3x3 Sobel gradient of the grey image (``cv2.spatialGradient``), one contiguous
    float32 plane per direction (``cv2.remap`` samples single-channel float32 images
    several times faster than an interleaved int16 pair).
    (H, W[, 3]) uint8 RGB -> (2, H, W) float32 (d/dx, d/dy)."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    gx, gy = cv2.spatialGradient(np.ascontiguousarray(gray, np.uint8))
    out = np.empty((2,) + gx.shape, np.float32)  # (np.stack(...).astype is 5x slower)
    out[0], out[1] = gx, gy
    return out


MAX_MAP_WIDTH = 32767  # cv2.remap maps must be narrower than this


def sample_bilinear(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of a (H, W) float32 image at points with coordinates ``x``, ``y``
    (arrays of one shape); 0 outside. Returns x.shape float32."""
    if x.ndim >= 2 and 0 < x.shape[-1] < MAX_MAP_WIDTH:  # the last axis is the maps' width
        maps = [np.ascontiguousarray(c.reshape(-1, c.shape[-1]), np.float32) for c in (x, y)]
    else:
        width = 1024
        pad = (-x.size) % width
        maps = [np.concatenate([c.reshape(-1).astype(np.float32), np.zeros(pad, np.float32)])
                .reshape(-1, width) for c in (x, y)]
    out = cv2.remap(image, maps[0], maps[1], cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out.reshape(-1)[:x.size].reshape(x.shape)


def normal_response(grads: np.ndarray, x: np.ndarray, y: np.ndarray, nx: np.ndarray,
                    ny: np.ndarray, max_tan: float = 0.0) -> np.ndarray:
    """``|grad I . n|`` at the points (x, y), with unit normal components ``nx``, ``ny``
    broadcast to them; when ``max_tan`` > 0, 0 where the gradient points more than
    ``atan(max_tan)`` away from the normal (texture, another edge crossing): its component
    along the segment exceeds ``max_tan`` x the normal one. ``grads``: (2, H, W) from
    :func:`image_gradients`. Returns x.shape float32."""
    gx, gy = sample_bilinear(grads[0], x, y), sample_bilinear(grads[1], x, y)
    response = np.abs(gx * nx + gy * ny)
    if max_tan > 0:
        along = np.abs(gx * ny - gy * nx)
        response = np.where(along <= max_tan * response, response, 0.0)
    return response


# The functions below keep the segment index as the *last* axis of every array: NumPy's
# broadcasting is slow when the innermost axis is short (an xy pair), fast when it is long.

def _median0(x: np.ndarray) -> np.ndarray:
    """Median over the (short) first axis: (M, N) -> (N,); a sort beats np.median here."""
    x = np.sort(x, 0)
    m = len(x)
    return 0.5 * (x[(m - 1) // 2] + x[m // 2])


def _frames(lines: np.ndarray):
    """(N, 2, 2) -> lengths (N,), unit direction (dx, dy) and unit normal (nx, ny), each (N,)."""
    vx, vy = lines[:, 1, 0] - lines[:, 0, 0], lines[:, 1, 1] - lines[:, 0, 1]
    length = np.hypot(vx, vy)
    inv = 1.0 / np.maximum(length, 1e-9)
    dx, dy = vx * inv, vy * inv
    return length, dx, dy, -dy, dx


def refine_position(lines: np.ndarray, grads, cfg: RefineConfig) -> np.ndarray:
    """Step 1 of the module docstring. (N, 2, 2) float32 -> (N, 2, 2) float32."""
    x0, y0, x1, y1 = lines[:, 0, 0], lines[:, 0, 1], lines[:, 1, 0], lines[:, 1, 1]
    _, dx, dy, nx, ny = _frames(lines)
    t = np.linspace(0.1, 0.9, cfg.samples, dtype=np.float32)[:, None]  # (M, 1)
    px, py = x0 + t * (x1 - x0), y0 + t * (y1 - y0)  # (M, N)
    offsets = np.arange(-cfg.radius, cfg.radius + 1e-6, cfg.radius_step, dtype=np.float32)
    o = offsets[None, :, None]  # (1, K, 1)
    resp = normal_response(grads, px[:, None] + o * nx, py[:, None] + o * ny, nx, ny)  # (M, K, N)
    k = resp.argmax(1)  # (M, N)
    weight = np.take_along_axis(resp, k[:, None], 1)[:, 0]
    # Sub-pixel peak: a parabola through the best offset and its two neighbours.
    kc = np.clip(k, 1, len(offsets) - 2)
    a, b, c = (np.take_along_axis(resp, (kc + s)[:, None], 1)[:, 0] for s in (-1, 0, 1))
    curv = a - 2 * b + c
    inner = (k == kc) & (curv < -1e-6)
    sub = np.where(inner, 0.5 * (a - c) / np.where(inner, curv, -1.0), 0.0)
    shift = offsets[k] + np.clip(sub, -0.5, 0.5) * cfg.radius_step  # (M, N)
    # Points that agree with the segment's median offset and have some edge response.
    good = (np.abs(shift - _median0(shift)) <= 1.0) & (weight > 0.3 * _median0(weight))
    w = np.where(good, weight, 0.0)
    qx, qy = px + shift * nx, py + shift * ny  # (M, N)
    wsum = w.sum(0)
    ok = (good.sum(0) >= max(3, cfg.samples // 3)) & (wsum > 0)
    w = w / np.maximum(wsum, 1e-12)
    cx, cy = (qx * w).sum(0), (qy * w).sum(0)  # weighted centre (N,)
    rx, ry = qx - cx, qy - cy
    theta = 0.5 * np.arctan2(2 * (w * rx * ry).sum(0), (w * rx * rx).sum(0) - (w * ry * ry).sum(0))
    ex, ey = np.cos(theta), np.sin(theta)  # principal axis of the weighted points
    flip = np.where(ex * dx + ey * dy < 0, -1.0, 1.0)
    ex, ey = ex * flip, ey * flip
    ok &= ex * dx + ey * dy >= np.cos(np.deg2rad(cfg.max_turn_deg))
    t0 = (x0 - cx) * ex + (y0 - cy) * ey
    t1 = (x1 - cx) * ex + (y1 - cy) * ey
    moved = np.stack([np.stack([cx + t0 * ex, cy + t0 * ey], 1),
                      np.stack([cx + t1 * ex, cy + t1 * ey], 1)], 1).astype(np.float32)
    return np.where(ok[:, None, None], moved, lines)


def _last_supported(ok: np.ndarray, gap: int) -> np.ndarray:
    """Per row of ``ok`` (N, S) bool: the index of the last True before the first run of
    ``gap`` Falses that follows the row's first True (the row's last True if no such
    run); -1 for rows without any True."""
    n, s = ok.shape
    first = np.where(ok.any(1), ok.argmax(1), s)
    misses = np.concatenate([np.zeros((n, 1), np.int32), np.cumsum(~ok, 1, dtype=np.int32)], 1)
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
    length, dx, dy, nx, ny = _frames(lines)
    def response(px, py, nx, ny, max_tan=0.0) -> np.ndarray:  # (S, N) points, (N,) normals
        if cfg.band <= 0:
            return normal_response(grads, px, py, nx, ny, max_tan)
        across = np.array([-cfg.band, 0.0, cfg.band], np.float32)[:, None, None]  # (3, 1, 1)
        return normal_response(grads, px + across * nx, py + across * ny, nx, ny, max_tan).max(0)

    # Interior reference: median response over the inner 60 % of each segment.
    t = np.linspace(0.2, 0.8, 16, dtype=np.float32)[:, None]
    x0, y0 = lines[:, 0, 0], lines[:, 0, 1]
    vx, vy = lines[:, 1, 0] - x0, lines[:, 1, 1] - y0
    ref = _median0(response(x0 + t * vx, y0 + t * vy, nx, ny))  # (N,)
    reach = np.maximum(cfg.min_extend, cfg.extend * length)  # (N,) px on each side
    # s: signed distance from the endpoint, outwards positive, from -reach to +reach.
    s = np.linspace(-1.0, 1.0, cfg.end_samples, dtype=np.float32)[:, None] * reach  # (S, N)
    # Both ends at once: 2N searches, the first endpoints walking backwards along the line.
    n = len(lines)
    ex, ey = lines[:, :, 0].T.reshape(-1), lines[:, :, 1].T.reshape(-1)  # (2N,) ends 0, then 1
    sign = np.repeat(np.array([-1.0, 1.0], np.float32), n)
    ux, uy = sign * np.tile(dx, 2), sign * np.tile(dy, 2)  # outward directions (2N,)
    s2, ref2 = np.tile(s, 2), np.tile(ref, 2)  # (S, 2N), (2N,)
    max_tan = float(np.tan(np.deg2rad(cfg.align_deg))) if 0 < cfg.align_deg < 90 else 0.0
    resp = response(ex + s2 * ux, ey + s2 * uy, np.tile(nx, 2), np.tile(ny, 2), max_tan)  # (S, 2N)
    ok = (resp >= cfg.support * ref2) & (ref2 > 0)
    j = _last_supported(np.ascontiguousarray(ok.T), cfg.gap)
    moved = np.where(j >= 0, s2[np.maximum(j, 0), np.arange(2 * n)], 0.0)
    out = np.empty_like(lines)
    out[:, :, 0] = (ex + moved * ux).reshape(2, n).T
    out[:, :, 1] = (ey + moved * uy).reshape(2, n).T
    return out


def endpoint_step(lines: np.ndarray, cfg: RefineConfig) -> np.ndarray:
    """Spacing (px) of the endpoint search's samples for each segment. (N, 2, 2) -> (N,)."""
    length = np.hypot(*(lines[:, 1] - lines[:, 0]).T)
    return 2.0 * np.maximum(cfg.min_extend, cfg.extend * length) / max(cfg.end_samples - 1, 1)


def refine_passes(lines: np.ndarray, grads, cfg: RefineConfig,
                  drop_duplicates: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Steps 1 and 2, repeated ``cfg.passes`` times on the segments that still move.

    An endpoint search reaches ``extend`` x length, so a short piece of a long edge grows
    over several passes, and each refit of the line uses the longer support. A segment
    whose endpoints moved less than ``cfg.settle`` steps of its endpoint search
    (:func:`endpoint_step`) in a pass is left as it is after it: another pass would give
    almost the same, or move its endpoints back and forth by about a step.

    Args:
        lines: (N, 2, 2) float32, in descending score order when ``drop_duplicates``.
        grads: :func:`image_gradients` of the image, in the segments' frame.
        drop_duplicates: before each pass after the first, drop the segments that have
            become duplicates of a higher-ranked one (step 3, ``cfg.duplicate_distance``),
            so that later passes refine fewer (the caller drops the last pass's).
    Returns:
        ``(lines (M, 2, 2) float32, kept (M,) int)``: the refined segments and their
        indices in ``lines`` (all N, in order, without ``drop_duplicates``).
    """
    lines = np.asarray(lines, np.float32).copy()
    kept = np.arange(len(lines))
    moving = np.ones(len(lines), bool)
    for n in range(cfg.passes):
        if n > 0 and drop_duplicates:
            unique = suppress_duplicates(lines, cfg.duplicate_distance)
            lines, kept, moving = lines[unique], kept[unique], moving[unique]
        idx = np.flatnonzero(moving)
        if len(idx) == 0:
            break
        old = lines[idx]
        new = refine_endpoints(refine_position(old, grads, cfg), grads, cfg)
        lines[idx] = new
        moving[idx] = np.abs(new - old).max((1, 2)) >= cfg.settle * endpoint_step(old, cfg)
    return lines, kept


def refine_scale(size: tuple[int, int], cfg: RefineConfig) -> float:
    """The factor (<= 1) from image pixels to the frame the refinement works in: images
    whose longer side exceeds ``cfg.max_side`` are refined reduced to it, so the search
    radii keep their meaning relative to the network's head pixels. ``size``: (w, h)."""
    longer = max(size)
    return min(1.0, cfg.max_side / longer) if cfg.max_side > 0 and longer > 0 else 1.0


def refine_segments(image: np.ndarray, lines: np.ndarray, cfg: RefineConfig = RefineConfig(),
                    grads=None) -> np.ndarray:
    """Move segments onto the image edges that support them (module docstring).

    Args:
        image: (H, W, 3) uint8 RGB or (H, W) grey, in the segments' pixel frame. Larger
            than ``cfg.max_side`` it is refined reduced (:func:`refine_scale`) and the
            segments are mapped back.
        lines: (N, 2, 2) xy segments.
        grads: precomputed :func:`image_gradients` of ``image`` (optional; then the image
            is used at its own size).
    Returns:
        (N, 2, 2) float32 refined segments, same order (not clipped to the image).
    """
    lines = np.asarray(lines, np.float32).reshape(-1, 2, 2)
    if len(lines) == 0:
        return lines.astype(np.float32)
    size = small = None
    if grads is None:
        h, w = image.shape[:2]
        scale = refine_scale((w, h), cfg)
        if scale < 1.0:
            size, small = (w, h), (max(1, round(w * scale)), max(1, round(h * scale)))
            image = cv2.resize(image, small, interpolation=cv2.INTER_AREA)
            lines = rescale_segments(lines, size, small).astype(np.float32)
        grads = image_gradients(image)
    lines, _ = refine_passes(lines, grads, cfg)
    if size is not None:
        lines = rescale_segments(lines, small, size)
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
    from scipy.spatial import cKDTree

    lines = np.asarray(lines, np.float64).reshape(-1, 2, 2)
    n = len(lines)
    keep = np.ones(n, bool)
    if n < 2 or distance <= 0:
        return keep
    # Candidates: two segments whose endpoints are each within `distance` (in either
    # order) have midpoints within `distance` too.
    pairs = cKDTree(lines.mean(1)).query_pairs(distance + 1e-9, output_type="ndarray")
    a, b = pairs.min(1), pairs.max(1)  # b ranks below a

    def sq(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return ((u - v) ** 2).sum(-1)

    p, q = lines[a], lines[b]
    same = np.maximum(sq(p[:, 0], q[:, 0]), sq(p[:, 1], q[:, 1]))
    swapped = np.maximum(sq(p[:, 0], q[:, 1]), sq(p[:, 1], q[:, 0]))
    keep[b[np.minimum(same, swapped) < distance ** 2]] = False
    return keep


_opencv_lock = threading.Lock()
_opencv_users = 0
_opencv_threads = 0


@contextmanager
def opencv_single_threaded():
    """Run OpenCV on one thread inside the block (the previous setting is restored when
    the last concurrent user leaves). The refinement's many small ``cv2.remap`` calls are
    slower split over threads, and after a network forward they compete with torch's
    still-spinning OpenMP threads: on 2 cores a 640x480 photo took 64 instead of 74 ms
    (docs/model-card.md)."""
    global _opencv_users, _opencv_threads
    with _opencv_lock:
        if _opencv_users == 0:
            _opencv_threads = cv2.getNumThreads()
            cv2.setNumThreads(1)
        _opencv_users += 1
    try:
        yield
    finally:
        with _opencv_lock:
            _opencv_users -= 1
            if _opencv_users == 0:
                cv2.setNumThreads(_opencv_threads)


def refine_detections(image: np.ndarray, lines: np.ndarray, scores: np.ndarray,
                      cfg: RefineConfig) -> tuple[np.ndarray, np.ndarray]:
    """What ``Detector`` does after decoding when ``cfg.enabled``: refine, clip to the
    image, drop duplicates (``cfg.duplicate_distance``), and merge collinear pieces when
    ``cfg.merge_gap`` > 0 (:mod:`elsd_core.inference.collinear`), all in the refinement frame
    (:func:`refine_scale`), then back in the image's pixels.

    Args:
        image: (H, W, 3) uint8 RGB, the original image; lines: (N, 2, 2) in its pixels,
            in descending score order; scores: (N,).
    Returns:
        ``(lines (M, 2, 2) float32, scores (M,))``, M <= N, order kept.
    """
    from elsd_core.inference.collinear import merge_collinear

    h, w = image.shape[:2]
    scale = refine_scale((w, h), cfg)
    frame = (w, h)
    lines = np.asarray(lines, np.float32).reshape(-1, 2, 2)
    if scale < 1.0:
        frame = (max(1, round(w * scale)), max(1, round(h * scale)))
        image = cv2.resize(image, frame, interpolation=cv2.INTER_AREA)
        lines = rescale_segments(lines, (w, h), frame).astype(np.float32)
    with opencv_single_threaded():
        grads = image_gradients(image)
        lines, kept = refine_passes(lines, grads, cfg, drop_duplicates=True)
        lines, keep = clip_segments(lines, frame, min_length=1.0)
        scores = np.asarray(scores)[kept][keep]
        unique = suppress_duplicates(lines, cfg.duplicate_distance)
        lines, scores = merge_collinear(lines[unique], scores[unique], grads, cfg)
    if scale < 1.0:
        lines = rescale_segments(lines, frame, (w, h))
    return np.asarray(lines, np.float32), scores
