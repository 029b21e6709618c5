"""Mid-point AP: like L-CNN's junction AP, on segment mid-points.

Predicted and GT mid-points are rescaled into the 128x128 frame; predictions are visited by
descending score, each looks only at its nearest GT mid-point (Euclidean distance) and is a
TP if that distance is strictly below the threshold and the GT mid-point is not taken yet.
Thresholds 0.5, 1 and 2 (128-frame pixels); the reported value is the mean of the three APs.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from elsd_core.evaluation.metrics.sap import MAX_PREDICTIONS, GreedyAPAccumulator, to_frame

MIDPOINT_THRESHOLDS = (0.5, 1.0, 2.0)


def midpoint_distances(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Euclidean distance between mid-points. (P,2,2), (G,2,2) -> (P, G)."""
    mp = pred.mean(1)
    mg = gt.mean(1)
    return np.sqrt(((mp[:, None] - mg[None]) ** 2).sum(-1))


class MidpointAPAccumulator(GreedyAPAccumulator):
    """Streaming mid-point AP: ``add(pred_lines, scores, gt_lines, (w, h))`` per image, then
    ``compute()``."""

    def __init__(
        self,
        thresholds: Sequence[float] = MIDPOINT_THRESHOLDS,
        max_predictions: int | None = MAX_PREDICTIONS,
    ):
        super().__init__(thresholds, max_predictions)

    def _distances(self, pred, gt, image_size):
        return midpoint_distances(to_frame(pred, image_size), to_frame(gt, image_size))

    def compute(self) -> dict:
        """``{"mAPmid": mean AP x100, "APmid<t>": AP x100 per threshold}``."""
        aps = self.ap()
        out = {f"APmid{t:g}": v for t, v in aps.items()}
        out["mAPmid"] = float(np.mean(list(aps.values())))
        return out
