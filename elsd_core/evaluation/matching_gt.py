"""Ground-truth line correspondences between two images, from depth and poses or from a
homography (docs/matching.md; the protocol of /work/shared/guide/protocols.md).

Rule: sample ``n_samples`` points along each line of image A, map them into B (depth +
pose, or homography), and count the mapped points that are "close" to each line of B:
perpendicular distance < ``dist_th`` px and inside the segment's extent (the orthogonal
projection falls between its endpoints). Same from B to A. ``(a, b)`` is a candidate when
its close points exceed ``min_ratio`` of a's visible points AND of b's visible points in
the other direction. Candidates are made one-to-one by a maximum-weight assignment
(``scipy.optimize.linear_sum_assignment``) on the close-point counts (A->B plus B->A).

Labels per line (``gt0`` for A, ``gt1`` for B): an index into the other image's lines,
``UNMATCHED`` (-1), or ``IGNORE`` (-2, fewer than ``min_valid`` of its points could be
mapped, e.g. missing depth; such a line is neither a true nor a false match).

Points are (x, y) in pixels with pixel centres at integers (docs/conventions.md).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "IGNORE",
    "UNMATCHED",
    "assign_correspondences",
    "close_counts",
    "depth_transfer",
    "gt_from_depth",
    "gt_from_homography",
    "homography_transfer",
    "sample_points",
]

UNMATCHED = -1
IGNORE = -2


def sample_points(lines: np.ndarray, n: int = 50) -> np.ndarray:
    """``n`` evenly spaced points on each segment, at t = (k + 0.5) / n (interior).

    Args:
        lines: (N, 2, 2) xy endpoints.
    Returns:
        (N, n, 2) float64 points.
    """
    lines = np.asarray(lines, np.float64).reshape(-1, 2, 2)
    t = (np.arange(n) + 0.5) / n
    return lines[:, None, 0] + t[None, :, None] * (lines[:, None, 1] - lines[:, None, 0])


def _lookup_depth(
    points: np.ndarray, depth: np.ndarray, K_color: np.ndarray, K_depth: np.ndarray, interpolation: str = "nearest"
) -> np.ndarray:
    """Depth (metres, 0 = invalid) at colour-image points.

    The depth map is registered to the colour camera but may have another resolution:
    colour pixel p maps to depth pixel ``K_depth @ inv(K_color) @ p``.

    Args:
        points: (..., 2) colour pixels; depth: (h, w) float metres, 0 invalid.
        interpolation: ``nearest`` or ``bilinear`` (bilinear needs all 4 neighbours valid).
    Returns:
        (...) float64 depth, 0 where invalid or outside the map.
    """
    A = np.asarray(K_depth, np.float64) @ np.linalg.inv(np.asarray(K_color, np.float64))
    p = np.asarray(points, np.float64)
    u = p[..., 0] * A[0, 0] + p[..., 1] * A[0, 1] + A[0, 2]
    v = p[..., 0] * A[1, 0] + p[..., 1] * A[1, 1] + A[1, 2]
    h, w = depth.shape[:2]
    d = np.asarray(depth, np.float64)
    if interpolation == "nearest":
        ui, vi = np.round(u).astype(np.int64), np.round(v).astype(np.int64)
        inside = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        z = np.zeros(u.shape)
        z[inside] = d[vi[inside], ui[inside]]
        return np.where(np.isfinite(z) & (z > 0), z, 0.0)
    if interpolation != "bilinear":
        raise ValueError(f"interpolation must be 'nearest' or 'bilinear', got {interpolation!r}")
    u0, v0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    inside = (u0 >= 0) & (u0 + 1 < w) & (v0 >= 0) & (v0 + 1 < h)
    z = np.zeros(u.shape)
    if inside.any():
        uu, vv = u0[inside], v0[inside]
        fu, fv = u[inside] - uu, v[inside] - vv
        c = [d[vv, uu], d[vv, uu + 1], d[vv + 1, uu], d[vv + 1, uu + 1]]
        ok = np.all([np.isfinite(x) & (x > 0) for x in c], axis=0)
        val = c[0] * (1 - fu) * (1 - fv) + c[1] * fu * (1 - fv) + c[2] * (1 - fu) * fv + c[3] * fu * fv
        z[inside] = np.where(ok, val, 0.0)
    return z


def depth_transfer(
    points: np.ndarray,
    depth0: np.ndarray,
    K0: np.ndarray,
    Kd0: np.ndarray,
    T_0to1: np.ndarray,
    K1: np.ndarray,
    interpolation: str = "nearest",
):
    """Map colour pixels of image 0 into image 1 with image 0's depth and the relative pose.

    Args:
        points: (..., 2) pixels of colour image 0.
        depth0: (h, w) depth of image 0 in metres (0 = invalid).
        K0, Kd0: 3x3 colour and depth intrinsics of camera 0; K1: colour intrinsics of 1.
        T_0to1: 4x4 rigid transform from camera-0 to camera-1 coordinates.
    Returns:
        ``(points1, valid)``: (..., 2) float64 pixels in image 1 (NaN where the depth is
        invalid or the 3D point is behind camera 1) and (...) bool, True where the depth
        was valid (a point behind camera 1 is valid: known, just not seen).
    """
    p = np.asarray(points, np.float64)
    z = _lookup_depth(p, depth0, K0, Kd0, interpolation)
    Ki = np.linalg.inv(np.asarray(K0, np.float64))
    ray = p @ Ki[:2, :2].T + Ki[:2, 2]  # normalised image coordinates (K has no skew row 3)
    X0 = np.concatenate([ray, np.ones(p.shape[:-1] + (1,))], -1) * z[..., None]
    T = np.asarray(T_0to1, np.float64)
    X1 = X0 @ T[:3, :3].T + T[:3, 3]
    valid = z > 0
    front = valid & (X1[..., 2] > 1e-6)
    zc = np.where(front, X1[..., 2], 1.0)
    K1 = np.asarray(K1, np.float64)
    x = X1[..., 0] / zc
    y = X1[..., 1] / zc
    out = np.stack([K1[0, 0] * x + K1[0, 1] * y + K1[0, 2], K1[1, 1] * y + K1[1, 2]], -1)
    out[~front] = np.nan
    return out, valid


def homography_transfer(points: np.ndarray, H: np.ndarray):
    """Map pixels of image 0 into image 1 with a 3x3 homography.

    Returns ``(points1, valid)``: (..., 2) float64 and (...) bool (False where the point
    goes to infinity or behind, i.e. w <= 0).
    """
    p = np.asarray(points, np.float64)
    H = np.asarray(H, np.float64)
    q = p @ H[:2, :2].T + H[:2, 2]
    w = p @ H[2, :2] + H[2, 2]
    valid = w > 1e-12
    out = q / np.where(valid, w, 1.0)[..., None]
    out[~valid] = np.nan
    return out, valid


def close_counts(
    points: np.ndarray,
    visible: np.ndarray,
    lines: np.ndarray,
    dist_th: float = 5.0,
    chunk: int = 256,
    return_closeness: bool = False,
):
    """How many of each line's mapped points are close to each target segment.

    "Close": perpendicular distance to the segment's supporting line < ``dist_th`` and the
    orthogonal projection inside the segment (0 <= t <= 1 along it).

    Args:
        points: (N0, S, 2) mapped points; visible: (N0, S) bool (others never count).
        lines: (N1, 2, 2) target segments.
        return_closeness: also return the (N0, N1) float64 sum over the close points of
            ``1 - distance / dist_th`` (used only to break ties between equal counts).
    Returns:
        (N0, N1) int64 counts (and the closeness sums).
    """
    points = np.asarray(points, np.float64)
    lines = np.asarray(lines, np.float64).reshape(-1, 2, 2)
    n0, n1 = points.shape[0], lines.shape[0]
    out = np.zeros((n0, n1), np.int64)
    closeness = np.zeros((n0, n1), np.float64)
    if n0 and n1:
        a = lines[:, 0]  # (N1, 2)
        d = lines[:, 1] - a
        L = np.linalg.norm(d, axis=1)
        u = d / np.maximum(L, 1e-9)[:, None]  # unit direction (N1, 2)
        pts = np.where(np.asarray(visible)[..., None], points, np.nan)
        for s in range(0, n0, chunk):
            rel = pts[s : s + chunk, :, None, :] - a[None, None]  # (c, S, N1, 2)
            along = rel[..., 0] * u[:, 0] + rel[..., 1] * u[:, 1]  # (c, S, N1)
            perp = np.abs(rel[..., 0] * u[:, 1] - rel[..., 1] * u[:, 0])
            with np.errstate(invalid="ignore"):
                close = (perp < dist_th) & (along >= 0) & (along <= L)
            out[s : s + chunk] = close.sum(1)
            if return_closeness:
                closeness[s : s + chunk] = np.where(close, 1.0 - perp / dist_th, 0.0).sum(1)
    return (out, closeness) if return_closeness else out


def assign_correspondences(
    c01: np.ndarray,
    vis0: np.ndarray,
    c10: np.ndarray,
    vis1: np.ndarray,
    ignore0: np.ndarray,
    ignore1: np.ndarray,
    min_ratio: float = 0.2,
    tie01: np.ndarray | None = None,
    tie10: np.ndarray | None = None,
):
    """Candidates by the close-point ratio both ways, then a one-to-one max-weight assignment.

    The weight of a candidate is its close-point count A->B plus B->A. Equal counts (common
    with near-duplicate lines) are broken by the closeness sums ``tie01`` (N0, N1) and
    ``tie10`` (N1, N0), scaled so that all tie-break terms together stay below one point:
    the assignment still maximises the total count, and swapping A and B gives the
    transposed result.

    Args:
        c01: (N0, N1) close counts of A's points on B's lines; c10: (N1, N0) the reverse.
        vis0: (N0,) visible points per line of A; vis1: (N1,).
        ignore0: (N0,) bool, ignore1: (N1,) bool: lines that take no part.
    Returns:
        ``(gt0, gt1)``: (N0,) and (N1,) int64 labels (index, UNMATCHED or IGNORE).
    """
    from scipy.optimize import linear_sum_assignment

    n0, n1 = c01.shape
    gt0 = np.where(ignore0, IGNORE, UNMATCHED).astype(np.int64)
    gt1 = np.where(ignore1, IGNORE, UNMATCHED).astype(np.int64)
    if n0 == 0 or n1 == 0:
        return gt0, gt1
    cand = (
        (c01 > min_ratio * np.asarray(vis0)[:, None])
        & (c10.T > min_ratio * np.asarray(vis1)[None, :])
        & (np.asarray(vis0)[:, None] > 0)
        & (np.asarray(vis1)[None, :] > 0)
        & ~np.asarray(ignore0)[:, None]
        & ~np.asarray(ignore1)[None, :]
    )
    rows = np.flatnonzero(cand.any(1))
    cols = np.flatnonzero(cand.any(0))
    if len(rows) == 0:
        return gt0, gt1
    count = (c01 + c10.T).astype(np.float64)
    weight = count.copy()
    if tie01 is not None and tie10 is not None:
        frac = (tie01 + tie10.T) / np.maximum(count, 1.0)  # mean closeness in [0, 1]
        weight += frac / (min(len(rows), len(cols)) + 1.0)
    weight = np.where(cand, weight, 0.0)[np.ix_(rows, cols)]
    r, c = linear_sum_assignment(weight, maximize=True)
    ok = cand[rows[r], cols[c]]
    gt0[rows[r[ok]]] = cols[c[ok]]
    gt1[cols[c[ok]]] = rows[r[ok]]
    return gt0, gt1


def _inside(points: np.ndarray, size) -> np.ndarray:
    """(..., 2) -> (...) bool: inside an image of size (W, H) (pixel-centre convention)."""
    w, h = size
    with np.errstate(invalid="ignore"):
        return (
            (points[..., 0] >= -0.5)
            & (points[..., 0] <= w - 0.5)
            & (points[..., 1] >= -0.5)
            & (points[..., 1] <= h - 0.5)
        )


def _finish(lines0, lines1, p01, v01, p10, v10, vis0, vis1, n_samples, dist_th, min_ratio, min_valid) -> dict:
    c01, t01 = close_counts(p01, vis0, lines1, dist_th, return_closeness=True)
    c10, t10 = close_counts(p10, vis1, lines0, dist_th, return_closeness=True)
    ignore0 = v01.sum(1) < min_valid * n_samples
    ignore1 = v10.sum(1) < min_valid * n_samples
    gt0, gt1 = assign_correspondences(c01, vis0.sum(1), c10, vis1.sum(1), ignore0, ignore1, min_ratio, t01, t10)
    return {"gt0": gt0, "gt1": gt1, "counts01": c01, "counts10": c10}


def gt_from_depth(
    lines0: np.ndarray,
    lines1: np.ndarray,
    depth0: np.ndarray,
    depth1: np.ndarray,
    K0: np.ndarray,
    K1: np.ndarray,
    Kd0: np.ndarray,
    Kd1: np.ndarray,
    T_0to1: np.ndarray,
    n_samples: int = 50,
    dist_th: float = 5.0,
    min_ratio: float = 0.2,
    min_valid: float = 0.5,
    interpolation: str = "nearest",
) -> dict:
    """Ground-truth correspondences of two RGB-D views.

    Args:
        lines0: (N0, 2, 2), lines1: (N1, 2, 2) segments in colour pixels.
        depth0, depth1: (h, w) depth in metres, 0 = invalid (any resolution, registered).
        K0, K1: 3x3 colour intrinsics; Kd0, Kd1: 3x3 depth intrinsics.
        T_0to1: 4x4 camera-0 to camera-1 transform (``inv(pose1) @ pose0`` for
            camera-to-world poses); B->A uses its inverse.
        n_samples, dist_th, min_ratio, min_valid: the protocol's 50, 5 px, 20 %, 50 %.
    Returns:
        dict with ``gt0`` (N0,), ``gt1`` (N1,) int64 labels (index / UNMATCHED / IGNORE),
        ``counts01`` (N0, N1) and ``counts10`` (N1, N0) close-point counts.
        "Visible" points are those with valid depth (in front of the other camera).
    """
    T = np.asarray(T_0to1, np.float64)
    s0, s1 = sample_points(lines0, n_samples), sample_points(lines1, n_samples)
    p01, v01 = depth_transfer(s0, depth0, K0, Kd0, T, K1, interpolation)
    p10, v10 = depth_transfer(s1, depth1, K1, Kd1, np.linalg.inv(T), K0, interpolation)
    return _finish(lines0, lines1, p01, v01, p10, v10, v01, v10, n_samples, dist_th, min_ratio, min_valid)


def gt_from_homography(
    lines0: np.ndarray,
    lines1: np.ndarray,
    H: np.ndarray,
    size0,
    size1,
    n_samples: int = 50,
    dist_th: float = 5.0,
    min_ratio: float = 0.2,
) -> dict:
    """Ground-truth correspondences of two images related by a homography.

    Args:
        lines0: (N0, 2, 2), lines1: (N1, 2, 2) pixels; H: 3x3 mapping image 0 to image 1.
        size0, size1: (W, H) of the images.
    Returns:
        Same dict as :func:`gt_from_depth`. The geometry is known everywhere, so no line is
        IGNORE; a line's "visible" points are those that land inside the other image.
    """
    H = np.asarray(H, np.float64)
    s0, s1 = sample_points(lines0, n_samples), sample_points(lines1, n_samples)
    p01, v01 = homography_transfer(s0, H)
    p10, v10 = homography_transfer(s1, np.linalg.inv(H))
    vis0 = v01 & _inside(p01, size1)
    vis1 = v10 & _inside(p10, size0)
    return _finish(lines0, lines1, p01, v01, p10, v10, vis0, vis1, n_samples, dist_th, min_ratio, 0.0)
