"""Homographic adaptation (SuperPoint; SOLD2 and HAWPv3 for lines): pseudo-label the lines
of an unlabeled image by detecting them in many random homographic views of it and keeping
the lines that the views agree on.

    >>> from elsd_core.data.adaptation import AdaptationConfig, homographic_adaptation
    >>> out = homographic_adaptation(detector, rgb, AdaptationConfig(homographies=20))
    >>> out["lines"], out["support"]    # (N, 2, 2) pixels of rgb, (N,) in (0, 1]

Every view's lines are mapped back into the image. A candidate line's *support* is the
fraction of the views that contain it (both endpoints inside the view) in which some
detected line lies within ``tolerance`` pixels (root of the summed squared endpoint
distances, as in sAP). Candidates are taken by descending support (ties: their score), each
suppressing the candidates within ``tolerance`` of it, and a kept line is the average of
its matches in the supporting views. Lines with support below ``min_support`` are dropped.

With ``agree_lsd`` > 0 the network's lines are also checked against classical geometry
(after the LSD rectifier of ScaleLSD and DeepLSD's use of LSD): OpenCV LSD runs on the same
views, its lines are voted on the same way, and a network line is kept only when at least
``agree_lsd`` of its length lies on those stable LSD lines (within ``agree_distance`` px
across and ``agree_angle`` degrees), so that texture the network fires on, which LSD does
not see as a line in most views, is left out of the labels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from elsd_core.data.synthetic.pairs import sample_homography, warp_points
from elsd_core.geometry.lines import clip_segments, inside_frame


@dataclass(frozen=True)
class AdaptationConfig:
    """Settings of :func:`homographic_adaptation`.

    Attributes:
        homographies: random views besides the image itself.
        tolerance: pixels; two segments agree when the root of their summed squared
            endpoint distances is below this.
        min_support: keep lines found in at least this fraction of the views containing them.
        min_views: a candidate must lie fully inside at least this many views (at most all).
        batch_size: views per network call.
        patch, perspective, scale, rotation: passed to
            :func:`~elsd_core.data.synthetic.pairs.sample_homography`.
        agree_lsd: 0 = off; else the fraction of a line's length that must lie on the
            voted LSD lines of the same views (:func:`lsd_coverage`).
        agree_distance, agree_angle: px across and degrees for that check.
        min_length: px; shorter kept lines are dropped (short pieces are where curved
            outlines pass for lines, in the network's and in LSD's eyes alike).
    """

    homographies: int = 20
    tolerance: float = 10.0
    min_support: float = 0.4
    min_views: int = 4
    batch_size: int = 8
    patch: float = 0.85
    perspective: float = 0.1
    scale: float = 0.15
    rotation: float = float(np.pi / 8)
    agree_lsd: float = 0.0
    agree_distance: float = 2.0
    agree_angle: float = 5.0
    min_length: float = 0.0


def sample_views(size: tuple[int, int], cfg: AdaptationConfig, rng: np.random.Generator) -> np.ndarray:
    """(V, 3, 3) homographies image -> view: the identity, then ``cfg.homographies``
    random ones for an image of ``size`` (W, H)."""
    return np.stack(
        [np.eye(3)]
        + [
            sample_homography(size, rng, cfg.patch, cfg.perspective, cfg.scale, cfg.rotation)
            for _ in range(cfg.homographies)
        ]
    )


def detect_views(
    detector,
    image: np.ndarray,
    cfg: AdaptationConfig,
    rng: np.random.Generator | None = None,
    Hs: np.ndarray | None = None,
) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """Detect lines in the image and in random warps of it.

    Args:
        detector: anything with ``detect_batch(images) -> [{"lines", "scores"}]``.
        image: (H, W, 3) uint8.
        rng: draws the views (:func:`sample_views`) unless ``Hs`` gives them.
    Returns:
        lines: V arrays (N_v, 2, 2) mapped back to pixels of ``image``; scores: V arrays
        (N_v,); Hs: (V, 3, 3) homographies image -> view (Hs[0] is the identity).
    """
    h, w = image.shape[:2]
    Hs = list(sample_views((w, h), cfg, rng) if Hs is None else Hs)
    lines, scores = [], []
    for start in range(0, len(Hs), cfg.batch_size):
        chunk = Hs[start : start + cfg.batch_size]
        views = [
            image
            if k == 0 and start == 0
            else cv2.warpPerspective(image, H, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
            for k, H in enumerate(chunk)
        ]
        for H, res in zip(chunk, detector.detect_batch(views)):
            back = warp_points(res["lines"].reshape(-1, 2, 2), np.linalg.inv(H))
            back, keep = clip_segments(back.astype(np.float32), (w, h), min_length=1.0)
            lines.append(back.reshape(-1, 2, 2).astype(np.float32))
            scores.append(np.asarray(res["scores"], np.float32)[keep])
    return lines, scores, np.stack(Hs)


def aggregate_views(
    lines: list[np.ndarray], scores: list[np.ndarray], Hs: np.ndarray, size: tuple[int, int], cfg: AdaptationConfig
) -> dict:
    """Vote over the views of :func:`detect_views`.

    Args:
        lines: V arrays (N_v, 2, 2), scores: V arrays (N_v,), all in image pixels.
        Hs: (V, 3, 3) image -> view homographies; size: (W, H) of the image and the views.
    Returns:
        dict: ``lines`` (N, 2, 2) float32, ``support`` (N,) float32 (descending),
        ``views`` (N,) int (views containing the line).
    """
    empty = {
        "lines": np.zeros((0, 2, 2), np.float32),
        "support": np.zeros(0, np.float32),
        "views": np.zeros(0, np.int64),
    }
    cand = np.concatenate(lines) if lines else np.zeros((0, 2, 2), np.float32)
    if len(cand) == 0:
        return empty
    cand_score = np.concatenate(scores)
    tol2 = cfg.tolerance**2
    n_cand, n_views = len(cand), len(lines)
    hit = np.zeros((n_cand, n_views), bool)
    visible = np.zeros((n_cand, n_views), bool)
    nearest = np.zeros((n_cand, n_views), np.int64)
    for v, (lv, H) in enumerate(zip(lines, Hs)):
        visible[:, v] = inside_frame(warp_points(cand, H), size, margin=1.0).all(-1)
        if len(lv):
            d = _squared_distances(cand, lv)
            nearest[:, v] = d.argmin(1)
            hit[:, v] = d[np.arange(n_cand), nearest[:, v]] < tol2
    hit &= visible
    n_vis = visible.sum(1)
    support = hit.sum(1) / np.maximum(n_vis, 1)
    ok = (n_vis >= min(cfg.min_views, n_views)) & (support >= cfg.min_support)
    order = np.lexsort((-cand_score, -support))  # support first, then score
    order = order[ok[order]]
    kept: list[int] = []
    kept_lines: list[np.ndarray] = []
    suppressed = np.zeros(n_cand, bool)  # within tolerance of a line already kept
    cand64 = cand.astype(np.float64)
    for i in order:
        if suppressed[i]:
            continue
        members = [lines[v][nearest[i, v]] for v in np.flatnonzero(hit[i])]
        line = _average(cand[i], members)
        kept.append(i)
        kept_lines.append(line)
        suppressed |= _squared_distances(line[None], cand64)[0] < tol2
    if not kept:
        return empty
    return {
        "lines": np.stack(kept_lines).astype(np.float32),
        "support": support[kept].astype(np.float32),
        "views": n_vis[kept],
    }


def _squared_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """:func:`~elsd_core.evaluation.metrics.sap.segment_distances` ((P, 2, 2), (G, 2, 2) -> (P, G)
    summed squared endpoint distances, better endpoint order) by matrix products: the
    views of one image give ~10^4 x 10^3 pairs, too many for the broadcast version."""
    a4 = np.asarray(a, np.float64).reshape(-1, 4)
    b4 = np.asarray(b, np.float64).reshape(-1, 4)
    b4_swapped = b4[:, [2, 3, 0, 1]]
    norms = (a4**2).sum(1)[:, None] + (b4**2).sum(1)[None]
    same = norms - 2.0 * a4 @ b4.T
    swapped = norms - 2.0 * a4 @ b4_swapped.T
    return np.maximum(np.minimum(same, swapped), 0.0)


def _average(ref: np.ndarray, members: list[np.ndarray]) -> np.ndarray:
    """Mean of segments (2, 2) after flipping each to the endpoint order of ``ref``."""
    aligned = [m if ((m - ref) ** 2).sum() <= ((m[::-1] - ref) ** 2).sum() else m[::-1] for m in members]
    return np.mean(aligned, 0) if aligned else ref.astype(np.float64)


def homographic_adaptation(
    detector, image: np.ndarray, cfg: AdaptationConfig = AdaptationConfig(), rng: np.random.Generator | None = None
) -> dict:
    """Pseudo-label lines of one image: :func:`detect_views` then :func:`aggregate_views`.

    Args:
        detector: a :class:`~elsd_core.inference.detector.Detector` (or anything with ``detect_batch``).
        image: (H, W, 3) uint8 RGB.
        rng: draws the homographies (default: seed 0, so a result is reproducible).
    Returns:
        dict ``lines`` (N, 2, 2) float32 pixels of ``image``, ``support`` (N,), ``views`` (N,).
    """
    rng = np.random.default_rng(0) if rng is None else rng
    lines, scores, Hs = detect_views(detector, image, cfg, rng)
    h, w = image.shape[:2]
    out = aggregate_views(lines, scores, Hs, (w, h), cfg)
    if cfg.agree_lsd > 0 and len(out["lines"]):
        stable = aggregate_views(*detect_views(LsdViews(), image, cfg, Hs=Hs), (w, h), cfg)
        cover = lsd_coverage(out["lines"], stable["lines"], cfg.agree_distance, cfg.agree_angle)
        keep = cover >= cfg.agree_lsd
        out = {k: v[keep] for k, v in out.items()}
    if cfg.min_length > 0:
        keep = np.linalg.norm(out["lines"][:, 1] - out["lines"][:, 0], axis=-1) >= cfg.min_length
        out = {k: v[keep] for k, v in out.items()}
    return out


class LsdViews:
    """OpenCV LSD with the ``detect_batch`` interface of a Detector (for :func:`detect_views`)."""

    def __init__(self) -> None:
        from elsd_core.peers.classical import lsd_detector

        self._lsd = lsd_detector()

    def detect_batch(self, images: list[np.ndarray]) -> list[dict]:
        return [dict(zip(("lines", "scores"), self._lsd(img))) for img in images]


def lsd_coverage(
    lines: np.ndarray, reference: np.ndarray, distance: float = 2.0, angle_deg: float = 5.0, samples: int = 32
) -> np.ndarray:
    """Fraction of each line's length that lies on some reference segment.

    A point of ``lines`` (``samples`` evenly spread per line) is covered when a reference
    segment within ``angle_deg`` of the line's direction passes within ``distance`` px of
    it (perpendicular distance, the point's projection inside the segment).

    Args:
        lines: (N, 2, 2), reference: (M, 2, 2), same pixels.
    Returns:
        (N,) float in [0, 1].
    """
    lines = np.asarray(lines, np.float64).reshape(-1, 2, 2)
    ref = np.asarray(reference, np.float64).reshape(-1, 2, 2)
    if len(lines) == 0 or len(ref) == 0:
        return np.zeros(len(lines))
    t = (np.arange(samples) + 0.5) / samples
    pts = lines[:, :1] + t[None, :, None] * (lines[:, 1:] - lines[:, :1])  # (N, S, 2)
    d_ref = ref[:, 1] - ref[:, 0]
    len_ref = np.maximum(np.linalg.norm(d_ref, axis=-1), 1e-9)
    u_ref = d_ref / len_ref[:, None]  # (M, 2)
    d_line = lines[:, 1] - lines[:, 0]
    u_line = d_line / np.maximum(np.linalg.norm(d_line, axis=-1, keepdims=True), 1e-9)
    parallel = np.abs(u_line @ u_ref.T) >= np.cos(np.radians(angle_deg))  # (N, M)
    out = np.zeros(len(lines))
    for start in range(0, len(lines), 64):  # (64, S, M) at a time: bounded memory
        sl = slice(start, start + 64)
        rel = pts[sl, :, None] - ref[None, None, :, 0]  # (n, S, M, 2)
        along = (rel * u_ref).sum(-1)
        across = np.abs(rel[..., 0] * u_ref[:, 1] - rel[..., 1] * u_ref[:, 0])
        on = (across <= distance) & (along >= 0) & (along <= len_ref) & parallel[sl, None]
        out[sl] = on.any(-1).mean(-1)
    return out
