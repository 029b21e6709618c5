"""Merging collinear pieces of one edge into one segment (after refinement; not in the paper).

On real photos the network often breaks a long structural edge (a roof line, a cornice)
into several pieces, separated by small gaps or overlapping. Two segments are merged when

- they are parallel within ``merge_angle_deg``;
- each one's endpoints lie within ``merge_distance`` px of the other's line;
- the gap between them (along the line; overlapping pieces have none) is at most
  ``merge_gap`` px, and the image gradient supports the line across it: at least
  ``merge_support`` of the samples in the gap respond at ``support`` x the weaker
  segment's interior median (the test of the endpoint refinement).

Pairs are taken from the smallest gap up; a merged segment is tested again as a whole
against the next candidate, so a chain of pieces can join while a slowly curving one
cannot drift off its first piece's line. The merged segment lies on the line fitted to all
pieces' endpoints (length-weighted), between the extreme projections; its score is the
best of its pieces'. Distances are in the pixels of the frame given (the refinement's).
"""

from __future__ import annotations

import math

import numpy as np

from elsd_core.inference.refine import _frames, normal_response
from elsd_core.model.config import RefineConfig

GAP_SAMPLES = 12
"""Samples of the gradient along a gap between two pieces."""


def _span(lines: np.ndarray) -> np.ndarray:
    """The (2, 2) segment between the extreme projections of the endpoints of ``lines``
    (K, 2, 2) onto their length-weighted principal line (plain Python: K is small)."""
    pts, ws = [], []
    for (x0, y0), (x1, y1) in lines.tolist():
        w = max(math.hypot(x1 - x0, y1 - y0), 1e-6)
        pts += [(x0, y0), (x1, y1)]
        ws += [w, w]
    wsum = sum(ws)
    cx = sum(w * x for w, (x, _) in zip(ws, pts)) / wsum
    cy = sum(w * y for w, (_, y) in zip(ws, pts)) / wsum
    sxx = sum(w * (x - cx) ** 2 for w, (x, _) in zip(ws, pts))
    syy = sum(w * (y - cy) ** 2 for w, (_, y) in zip(ws, pts))
    sxy = sum(w * (x - cx) * (y - cy) for w, (x, y) in zip(ws, pts))
    theta = 0.5 * math.atan2(2 * sxy, sxx - syy)
    dx, dy = math.cos(theta), math.sin(theta)
    s = [(x - cx) * dx + (y - cy) * dy for x, y in pts]
    lo, hi = min(s), max(s)
    return np.array([[cx + lo * dx, cy + lo * dy], [cx + hi * dx, cy + hi * dy]], np.float32)


def _collinear(a: np.ndarray, b: np.ndarray, cfg: RefineConfig) -> np.ndarray:
    """(P, 2, 2) pairs of segments -> (P,) bool: parallel within the angle and each one's
    endpoints near the other's line."""
    da, db = a[:, 1] - a[:, 0], b[:, 1] - b[:, 0]
    la, lb = np.hypot(da[:, 0], da[:, 1]), np.hypot(db[:, 0], db[:, 1])
    valid = (la > 1e-6) & (lb > 1e-6)
    la, lb = np.maximum(la, 1e-6), np.maximum(lb, 1e-6)
    cos = np.abs((da * db).sum(1)) / (la * lb)
    na = np.stack([-da[:, 1], da[:, 0]], 1) / la[:, None]
    nb = np.stack([-db[:, 1], db[:, 0]], 1) / lb[:, None]
    far_b = np.abs(((b - a[:, :1]) * na[:, None]).sum(2)).max(1)
    far_a = np.abs(((a - b[:, :1]) * nb[:, None]).sum(2)).max(1)
    return valid & (cos >= np.cos(np.deg2rad(cfg.merge_angle_deg))) & (np.maximum(far_a, far_b) <= cfg.merge_distance)


