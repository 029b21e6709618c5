"""Training pairs with line correspondences: random homographies (SuperPoint style) and true
multi-view pairs that share 3D edge ids."""

from __future__ import annotations

import cv2
import numpy as np

from elsd_core.geometry.lines import clip_segments


def sample_homography(
    size: tuple[int, int],
    rng: np.random.Generator,
    patch: float = 0.85,
    perspective: float = 0.1,
    scale: float = 0.15,
    rotation: float = np.pi / 8,
    translation: bool = True,
) -> np.ndarray:
    """A random 3x3 homography mapping pixels of image 0 to pixels of image 1.

    A patch of image 0 (``patch`` of its size, perturbed by perspective, scaling, rotation
    and translation, all kept inside the image) is stretched over the whole of image 1, so
    image 1 has no empty border. size: (W, H).
    """
    m = (1 - patch) / 2
    pts = np.array([[m, m], [m, 1 - m], [1 - m, 1 - m], [1 - m, m]])
    c = pts.mean(0)
    for _ in range(50):
        dl, dr = np.clip(rng.normal(0, perspective / 2, 2), -perspective, perspective)
        q = pts + np.array([[0, dl], [0, -dl], [0, dr], [0, -dr]])
        s = np.clip(rng.normal(1, scale / 2), 1 - scale, 1 + scale)
        q = (q - c) * s + c
        a = rng.uniform(-rotation, rotation)
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        q = (q - c) @ R.T + c
        if translation:
            lo, hi = -q.min(0), 1 - q.max(0)
            if (lo <= hi).all():
                q = q + rng.uniform(lo, hi)
        if (q >= 0).all() and (q <= 1).all():
            pts = q
            break
    W, H = size
    src = (pts * (W - 1, H - 1)).astype(np.float32)
    dst = np.float32([[0, 0], [0, H - 1], [W - 1, H - 1], [W - 1, 0]])
    return cv2.getPerspectiveTransform(src, dst)


def warp_points(points: np.ndarray, Hm: np.ndarray) -> np.ndarray:
    """Apply a homography to (..., 2) points."""
    p = np.asarray(points, np.float64)
    q = p @ Hm[:2, :2].T + Hm[:2, 2]
    w = p @ Hm[2, :2] + Hm[2, 2]
    return q / w[..., None]


def homography_pair(
    image: np.ndarray,
    lines: np.ndarray,
    rng: np.random.Generator,
    Hm: np.ndarray | None = None,
    min_length: float = 4.0,
) -> dict:
    """Warp an image and its lines with a random homography.

    Args:
        image: (H, W, 3) uint8; lines: (N, 2, 2) float32 pixels.
    Returns:
        dict with image1 (H, W, 3) uint8, lines1 (M, 2, 2) float32 clipped to the frame,
        matches (M, 2) int64 pairs (index in lines, index in lines1), H (3, 3).
    """
    Hh, Ww = image.shape[:2]
    if Hm is None:
        Hm = sample_homography((Ww, Hh), rng)
    image1 = cv2.warpPerspective(image, Hm, (Ww, Hh), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    warped = warp_points(lines.reshape(-1, 2), Hm).reshape(-1, 2, 2)
    lines1, keep = clip_segments(warped, (Ww, Hh), min_length=min_length)
    matches = np.stack([np.flatnonzero(keep), np.arange(keep.sum())], 1).astype(np.int64)
    return {"image1": image1, "lines1": lines1.astype(np.float32), "matches": matches, "H": Hm}


def multiview_matches(
    edge_id0: np.ndarray, edge_t0: np.ndarray, edge_id1: np.ndarray, edge_t1: np.ndarray, min_overlap: float = 0.0
) -> np.ndarray:
    """Correspondences between the lines of two views of one scene.

    Two lines match when they come from the same 3D edge and their spans along it overlap
    by more than ``min_overlap`` (a fraction of the 3D edge length).

    Args:
        edge_id0: (N0,), edge_t0: (N0, 2); edge_id1: (N1,), edge_t1: (N1, 2).
    Returns:
        (M, 2) int64 index pairs.
    """
    a0, b0 = np.sort(edge_t0, 1).T
    a1, b1 = np.sort(edge_t1, 1).T
    same = edge_id0[:, None] == edge_id1[None, :]
    ov = np.minimum(b0[:, None], b1[None, :]) - np.maximum(a0[:, None], a1[None, :])
    i, j = np.nonzero(same & (ov > min_overlap))
    return np.stack([i, j], 1).astype(np.int64)


def second_view(T_wc: np.ndarray, rng: np.random.Generator, baseline=(0.1, 0.8), max_angle=0.35) -> np.ndarray:
    """A nearby camera pose: random translation (metres) and rotation (radians). 4x4 -> 4x4."""
    T = T_wc.copy()
    d = rng.normal(size=3)
    d[2] *= 0.3
    T[:3, 3] += d / np.linalg.norm(d) * rng.uniform(*baseline)
    R = cv2.Rodrigues(rng.normal(0, max_angle / 2, 3).clip(-max_angle, max_angle))[0]
    T[:3, :3] = T_wc[:3, :3] @ R
    return T
