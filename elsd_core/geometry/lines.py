"""Line segment geometry: the Center-Angle-Length (CAL) representation (paper Eq. 1),
clipping to an image and rescaling between image and map resolutions.

Conventions (see docs/conventions.md): segments are float arrays of shape (N, 2, 2),
``segments[i] = [[x1, y1], [x2, y2]]``; pixel centres lie at integer coordinates, so an
image of size (W, H) covers [-0.5, W - 0.5] x [-0.5, H - 0.5]; angles are in [0, pi),
measured from the +x axis towards +y (image y points down).

Every function here accepts numpy arrays and torch tensors alike and returns the same type.
"""

from __future__ import annotations

import math

import numpy as np


def _lib(x):
    """numpy or torch module matching ``x``."""
    if isinstance(x, np.ndarray):
        return np
    import torch

    if isinstance(x, torch.Tensor):
        return torch
    raise TypeError(f"expected a numpy array or torch tensor, got {type(x).__name__}")


def segments_to_cal(segments):
    """Encode segments as centre, angle and length.

    Args:
        segments: (N, 2, 2) endpoints in xy.
    Returns:
        centers (N, 2), angles (N,) in [0, pi), lengths (N,). Both endpoint orders give
        the same encoding.
    """
    xp = _lib(segments)
    p1, p2 = segments[:, 0], segments[:, 1]
    centers = (p1 + p2) / 2
    d = p2 - p1
    lengths = xp.sqrt((d**2).sum(-1))
    angles = xp.arctan2(d[:, 1], d[:, 0]) % math.pi
    # arctan2 % pi can return exactly pi for tiny negative zeros; fold it back to 0.
    angles = xp.where(angles >= math.pi, angles - math.pi, angles)
    return centers, angles, lengths


def cal_to_segments(centers, angles, lengths):
    """Decode centre, angle and length into endpoints (paper Eq. 1).

    Args:
        centers: (..., 2) xy; angles: (...) radians; lengths: (...).
    Returns:
        (..., 2, 2) endpoints; the first is ``c + rho/2 (cos, sin)``, the second
        ``c - rho/2 (cos, sin)``.
    """
    xp = _lib(centers)
    half = xp.stack([xp.cos(angles), xp.sin(angles)], -1) * (lengths[..., None] / 2)
    return xp.stack([centers + half, centers - half], -2)


def canonical_order(segments):
    """Endpoints reordered so each segment points along its CAL angle, i.e. the
    first endpoint is ``c + rho/2 (cos theta, sin theta)``. (N, 2, 2) -> (N, 2, 2)."""
    return cal_to_segments(*segments_to_cal(segments))


def rescale_segments(segments, from_size, to_size):
    """Map coordinates between two resolutions of the same image.

    Pixel centres are at integer coordinates, so ``x' = (x + 0.5) * W'/W - 0.5``.

    Args:
        segments: (..., 2) points or (N, 2, 2) segments in xy.
        from_size, to_size: (width, height) of the source and target frames.
    """
    sx = to_size[0] / from_size[0]
    sy = to_size[1] / from_size[1]
    xp = _lib(segments)
    if xp is np:
        scale = np.array([sx, sy], dtype=segments.dtype)
    else:
        scale = xp.tensor([sx, sy], dtype=segments.dtype, device=segments.device)
    return (segments + 0.5) * scale - 0.5


def clip_segments(segments, size, min_length: float = 0.0):
    """Clip segments to the image box (Liang-Barsky) and drop what falls outside.

    Args:
        segments: (N, 2, 2) xy.
        size: (width, height); the box is [0, W-1] x [0, H-1] (pixel centres).
        min_length: segments shorter than this after clipping are dropped.
    Returns:
        (clipped (M, 2, 2), keep (N,) bool mask of the input segments kept).
    """
    xp = _lib(segments)
    w, h = size
    p, q = segments[:, 0], segments[:, 1]
    d = q - p
    t0 = xp.zeros_like(d[:, 0])
    t1 = xp.ones_like(d[:, 0])
    eps = 1e-12
    for axis, hi in ((0, w - 1), (1, h - 1)):
        for sign, bound in ((-1.0, 0.0), (1.0, float(hi))):
            # Constraint: sign * (p + t d) <= sign * bound
            num = sign * (bound - p[:, axis])
            den = sign * d[:, axis]
            parallel = xp.abs(den) < eps
            t = num / xp.where(parallel, xp.ones_like(den), den)
            t0 = xp.where(~parallel & (den < 0), xp.maximum(t0, t), t0)
            t1 = xp.where(~parallel & (den > 0), xp.minimum(t1, t), t1)
            outside = parallel & (num < 0)
            t1 = xp.where(outside, -xp.ones_like(t1), t1)
    keep = t1 >= t0
    a = p + t0[:, None] * d
    b = p + t1[:, None] * d
    out = xp.stack([a, b], 1)
    # Round-off can leave an endpoint a hair outside the box.
    out[..., 0] = xp.clip(out[..., 0], 0, w - 1)
    out[..., 1] = xp.clip(out[..., 1], 0, h - 1)
    lengths = xp.sqrt(((b - a) ** 2).sum(-1))
    keep = keep & (lengths >= min_length) if min_length > 0 else keep & (lengths >= 0)
    return out[keep], keep


def inside_frame(points: np.ndarray, size, margin: float = 0.0) -> np.ndarray:
    """(..., 2) xy points -> (...) bool: inside [margin, W-1-margin] x [margin, H-1-margin].

    size: (width, height).
    """
    w, h = size
    x, y = points[..., 0], points[..., 1]
    return (x >= margin) & (y >= margin) & (x <= w - 1 - margin) & (y <= h - 1 - margin)


def segment_lengths(segments):
    """(N, 2, 2) -> (N,) Euclidean lengths."""
    xp = _lib(segments)
    return xp.sqrt(((segments[:, 1] - segments[:, 0]) ** 2).sum(-1))


def sample_points(segments, n: int):
    """``n`` evenly spaced points on each segment, endpoints included. (N,2,2) -> (N,n,2)."""
    xp = _lib(segments)
    if xp is np:
        t = np.linspace(0.0, 1.0, n, dtype=segments.dtype)
    else:
        t = xp.linspace(0.0, 1.0, n, dtype=segments.dtype, device=segments.device)
    t = t[None, :, None]
    return segments[:, None, 0] * (1 - t) + segments[:, None, 1] * t
