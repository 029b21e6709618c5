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
4. **Scores** (when ``score_power`` > 0). The network's score says little about how much
   of a refined segment the image supports. At ``score_samples`` points over its inner
   90 %, a point is supported when its gradient lies within ``score_align_deg`` of the
   normal (LSD's tolerance) with a normal component above ``score_gradient``; the score
   is multiplied by the supported share ** ``score_power``, and segments scored under
   ``min_score`` are dropped (:func:`support_scores`). On real photos this ranks the
   lines better and drops the least repeatable ones (docs/model-card.md).
5. **A-contrario validation** (when ``nfa_log_p`` > 0), LSD's test without its number of
   tests: of n = 0.9 L points along a segment of L px, the k whose gradient lies within
   ``nfa_align_deg`` of the normal (with a normal component above ``nfa_gradient``; the
   share measured at ``score_samples`` points) must be unlikely by chance, each point
   being aligned with chance p = ``nfa_align_deg`` / 180: P[Binomial(n, p) >= k] <
   10 ** -``nfa_log_p`` (:func:`significant`). A share that passes on a long segment fails
   on a short one: the short segments of texture go, those of sharp edges stay, and on
   real photos the lines become more repeatable (docs/model-card.md).

Steps 1 and 2 run ``passes`` times (:func:`refine_passes`; step 1 searches within
``radius_later`` after the first pass, when set): a short piece of a long edge
grows by up to ``extend`` x its length per pass and is refitted on its longer support;
segments that have settled are not refined again, and duplicates are dropped between
passes. On real photos more passes make the lines both more accurate and more repeatable
(docs/model-card.md).

Images larger than ``max_side`` are refined reduced to it (the distances above are meant
at that scale) and the segments mapped back. The inner loops, one
segment at a time, are compiled (:mod:`elsd_core.inference.refine_kernels`) and split over
two threads; measured cost and effect on sAP in docs/model-card.md. Collinear pieces are
then merged when ``merge_gap`` > 0 (:mod:`elsd_core.inference.collinear`).
"""

from __future__ import annotations

import dataclasses
import functools

import cv2
import numpy as np

from elsd_core.geometry.lines import rescale_segments
from elsd_core.inference.workers import refine_threads, worker_pool
from elsd_core.model.config import RefineConfig


def image_gradients(image: np.ndarray) -> np.ndarray:
    """3x3 Sobel gradient (d/dx, d/dy) of the grey image (``cv2.spatialGradient``), in the
    layout the refinement's kernels sample (:func:`elsd_core.inference.refine_kernels.padded_gradients`):
    the gradient of pixel (x, y) at ``[y + 1, x + 1]``, zero in a border around it.
    (H, W[, 3]) uint8 RGB -> (H + 3, W + 3, 2) int16."""
    from elsd_core.inference.refine_kernels import padded_gradients

    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    return padded_gradients(*cv2.spatialGradient(np.ascontiguousarray(gray, np.uint8)))


def normal_response(grads: np.ndarray, x: np.ndarray, y: np.ndarray, nx, ny, max_tan: float = 0.0) -> np.ndarray:
    """``|grad I . n|`` (bilinear) at the points (x, y), with unit normal components ``nx``,
    ``ny`` broadcast to them; when ``max_tan`` > 0, 0 where the gradient points more than
    ``atan(max_tan)`` away from the normal (texture, another edge crossing): its component
    along the segment exceeds ``max_tan`` x the normal one. ``grads``: from
    :func:`image_gradients`. Returns x.shape float32."""
    from elsd_core.inference.refine_kernels import normal_responses

    x = np.asarray(x, np.float32)
    flat = [
        np.ascontiguousarray(np.broadcast_to(np.asarray(v, np.float32), x.shape)).reshape(-1) for v in (x, y, nx, ny)
    ]
    return normal_responses(_check_gradients(grads), *flat, float(max_tan)).reshape(x.shape)


def _check_gradients(grads: np.ndarray) -> np.ndarray:
    """``grads`` if it has :func:`image_gradients`' layout, else a ValueError (an array of
    another layout would be sampled as garbage)."""
    if not (
        isinstance(grads, np.ndarray)
        and grads.ndim == 3
        and grads.shape[2] == 2
        and min(grads.shape[:2]) >= 4
        and grads.dtype in (np.int16, np.float32)
    ):
        raise ValueError(
            "expected gradients from elsd_core.inference.refine.image_gradients "
            f"((H + 3, W + 3, 2) int16), got {getattr(grads, 'shape', type(grads))}"
        )
    return grads


def _frames(lines: np.ndarray):
    """(N, 2, 2) -> lengths (N,), unit direction (dx, dy) and unit normal (nx, ny), each (N,)."""
    vx, vy = lines[:, 1, 0] - lines[:, 0, 0], lines[:, 1, 1] - lines[:, 0, 1]
    length = np.hypot(vx, vy)
    inv = 1.0 / np.maximum(length, 1e-9)
    dx, dy = vx * inv, vy * inv
    return length, dx, dy, -dy, dx


MIN_CHUNK = 64
"""Segments per thread below which the refinement does not split a call over threads."""


def _split(kernel, lines: np.ndarray, *args) -> np.ndarray:
    """``kernel(lines, *args)`` (a per-segment kernel that releases the GIL), with the
    segments split over :func:`refine_threads` threads when there are enough of them."""
    n = min(refine_threads(), len(lines) // MIN_CHUNK)
    if n < 2:
        return kernel(lines, *args)
    pool = worker_pool()
    # Every n-th segment to each thread: the segments come in score order, and the better
    # scored half of a York photo's segments took about 5 % longer to refine.
    chunks = [np.ascontiguousarray(lines[k::n]) for k in range(n)]
    jobs = [pool.submit(kernel, chunk, *args) for chunk in chunks[1:]]
    parts = [kernel(chunks[0], *args)] + [job.result() for job in jobs]  # the caller takes chunk 0
    out = np.empty((len(lines),) + parts[0].shape[1:], parts[0].dtype)
    for k, part in enumerate(parts):
        out[k::n] = part
    return out


def _position_args(cfg: RefineConfig) -> tuple:
    """The arguments after (lines, grads) of ``refine_kernels.refine_position`` for ``cfg``."""
    offsets = np.arange(-cfg.radius, cfg.radius + 1e-6, cfg.radius_step, dtype=np.float32)
    return int(cfg.samples), offsets, float(np.cos(np.deg2rad(cfg.max_turn_deg)))


def _endpoint_args(cfg: RefineConfig) -> tuple:
    """The arguments after (lines, grads) of ``refine_kernels.refine_endpoints`` for ``cfg``."""
    return (
        int(cfg.end_samples),
        float(cfg.extend),
        float(cfg.min_extend),
        float(cfg.support),
        int(cfg.gap),
        _max_tan(cfg.align_deg),
        float(cfg.band),
    )


def refine_position(lines: np.ndarray, grads, cfg: RefineConfig) -> np.ndarray:
    """Step 1 of the module docstring. (N, 2, 2) float32 -> (N, 2, 2) float32."""
    from elsd_core.inference import refine_kernels

    return _split(
        refine_kernels.refine_position,
        np.ascontiguousarray(lines, np.float32),
        _check_gradients(grads),
        *_position_args(cfg),
    )


def refine_endpoints(lines: np.ndarray, grads, cfg: RefineConfig) -> np.ndarray:
    """Step 2 of the module docstring. (N, 2, 2) float32 -> (N, 2, 2) float32."""
    from elsd_core.inference import refine_kernels

    return _split(
        refine_kernels.refine_endpoints,
        np.ascontiguousarray(lines, np.float32),
        _check_gradients(grads),
        *_endpoint_args(cfg),
    )


def _position_then_endpoints(lines: np.ndarray, grads, position_args: tuple, endpoint_args: tuple) -> np.ndarray:
    """Steps 1 and 2 on one thread's share of the segments."""
    from elsd_core.inference import refine_kernels

    placed = refine_kernels.refine_position(lines, grads, *position_args)
    return refine_kernels.refine_endpoints(placed, grads, *endpoint_args)


