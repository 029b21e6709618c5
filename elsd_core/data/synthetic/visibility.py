"""Ground truth from visibility: sample each projected edge about once per pixel, test every
sample against the rendered buffers, keep the visible runs as segments.
"""

from __future__ import annotations

import numpy as np

from elsd_core.geometry.lines import clip_segments, segment_lengths

from .camera import world_to_camera


def sample_segments(segments: np.ndarray, step: float = 1.0):
    """Points about ``step`` pixels apart along each segment, endpoints included.

    Args:
        segments: (N, 2, 2).
    Returns:
        xy (M, 2), owner (M,) segment index, s (M,) position in [0, 1] along its segment,
        start (N + 1,) offsets of each segment's samples in the flat arrays.
    """
    n = np.maximum(np.ceil(segment_lengths(segments) / step).astype(np.int64) + 1, 2)
    start = np.concatenate([[0], np.cumsum(n)])
    owner = np.repeat(np.arange(len(segments)), n)
    s = (np.arange(start[-1]) - start[owner]) / (n[owner] - 1)
    p, q = segments[owner, 0], segments[owner, 1]
    xy = p + s[:, None] * (q - p)
    return xy, owner, s, start


def visible_runs(
    segments: np.ndarray, ok: np.ndarray, s: np.ndarray, start: np.ndarray, min_length: float = 4.0, max_gap: int = 1
):
    """Turn per-sample visibility into visible sub-segments.

    Args:
        segments: (N, 2, 2); ok (M,) bool per sample; s (M,) and start (N+1,) from
            :func:`sample_segments`.
        min_length: runs shorter than this (pixels) are dropped.
        max_gap: gaps of at most this many samples inside a run are closed.
    Returns:
        runs (K, 2, 2) float32, owner (K,) int index into ``segments``, spans (K, 2) the
        [s0, s1] interval of each run along its segment.
    """
    M = len(ok)
    if M == 0:
        return np.zeros((0, 2, 2), np.float32), np.zeros(0, np.int64), np.zeros((0, 2))
    owner = np.repeat(np.arange(len(segments)), np.diff(start))
    v = ok.copy()
    first = np.zeros(M, bool)
    first[start[:-1][np.diff(start) > 0]] = True
    last = np.zeros(M, bool)
    last[start[1:][np.diff(start) > 0] - 1] = True
    for g in range(1, max_gap + 1):  # close gaps of up to max_gap samples
        # a sample is filled if there is a visible sample within g on both sides (same segment)
        left = np.zeros(M, bool)
        right = np.zeros(M, bool)
        left[g:] = v[:-g] & (owner[:-g] == owner[g:])
        right[:-g] = v[g:] & (owner[g:] == owner[:-g])
        v |= left & right
    prev = np.concatenate([[False], v[:-1]]) & ~first
    nxt = np.concatenate([v[1:], [False]]) & ~last
    r0 = np.flatnonzero(v & ~prev)
    r1 = np.flatnonzero(v & ~nxt)
    own = owner[r0]
    s0, s1 = s[r0], s[r1]
    p, q = segments[own, 0], segments[own, 1]
    runs = np.stack([p + s0[:, None] * (q - p), p + s1[:, None] * (q - p)], 1)
    keep = np.sqrt(((runs[:, 1] - runs[:, 0]) ** 2).sum(-1)) >= min_length
    return runs[keep].astype(np.float32), own[keep], np.stack([s0, s1], 1)[keep]


