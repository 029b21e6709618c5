"""Label-free line repeatability under a known homography (in the spirit of SOLD2's Rep-d
and Loc-d): how many of the lines of one image are found again in a warped copy.

A line of image 0 *counts* when both its endpoints, mapped by ``H``, land inside image 1;
it is *repeated* when some line of image 1 lies within ``tolerance`` pixels of its mapped
copy (root of the summed squared endpoint distances, the better endpoint order). The same
is done from image 1 to image 0 with ``H^-1``, and the two directions are pooled.
"""

from __future__ import annotations

import numpy as np

from elsd_core.data.synthetic.pairs import warp_points
from elsd_core.evaluation.metrics.sap import segment_distances
from elsd_core.geometry.lines import inside_frame


def repeatability(lines0: np.ndarray, lines1: np.ndarray, H: np.ndarray, size0, size1, tolerance: float = 5.0) -> dict:
    """Repeatability of two line sets related by a homography.

    Args:
        lines0: (N0, 2, 2), lines1: (N1, 2, 2) xy pixels; H: 3x3 mapping image 0 to image 1;
        size0, size1: (W, H) of the images; tolerance: pixels.
    Returns:
        dict ``counted`` (lines inside the other image, both directions), ``repeated``,
        ``rep`` (repeated / counted, 0 when nothing counts) and ``loc`` (mean distance of
        the repeated lines, NaN when none).
    """
    H = np.asarray(H, np.float64)
    counted = repeated = 0
    dist_sum = 0.0
    for a, b, M, size in ((lines0, lines1, H, size1), (lines1, lines0, np.linalg.inv(H), size0)):
        d = nearest_distances(a, b, M, size)
        counted += len(d)
        hit = d < tolerance
        repeated += int(hit.sum())
        dist_sum += float(d[hit].sum())
    return {
        "counted": counted,
        "repeated": repeated,
        "rep": repeated / counted if counted else 0.0,
        "loc": dist_sum / repeated if repeated else float("nan"),
    }


def nearest_distances(lines0: np.ndarray, lines1: np.ndarray, H: np.ndarray, size1) -> np.ndarray:
    """For each line of image 0 that maps fully inside image 1, the distance (pixels) of
    the nearest line of image 1 to its mapped copy; (M,), ``inf`` where image 1 has none."""
    lines0 = np.asarray(lines0, np.float64).reshape(-1, 2, 2)
    if len(lines0) == 0:
        return np.zeros(0)
    mapped = warp_points(lines0, H)
    mapped = mapped[inside_frame(mapped, size1).all(-1)]
    lines1 = np.asarray(lines1, np.float64).reshape(-1, 2, 2)
    if len(lines1) == 0:
        return np.full(len(mapped), np.inf)
    if len(mapped) == 0:
        return np.zeros(0)
    return np.sqrt(segment_distances(mapped, lines1).min(1))
