"""Test-time flip: the network also sees the image mirrored left-right, and the two sets
of decoded segments are fused (``DecodeConfig.flip``), in head-map pixels, before the
segments are mapped to the image and refined. It costs a second forward pass and
decoding.

Fusion (:func:`fuse_flipped`): each segment of the image is paired with the nearest
segment of the mirrored image mapped back (:func:`unflip`) when their endpoints are
within ``distance`` (the root of the summed squared endpoint distances, the better of
the two endpoint orders, as sAP measures it). A paired segment takes the mean of both
positions and both scores; an unpaired one, of either set, keeps its position and half
its score, so that what both passes agree on ranks first (measured on selection data in
``benchmarks/results/flip-selection.json``).
"""

from __future__ import annotations

import numpy as np


def unflip(lines: np.ndarray, width: int) -> np.ndarray:
    """Segments detected in the mirrored image, in the frame of the image itself (pixel
    centres at integers: x -> width - 1 - x). (N, 2, 2) -> (N, 2, 2), same dtype."""
    out = np.array(lines, copy=True)
    out[..., 0] = width - 1 - out[..., 0]
    return out


def nearest_segments(a: np.ndarray, b: np.ndarray, distance: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each segment of ``a``, the nearest of ``b`` by the root of the summed squared
    endpoint distances, the better endpoint order (a k-d tree over the four endpoint
    coordinates, each order of ``b`` in one tree).

    Args:
        a: (N, 2, 2); b: (M, 2, 2) xy, M > 0; distance: only segments this close pair.
    Returns:
        (N,) index into ``b``, (N,) bool paired (within ``distance``), (N,) bool True where
        ``b``'s endpoints pair with ``a``'s in reversed order.
    """
    from scipy.spatial import cKDTree

    points = np.asarray(a, np.float64).reshape(-1, 4)
    b = np.asarray(b, np.float64)
    reach = distance * (1 + 1e-9) + 1e-12  # the tree's bound is strict: include `distance` itself
    d_same, i_same = cKDTree(b.reshape(-1, 4)).query(points, distance_upper_bound=reach)
    d_swap, i_swap = cKDTree(b[:, ::-1].reshape(-1, 4)).query(points, distance_upper_bound=reach)
    swapped = d_swap < d_same
    dist = np.where(swapped, d_swap, d_same)
    paired = dist <= distance
    index = np.where(swapped, i_swap, i_same)
    return np.where(paired, index, 0), paired, swapped & paired


def fuse_flipped(
    lines: np.ndarray,
    scores: np.ndarray,
    lines_f: np.ndarray,
    scores_f: np.ndarray,
    distance: float,
    max_lines: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Fuse the segments of an image with those of its mirror image (module docstring).

    Args:
        lines: (N, 2, 2) float32 segments of the image, scores (N,).
        lines_f: (M, 2, 2) float32 segments of the mirrored image already mapped back
            (:func:`unflip`), scores_f (M,).
        distance: pairing distance, in the segments' pixels.
        max_lines: at most this many segments are returned.
    Returns:
        lines (K, 2, 2) float32 and scores (K,) float32 in descending score order,
        K <= min(N + M, max_lines).
    """
    lines = np.asarray(lines, np.float32).reshape(-1, 2, 2)
    lines_f = np.asarray(lines_f, np.float32).reshape(-1, 2, 2)
    scores = np.asarray(scores, np.float32)
    scores_f = np.asarray(scores_f, np.float32)
    if len(lines) and len(lines_f):
        nearest, paired, swapped = nearest_segments(lines, lines_f, distance)
        partner = lines_f[nearest]
        partner = np.where(swapped[:, None, None], partner[:, ::-1], partner)
        fused = np.where(paired[:, None, None], (lines + partner) / 2, lines)
        fused_scores = np.where(paired, (scores + scores_f[nearest]) / 2, scores / 2)
        alone = ~nearest_segments(lines_f, lines, distance)[1]
    else:
        fused, fused_scores = lines, scores / 2
        alone = np.ones(len(lines_f), bool)
    all_lines = np.concatenate([fused, lines_f[alone]]).astype(np.float32)
    all_scores = np.concatenate([fused_scores, scores_f[alone] / 2]).astype(np.float32)
    order = np.argsort(-all_scores, kind="stable")[:max_lines]
    return all_lines[order], all_scores[order]


def fuse_with_mirror(
    lines: np.ndarray, scores: np.ndarray, mirrored: tuple[np.ndarray, np.ndarray], width: int, cfg
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`fuse_flipped` of an image's decoded segments (N, 2, 2) with those of its
    mirror image, ``mirrored`` = (segments (M, 2, 2), scores (M,)) in the mirrored head
    map of ``width`` pixels, by the pairing distance and ``max_lines`` of ``cfg`` (a
    ``DecodeConfig``)."""
    lines_f, scores_f = mirrored
    return fuse_flipped(lines, scores, unflip(lines_f, width), scores_f, cfg.flip_distance, cfg.max_lines)