def refine_pass(lines: np.ndarray, grads, cfg: RefineConfig, position_cfg: RefineConfig | None = None) -> np.ndarray:
    """One pass: step 1 (with ``position_cfg``'s search, default ``cfg``'s), then step 2,
    each segment's both steps on the same thread: the same segments as
    ``refine_endpoints(refine_position(...))`` with one hand-off to the other thread
    instead of two (waking it took about 0.2 ms a call on the development VM).
    (N, 2, 2) float32 -> (N, 2, 2) float32."""
    return _split(
        _position_then_endpoints,
        np.ascontiguousarray(lines, np.float32),
        _check_gradients(grads),
        _position_args(position_cfg or cfg),
        _endpoint_args(cfg),
    )


def _max_tan(degrees: float) -> float:
    """The kernels' alignment test for an angle tolerance: tan of it, 0 (no test) outside
    (0, 90) degrees."""
    return float(np.tan(np.deg2rad(degrees))) if 0 < degrees < 90 else 0.0


def endpoint_step(lines: np.ndarray, cfg: RefineConfig) -> np.ndarray:
    """Spacing (px) of the endpoint search's samples for each segment. (N, 2, 2) -> (N,)."""
    length = np.hypot(*(lines[:, 1] - lines[:, 0]).T)
    return 2.0 * np.maximum(cfg.min_extend, cfg.extend * length) / max(cfg.end_samples - 1, 1)


