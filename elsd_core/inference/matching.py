"""Nearest-neighbour matching of line descriptors.

Descriptors are L2-normalised rows (docs/conventions.md), so the squared L2 distance is
``2 - 2 * cosine_similarity``. Every function takes numpy arrays or torch tensors and
returns the same kind it was given.
"""

from __future__ import annotations

import numpy as np

__all__ = ["DEFAULT_MATCHING", "match_nn", "match_quality", "mutual_matches"]

DEFAULT_MATCHING = {"cross_check": True, "max_distance": None, "ratio": None, "min_score": 0.6}
"""The matcher of ``elsd match`` and ``elsd_core.match``: mutual nearest neighbours with a
cosine similarity of at least 0.6, no ratio test. Chosen by
``benchmarks/matching_defaults.py`` (best F on homography pairs of real photos, ties to
the higher precision; the table and the trade-off are in docs/matching.md).
:func:`match_nn` itself defaults to plain mutual nearest neighbours."""


def _is_torch(x) -> bool:
    return type(x).__module__.startswith("torch")


def match_nn(
    desc0,
    desc1,
    cross_check: bool = True,
    max_distance: float | None = None,
    ratio: float | None = None,
    min_score: float | None = None,
):
    """Match descriptors of image 0 to those of image 1 by nearest neighbour.

    Args:
        desc0: (N0, D) L2-normalised descriptors (numpy array or torch tensor).
        desc1: (N1, D) L2-normalised descriptors, same kind and D as ``desc0``.
        cross_check: keep only mutual nearest neighbours (i's nearest is j and j's nearest
            is i), which makes the result symmetric.
        max_distance: if set, reject matches whose L2 distance exceeds it (in [0, 2]).
        ratio: if set, Lowe's ratio test: reject a match unless its distance is below
            ``ratio`` times the distance to the second-nearest neighbour. A line of image 0
            with a single candidate in image 1 has no second neighbour and passes.
        min_score: if set, reject matches whose cosine similarity is below it (the same
            as ``max_distance = sqrt(2 - 2 * min_score)``, in the unit of the scores).
    Returns:
        ``(matches0, scores0)``: (N0,) int64 index into ``desc1`` or -1 when unmatched, and
        (N0,) float32 cosine similarity of the match (0 when unmatched).
    """
    torch_in = _is_torch(desc0) or _is_torch(desc1)
    if torch_in:
        import torch

        d0 = torch.as_tensor(desc0).float()
        d1 = torch.as_tensor(desc1).float().to(d0.device)
        return _match_torch(d0, d1, cross_check, max_distance, ratio, min_score)
    d0 = np.asarray(desc0, np.float32)
    d1 = np.asarray(desc1, np.float32)
    return _match_numpy(d0, d1, cross_check, max_distance, ratio, min_score)


def _check_shapes(shape0, shape1) -> None:
    if len(shape0) != 2 or len(shape1) != 2:
        raise ValueError(f"descriptors must be (N, D); got {tuple(shape0)} and {tuple(shape1)}")
    if shape0[0] and shape1[0] and shape0[1] != shape1[1]:
        raise ValueError(f"descriptor dimensions differ: {shape0[1]} vs {shape1[1]}")


def _match_numpy(d0, d1, cross_check, max_distance, ratio, min_score=None):
    # An empty list of descriptors may come as shape (0,): treat it as (0, D).
    d0 = d0.reshape(0, d1.shape[-1] if d1.ndim == 2 else 0) if d0.size == 0 else d0
    d1 = d1.reshape(0, d0.shape[-1] if d0.ndim == 2 else 0) if d1.size == 0 else d1
    _check_shapes(d0.shape, d1.shape)
    return match_similarity(d0 @ d1.T, cross_check, max_distance, ratio, min_score)


NOT_A_CANDIDATE = -3.0
"""Similarity that marks a pair as excluded in :func:`match_similarity` (below any cosine)."""


def match_similarity(
    sim: np.ndarray,
    cross_check: bool = True,
    max_distance: float | None = None,
    ratio: float | None = None,
    min_score: float | None = None,
):
    """Nearest-neighbour matches from a (N0, N1) cosine similarity matrix of unit
    descriptors; entries set to :data:`NOT_A_CANDIDATE` are never matched (e.g. pairs too
    far apart in the image for tracking). Options as :func:`match_nn`.

    Returns ``(matches0 (N0,) int64, -1 unmatched; scores0 (N0,) float32)``.
    """
    n0, n1 = sim.shape
    matches = np.full(n0, -1, np.int64)
    scores = np.zeros(n0, np.float32)
    if n0 == 0 or n1 == 0:
        return matches, scores
    nn01 = sim.argmax(1)
    best = sim[np.arange(n0), nn01]
    keep = best > NOT_A_CANDIDATE + 1.0
    if cross_check:
        keep &= sim.argmax(0)[nn01] == np.arange(n0)
    dist = np.sqrt(np.clip(2.0 - 2.0 * best, 0.0, None))
    if max_distance is not None:
        keep &= dist <= max_distance
    if min_score is not None:
        keep &= best >= min_score
    if ratio is not None and n1 >= 2:
        second = np.partition(sim, n1 - 2, axis=1)[:, n1 - 2]
        dist2 = np.sqrt(np.clip(2.0 - 2.0 * second, 0.0, None))
        keep &= (second <= NOT_A_CANDIDATE + 1.0) | (dist < ratio * dist2)
    matches[keep] = nn01[keep]
    scores[keep] = best[keep]
    return matches, scores