def _neighbours(buf: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Values of ``buf`` (H, W) at the 4 pixel centres around each point (M, 2) -> (M, 4)."""
    H, W = buf.shape
    x0 = np.clip(np.floor(xy[:, 0]).astype(np.int64), 0, W - 1)
    y0 = np.clip(np.floor(xy[:, 1]).astype(np.int64), 0, H - 1)
    x1, y1 = np.minimum(x0 + 1, W - 1), np.minimum(y0 + 1, H - 1)
    return np.stack([buf[y0, x0], buf[y0, x1], buf[y1, x0], buf[y1, x1]], 1)


def project_edges(edges: np.ndarray, K: np.ndarray, T_wc: np.ndarray, near: float = 0.05):
    """Clip 3D edges to z >= near and project them.

    Args:
        edges: (E, 2, 3) world endpoints.
    Returns:
        seg (E', 2, 2) pixels, idx (E',) kept edge indices, t (E', 2) 3D parameters of the
        projected endpoints along each edge, z (E', 2) their depths.
    """
    P = world_to_camera(edges, T_wc)
    z0, z1 = P[:, 0, 2], P[:, 1, 2]
    keep = np.maximum(z0, z1) >= near
    t0 = np.where(z0 < near, (near - z0) / np.where(z1 - z0 == 0, 1, z1 - z0), 0.0)
    t1 = np.where(z1 < near, (near - z0) / np.where(z1 - z0 == 0, 1, z1 - z0), 1.0)
    idx = np.flatnonzero(keep)
    t = np.stack([t0[idx], t1[idx]], 1)
    A, B = P[idx, 0], P[idx, 1]
    Q = A[:, None] + t[:, :, None] * (B - A)[:, None]  # (E', 2, 3)
    z = Q[..., 2]
    seg = Q[..., :2] / z[..., None] * (K[0, 0], K[1, 1]) + (K[0, 2], K[1, 2])
    return seg, idx, t, z


def edge_ground_truth(
    scene,
    raster,
    K: np.ndarray,
    T_wc: np.ndarray,
    size,
    min_length: float = 4.0,
    depth_tol: float = 0.01,
    near: float = 0.05,
):
    """Visible parts of the scene's structural edges.

    A sample is visible when one of the 4 pixels around it shows a face the edge bounds, or
    when the edge is no farther than the farthest of those pixels (within ``depth_tol``
    relative), which keeps silhouettes against the background.

    Returns:
        lines (K, 2, 2) float32 pixels, edge_id (K,) int32 3D edge index, edge_t (K, 2)
        float32 parameters along the 3D edge (0 at its first endpoint, 1 at its second).
    """
    E = scene.edge_array()
    empty = (np.zeros((0, 2, 2), np.float32), np.zeros(0, np.int32), np.zeros((0, 2), np.float32))
    if len(E) == 0:
        return empty
    seg, idx, t, z = project_edges(E, K, T_wc, near)
    clipped, keep = clip_segments(seg, size, min_length=min_length)
    if len(clipped) == 0:
        return empty
    seg, idx, t, z = seg[keep], idx[keep], t[keep], z[keep]
    # Screen parameter of the clipped endpoints along the unclipped projection.
    d = seg[:, 1] - seg[:, 0]
    dd = np.maximum((d * d).sum(-1), 1e-12)
    sc = ((clipped - seg[:, :1]) * d[:, None]).sum(-1) / dd[:, None]  # (E', 2)
    xy, owner, s, start = sample_segments(clipped, 1.0)
    ss = sc[owner, 0] + s * (sc[owner, 1] - sc[owner, 0])  # screen param on the projection
    iz = (1 - ss) / z[owner, 0] + ss / z[owner, 1]  # inverse depth is affine in screen space
    adj = scene.edge_adjacency()[idx]  # (E', A)
    fnb = _neighbours(raster.face, xy)  # (M, 4)
    ok = (fnb[:, :, None] == adj[owner][:, None, :]).any((1, 2))
    inb = _neighbours(raster.invz, xy)
    ok |= iz * (1 + depth_tol) >= inb.min(1)  # farthest neighbour (smallest inverse depth)
    runs, own, spans = visible_runs(clipped, ok, s, start, min_length=min_length)
    if len(runs) == 0:
        return empty
    # Back to 3D parameters: screen param -> perspective-correct param on the clipped edge.
    sp = sc[own, 0:1] + spans * (sc[own, 1:2] - sc[own, 0:1])
    za, zb = z[own, 0:1], z[own, 1:2]
    w = (sp / zb) / ((1 - sp) / za + sp / zb)  # fraction between the projected endpoints
    ta, tb = t[own, 0:1], t[own, 1:2]
    et = ta + w * (tb - ta)
    return runs, idx[own].astype(np.int32), et.astype(np.float32)