def refine_passes(
    lines: np.ndarray, grads, cfg: RefineConfig, drop_duplicates: bool = False
) -> tuple[np.ndarray, np.ndarray]:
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
    from elsd_core.inference.refine_kernels import still_moving

    lines = np.asarray(lines, np.float32).copy()
    kept = np.arange(len(lines))
    moving = np.ones(len(lines), bool)
    later = cfg if cfg.radius_later <= 0 else dataclasses.replace(cfg, radius=cfg.radius_later)
    for n in range(cfg.passes):
        if n > 0 and drop_duplicates:
            unique = suppress_duplicates(lines, cfg.duplicate_distance)
            lines, kept, moving = lines[unique], kept[unique], moving[unique]
        idx = np.flatnonzero(moving)
        if len(idx) == 0:
            break
        old = lines[idx]
        new = refine_pass(old, grads, cfg, cfg if n == 0 else later)
        lines[idx] = new
        # |new - old| >= cfg.settle * endpoint_step(old, cfg), compiled
        moving[idx] = still_moving(new, old, cfg.settle, cfg.extend, cfg.min_extend, cfg.end_samples)
    return lines, kept


def clip_lines(lines: np.ndarray, size: tuple[int, int], min_length: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """:func:`elsd_core.geometry.lines.clip_segments` for NumPy segments, compiled
    (:func:`elsd_core.inference.refine_kernels.clip_box`; the same segments to float32
    rounding). (N, 2, 2) xy, size (w, h) -> (clipped (M, 2, 2) float32, keep (N,) bool)."""
    from elsd_core.inference.refine_kernels import clip_box

    lines = np.ascontiguousarray(lines, np.float32).reshape(-1, 2, 2)
    out, keep = clip_box(lines, float(size[0]), float(size[1]), float(min_length))
    return out[keep], keep


def refine_scale(size: tuple[int, int], cfg: RefineConfig) -> float:
    """The factor (<= 1) from image pixels to the frame the refinement works in: images
    whose longer side exceeds ``cfg.max_side`` are refined reduced to it, so the search
    radii keep their meaning relative to the network's head pixels. ``size``: (w, h)."""
    longer = max(size)
    return min(1.0, cfg.max_side / longer) if cfg.max_side > 0 and longer > 0 else 1.0


def refine_segments(image: np.ndarray, lines: np.ndarray, cfg: RefineConfig = RefineConfig(), grads=None) -> np.ndarray:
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


def contrast_adapted(cfg: RefineConfig, grads: np.ndarray) -> RefineConfig:
    """``cfg`` with the gradient thresholds of steps 4 and 5 lowered to
    ``cfg.gradient_contrast`` x the ``cfg.gradient_percentile``-th percentile of the
    image's gradient magnitude ``|d/dx| + |d/dy|`` where that is lower (``cfg`` itself when
    ``gradient_contrast`` is 0). ``grads``: (H + 3, W + 3, 2) from :func:`image_gradients`."""
    if cfg.gradient_contrast <= 0:
        return cfg
    g = _check_gradients(grads)
    magnitude = np.abs(g[..., 0].astype(np.float32)) + np.abs(g[..., 1].astype(np.float32))
    level = cfg.gradient_contrast * float(np.percentile(magnitude, cfg.gradient_percentile))
    return dataclasses.replace(
        cfg, score_gradient=min(cfg.score_gradient, level), nfa_gradient=min(cfg.nfa_gradient, level)
    )


def suppress_duplicates(lines: np.ndarray, distance: float) -> np.ndarray:
    """Keep-mask of segments that do not duplicate a higher-ranked one.

    Args:
        lines: (N, 2, 2) segments, in descending score order.
        distance: a segment is a duplicate of an earlier one when both its endpoints lie
            within this distance of that segment's endpoints (either order).
    Returns:
        (N,) bool, True for the segments to keep (the first one always).
    """
    from elsd_core.inference.refine_kernels import duplicate_mask

    lines = np.ascontiguousarray(lines, np.float64).reshape(-1, 2, 2)
    if len(lines) < 2 or distance <= 0:
        return np.ones(len(lines), bool)
    return duplicate_mask(lines, float(distance))


def gradient_shares(lines: np.ndarray, grads, cfg: RefineConfig) -> np.ndarray:
    """The gradient-supported shares of steps 4 and 5 of the module docstring, from one
    sampling of each segment at ``cfg.score_samples`` points (split over the refinement's
    threads): column 0 with step 4's test (``score_gradient``, ``score_align_deg``), column
    1 with step 5's (``nfa_gradient``, ``nfa_align_deg``). ``lines``: (N, 2, 2) in the
    frame of ``grads`` (:func:`image_gradients`). Returns (N, 2) float32 in [0, 1]."""
    from elsd_core.inference.refine_kernels import support_shares

    lines = np.ascontiguousarray(lines, np.float32).reshape(-1, 2, 2)
    minimum = np.array([cfg.score_gradient, cfg.nfa_gradient], np.float64)
    max_tan = np.array([_max_tan(cfg.score_align_deg), _max_tan(cfg.nfa_align_deg)])
    return _split(support_shares, lines, _check_gradients(grads), int(cfg.score_samples), minimum, max_tan)


def support_scores(
    lines: np.ndarray, scores: np.ndarray, grads, cfg: RefineConfig, share: np.ndarray | None = None
) -> np.ndarray:
    """Step 4 of the module docstring: ``scores`` x (the gradient-supported share of each
    segment) ** ``cfg.score_power``. ``lines``: (N, 2, 2) in the frame of ``grads``
    (:func:`image_gradients`); scores: (N,); ``share``: the shares (N,) if already
    measured (:func:`gradient_shares`' column 0). Returns (N,), of the dtype of ``scores``."""
    scores = np.asarray(scores)
    if cfg.score_power <= 0 or len(lines) == 0:
        return scores
    if share is None:
        share = gradient_shares(lines, grads, cfg)[:, 0]
    # A segment with no supported point keeps a sliver of its score (0 ** p is 0 and would
    # tie every such segment at the bottom of the ranking).
    return (scores * np.maximum(share, 1e-3) ** cfg.score_power).astype(scores.dtype)


def aligned_counts(share: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step 5's (n, k) of segments: n = max(1, round(0.9 x length)) points, of which
    k = round(share x n) are aligned. (N,), (N,) -> (N,) int64, (N,) int64."""
    n = np.maximum(1, np.round(0.9 * np.asarray(lengths, np.float64))).astype(np.int64)
    k = np.round(np.asarray(share, np.float64) * n).astype(np.int64)
    return n, k


@functools.lru_cache(maxsize=8)
def min_aligned(p: float, log_p: float, n_max: int) -> np.ndarray:
    """For n = 0..n_max points, the least k with P[Binomial(n, p) >= k] < 10 ** -log_p
    (n_max + 1 where even k = n is likelier): step 5's test as a table, one lookup per
    segment. The tail is computed as 1 - the CDF, accurate for log_p up to about 12.
    Returns (n_max + 1,) int64."""
    n = np.arange(n_max + 1, dtype=np.float64)
    pmf = (1.0 - p) ** n  # P[X = 0]
    cdf = pmf.copy()
    out = np.full(n_max + 1, n_max + 1, np.int64)
    open_ = np.ones(n_max + 1, bool)  # rows still without their k
    for k in range(1, n_max + 1):
        newly = open_ & (1.0 - cdf < 10.0**-log_p)  # P[X >= k] = 1 - P[X <= k - 1]
        out[newly] = k
        open_ &= ~newly & (n >= k + 1)  # a row with n < k + 1 has no larger k to try
        if not open_.any():
            break
        pmf = pmf * np.maximum(n - k + 1, 0) / k * (p / (1.0 - p))
        cdf += pmf
    return out


def significant(lines: np.ndarray, grads, cfg: RefineConfig, share: np.ndarray | None = None) -> np.ndarray:
    """Step 5 of the module docstring: which segments pass the a-contrario test (all when
    ``cfg.nfa_log_p`` <= 0). ``lines``: (N, 2, 2) in the frame of ``grads``; ``share``: the
    aligned shares (N,) if already measured (:func:`gradient_shares`' column 1). Returns
    (N,) bool."""
    if cfg.nfa_log_p <= 0 or len(lines) == 0:
        return np.ones(len(lines), bool)
    lines = np.ascontiguousarray(lines, np.float32).reshape(-1, 2, 2)
    if share is None:
        share = gradient_shares(lines, grads, cfg)[:, 1]
    n, k = aligned_counts(share, np.hypot(*(lines[:, 1] - lines[:, 0]).T))
    table = min_aligned(cfg.nfa_align_deg / 180.0, float(cfg.nfa_log_p), max(1024, 1 << int(n.max()).bit_length()))
    return k >= table[n]


def refine_detections(
    image: np.ndarray, lines: np.ndarray, scores: np.ndarray, cfg: RefineConfig
) -> tuple[np.ndarray, np.ndarray]:
    """What ``Detector`` does after decoding when ``cfg.enabled``: refine, clip to the
    image, drop duplicates (``cfg.duplicate_distance``), merge collinear pieces when
    ``cfg.merge_gap`` > 0 (:mod:`elsd_core.inference.collinear`), score them against the
    gradient when ``cfg.score_power`` > 0 (:func:`support_scores`), drop those scored
    under ``cfg.min_score`` and, when ``cfg.nfa_log_p`` > 0, those that fail the
    a-contrario test (:func:`significant`), all in the refinement frame
    (:func:`refine_scale`), then back in the image's pixels.

    Args:
        image: (H, W, 3) uint8 RGB, the original image; lines: (N, 2, 2) in its pixels,
            in descending score order; scores: (N,).
    Returns:
        ``(lines (M, 2, 2) float32, scores (M,))``, M <= N, in descending order of the
        (new) scores.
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
    grads = image_gradients(image)
    cfg = contrast_adapted(cfg, grads)
    lines, kept = refine_passes(lines, grads, cfg, drop_duplicates=True)
    lines, keep = clip_lines(lines, frame, min_length=1.0)
    scores = np.asarray(scores)[kept][keep]
    unique = suppress_duplicates(lines, cfg.duplicate_distance)
    lines, scores = merge_collinear(lines[unique], scores[unique], grads, cfg)
    # Steps 4 and 5 read the same gradient samples: one sampling of each segment for both.
    shares = gradient_shares(lines, grads, cfg) if len(lines) and (cfg.score_power > 0 or cfg.nfa_log_p > 0) else None
    scores = support_scores(lines, scores, grads, cfg, None if shares is None else shares[:, 0])
    order = np.argsort(-scores, kind="stable")
    order = order[scores[order] >= cfg.min_score]
    order = order[significant(lines[order], grads, cfg, None if shares is None else shares[order, 1])]
    lines, scores = lines[order], scores[order]
    if scale < 1.0:
        lines = rescale_segments(lines, frame, (w, h))
    return np.asarray(lines, np.float32), scores