def _match_torch(d0, d1, cross_check, max_distance, ratio, min_score=None):
    import torch

    if d0.numel() == 0:
        d0 = d0.reshape(0, d1.shape[-1] if d1.dim() == 2 else 0)
    if d1.numel() == 0:
        d1 = d1.reshape(0, d0.shape[-1] if d0.dim() == 2 else 0)
    _check_shapes(d0.shape, d1.shape)
    n0, n1 = d0.shape[0], d1.shape[0]
    matches = torch.full((n0,), -1, dtype=torch.int64, device=d0.device)
    scores = torch.zeros(n0, dtype=torch.float32, device=d0.device)
    if n0 == 0 or n1 == 0:
        return matches, scores
    sim = d0 @ d1.T
    best, nn01 = sim.max(1)
    keep = torch.ones(n0, dtype=torch.bool, device=d0.device)
    if cross_check:
        nn10 = sim.argmax(0)
        keep &= nn10[nn01] == torch.arange(n0, device=d0.device)
    dist = (2.0 - 2.0 * best).clamp(min=0).sqrt()
    if max_distance is not None:
        keep &= dist <= max_distance
    if min_score is not None:
        keep &= best >= min_score
    if ratio is not None and n1 >= 2:
        top2 = sim.topk(2, dim=1).values[:, 1]
        dist2 = (2.0 - 2.0 * top2).clamp(min=0).sqrt()
        keep &= dist < ratio * dist2
    matches[keep] = nn01[keep]
    scores[keep] = best[keep]
    return matches, scores


def mutual_matches(matches0) -> np.ndarray:
    """(N0,) ``matches0`` -> (M, 2) int64 index pairs ``(i, j)`` of the matched lines."""
    m = np.asarray(matches0.cpu() if _is_torch(matches0) else matches0).astype(np.int64)
    idx = np.flatnonzero(m >= 0)
    return np.stack([idx, m[idx]], 1) if len(idx) else np.zeros((0, 2), np.int64)


HOMOGRAPHY_TOLERANCE = 0.02
"""The reprojection tolerance of :func:`match_quality`, as a fraction of image 1's
diagonal (13 px at 640x480)."""


def match_quality(lines0, lines1, matches0, scores0, size1: tuple[int, int]) -> dict:
    """How much the matches of two images agree with each other: a signal that they show
    the same scene, since descriptor matching alone finds "confident" matches between
    unrelated photos too.

    One homography is fitted to the midpoints of the matched lines with RANSAC
    (``cv2.findHomography``, tolerance :data:`HOMOGRAPHY_TOLERANCE` of image 1's
    diagonal); its inliers are the matches it carries. A homography holds for a planar
    scene or a camera that turned in place; for a 3D scene seen from two places part of
    the right matches are outliers too, so read the number as a relative signal.

    Args:
        lines0, lines1: (N0, 2, 2) and (N1, 2, 2) xy in each image's pixels.
        matches0, scores0: (N0,) from :func:`match_nn`.
        size1: (width, height) of image 1.
    Returns:
        ``{"matches", "homography_inliers", "inlier_ratio", "tolerance_px",
        "score_median", "score_min", "score_max"}``: inliers 0 and ratio 0.0 with fewer
        than 5 matches (4 points fit any homography); scores NaN without matches.
    """
    import cv2

    pairs = mutual_matches(matches0)
    s = np.asarray(scores0, np.float64).reshape(-1)[pairs[:, 0]] if len(pairs) else np.zeros(0)
    tol = float(HOMOGRAPHY_TOLERANCE * np.hypot(*size1))
    out = {
        "matches": int(len(pairs)),
        "homography_inliers": 0,
        "inlier_ratio": 0.0,
        "tolerance_px": round(tol, 1),
        "score_median": float(np.median(s)) if len(s) else float("nan"),
        "score_min": float(s.min()) if len(s) else float("nan"),
        "score_max": float(s.max()) if len(s) else float("nan"),
    }
    if len(pairs) < 5:
        return out
    mid0 = np.asarray(lines0, np.float64).reshape(-1, 2, 2)[pairs[:, 0]].mean(1)
    mid1 = np.asarray(lines1, np.float64).reshape(-1, 2, 2)[pairs[:, 1]].mean(1)
    cv2.setRNGSeed(0)  # the same matches give the same count
    H, mask = cv2.findHomography(
        mid0.astype(np.float32), mid1.astype(np.float32), cv2.RANSAC, tol, maxIters=2000, confidence=0.999
    )
    if H is not None and mask is not None:
        out["homography_inliers"] = int(mask.sum())
        out["inlier_ratio"] = out["homography_inliers"] / len(pairs)
    return out