def _gap(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gaps between (P, 2, 2) pairs of collinear segments, along each ``a``'s direction:
    lengths (P,) (0 where they overlap) and the gaps' two ends (P, 2) and (P, 2), the
    facing endpoints."""
    d = a[:, 1] - a[:, 0]
    d = d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
    ta = ((a - a[:, :1]) * d[:, None]).sum(2)  # (P, 2): 0 and length
    tb = ((b - a[:, :1]) * d[:, None]).sum(2)
    a_lo, a_hi = ta.min(1), ta.max(1)
    ib_lo, ib_hi = tb.argmin(1), tb.argmax(1)
    idx = np.arange(len(a))
    b_lo, b_hi = tb[idx, ib_lo], tb[idx, ib_hi]
    after, before = b_lo >= a_hi, b_hi <= a_lo
    gap = np.where(after, b_lo - a_hi, np.where(before, a_lo - b_hi, 0.0))
    p = np.where(after[:, None], a[:, 0] + a_hi[:, None] * d, b[idx, ib_hi])
    q = np.where(after[:, None], b[idx, ib_lo], a[:, 0] + a_lo[:, None] * d)
    return gap, p, q


def _collinear_pair(a: np.ndarray, b: np.ndarray, cfg: RefineConfig) -> bool:
    """:func:`_collinear` of one pair of (2, 2) segments, in plain Python."""
    (ax0, ay0), (ax1, ay1) = a.tolist()
    (bx0, by0), (bx1, by1) = b.tolist()
    dax, day, dbx, dby = ax1 - ax0, ay1 - ay0, bx1 - bx0, by1 - by0
    la, lb = math.hypot(dax, day), math.hypot(dbx, dby)
    if la < 1e-6 or lb < 1e-6:
        return False
    if abs(dax * dbx + day * dby) / (la * lb) < math.cos(math.radians(cfg.merge_angle_deg)):
        return False
    far = max(
        abs((bx0 - ax0) * -day + (by0 - ay0) * dax) / la,
        abs((bx1 - ax0) * -day + (by1 - ay0) * dax) / la,
        abs((ax0 - bx0) * -dby + (ay0 - by0) * dbx) / lb,
        abs((ax1 - bx0) * -dby + (ay1 - by0) * dbx) / lb,
    )
    return far <= cfg.merge_distance


def _gap_pair(a: np.ndarray, b: np.ndarray) -> tuple[float, tuple, tuple]:
    """:func:`_gap` of one pair of (2, 2) segments, in plain Python."""
    (ax0, ay0), (ax1, ay1) = a.tolist()
    pb = b.tolist()
    la = max(math.hypot(ax1 - ax0, ay1 - ay0), 1e-9)
    dx, dy = (ax1 - ax0) / la, (ay1 - ay0) / la
    tb = [(x - ax0) * dx + (y - ay0) * dy for x, y in pb]
    lo, hi = (0, 1) if tb[0] <= tb[1] else (1, 0)
    if tb[lo] >= la:
        return tb[lo] - la, (ax1, ay1), tuple(pb[lo])
    if tb[hi] <= 0:
        return -tb[hi], tuple(pb[hi]), (ax0, ay0)
    return 0.0, (ax0, ay0), (ax0, ay0)


def _interior_median(grads, seg: np.ndarray) -> float:
    _, _, _, nx, ny = _frames(seg[None])
    t = np.linspace(0.2, 0.8, 16, dtype=np.float32)
    x = seg[0, 0] + t * (seg[1, 0] - seg[0, 0])
    y = seg[0, 1] + t * (seg[1, 1] - seg[0, 1])
    return float(np.median(normal_response(grads, x, y, nx[0], ny[0])))


def _gap_supported(grads, p, q, ref: float, cfg: RefineConfig) -> bool:
    """At least ``merge_support`` of the samples between the points ``p`` and ``q`` respond
    at ``support`` x ``ref`` across the line."""
    p = np.asarray(p, np.float32)
    v = np.asarray(q, np.float32) - p
    n = np.linalg.norm(v)
    if n < 1e-6:
        return True
    nx, ny = -v[1] / n, v[0] / n
    t = np.linspace(0.0, 1.0, GAP_SAMPLES, dtype=np.float32)
    resp = normal_response(grads, p[0] + t * v[0], p[1] + t * v[1], nx, ny)
    return bool(ref > 0 and (resp >= cfg.support * ref).mean() >= cfg.merge_support)


def _candidates(lines: np.ndarray, gap: float, distance: float) -> np.ndarray:
    """(P, 2) index pairs i < j of segments that may merge: an endpoint of one within
    ``gap`` px along and ``distance`` px across of the other's end, or beside its
    interior (overlap). A superset of the mergeable pairs, found with a k-d tree."""
    from scipy.spatial import cKDTree

    n = len(lines)
    # Points along every segment at spacing <= 2 gap: such an endpoint is within
    # hypot(gap, distance) of one of them.
    spacing = max(2.0 * gap, 1.0)
    length = np.hypot(*(lines[:, 1] - lines[:, 0]).T)
    k = np.maximum(2, np.ceil(length / spacing).astype(int) + 1)
    owner = np.repeat(np.arange(n), k)
    start = np.cumsum(k) - k
    t = (np.arange(len(owner)) - start[owner]) / (k[owner] - 1)
    pts = lines[owner, 0] + t[:, None] * (lines[owner, 1] - lines[owner, 0])
    near = cKDTree(lines.reshape(-1, 2)).sparse_distance_matrix(
        cKDTree(pts), float(np.hypot(gap, distance)) + 1e-6, output_type="ndarray"
    )
    i, j = near["i"] // 2, owner[near["j"]]
    code = np.unique((np.minimum(i, j) * n + np.maximum(i, j))[i != j])
    return np.stack([code // n, code % n], 1).astype(int)


def merge_collinear(
    lines: np.ndarray, scores: np.ndarray, grads: np.ndarray, cfg: RefineConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Merge collinear pieces (module docstring).

    Args:
        lines: (N, 2, 2) segments in descending score order, in the pixels of ``grads``.
        scores: (N,).
        grads: image gradients as :func:`elsd_core.inference.refine.image_gradients` gives them.
        cfg: ``merge_gap`` (0: off), ``merge_angle_deg``, ``merge_distance``,
            ``merge_support`` and ``support``.
    Returns:
        ``(lines (M, 2, 2) float32, scores (M,) of the input's dtype)``, M <= N, in
        descending score order.
    """
    lines = np.asarray(lines, np.float32).reshape(-1, 2, 2)
    scores = np.asarray(scores).reshape(-1)
    if cfg.merge_gap <= 0 or len(lines) < 2:
        return lines, scores
    pairs = _candidates(lines, cfg.merge_gap, cfg.merge_distance)
    if len(pairs) == 0:
        return lines, scores
    pairs = pairs[_collinear(lines[pairs[:, 0]], lines[pairs[:, 1]], cfg)]
    gaps = _gap(lines[pairs[:, 0]], lines[pairs[:, 1]])[0]
    pairs, gaps = pairs[gaps <= cfg.merge_gap], gaps[gaps <= cfg.merge_gap]
    parent = np.arange(len(lines))
    members: dict[int, list[int]] = {i: [i] for i in range(len(lines))}
    current = {i: lines[i] for i in range(len(lines))}
    ref: dict[int, float] = {}

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return int(i)

    for k in np.argsort(gaps, kind="stable"):
        ri, rj = root(pairs[k, 0]), root(pairs[k, 1])
        if ri == rj:
            continue
        a, b = current[ri][None], current[rj][None]
        grown = len(members[ri]) > 1 or len(members[rj]) > 1
        if grown and not _collinear_pair(a[0], b[0], cfg):
            continue
        gap, p, q = _gap_pair(a[0], b[0])
        if gap > cfg.merge_gap:
            continue
        if gap > 0:
            for r in (ri, rj):
                if r not in ref:
                    ref[r] = _interior_median(grads, current[r])
            if not _gap_supported(grads, p, q, min(ref[ri], ref[rj]), cfg):
                continue
        keep, drop = (ri, rj) if ri < rj else (rj, ri)  # the better-scored piece leads
        parent[drop] = keep
        members[keep] += members.pop(drop)
        current[keep] = _span(lines[members[keep]])
        ref.pop(keep, None)
        current.pop(drop)
    kept = sorted(current)  # indices in score order
    return (
        np.stack([current[k] for k in kept]).astype(np.float32),
        np.array([scores[members[k]].max() for k in kept], scores.dtype),
    )
