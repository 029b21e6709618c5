"""Structural AP (sAP^5, sAP^10, sAP^15), msAP and sF, as L-CNN and HAWP compute them.

Protocol (docs/evaluation.md):

- predicted and GT segments are rescaled from original pixels into a 128x128 frame with
  ``x * 128 / W``, ``y * 128 / H``;
- the distance of a prediction to a GT line is the *squared* endpoint distance, minimised
  over both endpoint orders (no square root);
- per image, predictions are visited by descending score (at most the top 1000); each looks
  only at its nearest GT line; it is a TP if ``d < threshold`` (strict) and that GT line is
  not taken yet, otherwise an FP (no fall-back to the second-nearest GT);
- TP/FP/scores are pooled over the dataset; recall is divided by the number of GT lines of
  the dataset; AP is VOC all-points, reported x100.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

FRAME = 128.0
MAX_PREDICTIONS = 1000
SAP_THRESHOLDS = (5.0, 10.0, 15.0)


def to_frame(lines: np.ndarray, image_size: tuple[float, float], frame: float = FRAME) -> np.ndarray:
    """Rescale segments into the ``frame x frame`` evaluation frame.

    Args:
        lines: (N, 2, 2) xy in original pixels.
        image_size: (w, h) of the original image.
    Returns:
        (N, 2, 2) float64, ``x * frame / w``, ``y * frame / h``.
    """
    w, h = image_size
    scale = np.array([frame / w, frame / h], np.float64)
    return np.asarray(lines, np.float64).reshape(-1, 2, 2) * scale


def segment_distances(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Squared endpoint distance between every prediction and every GT line.

    Args:
        pred: (P, 2, 2); gt: (G, 2, 2), same frame.
    Returns:
        (P, G) ``min(|p1-g1|^2 + |p2-g2|^2, |p1-g2|^2 + |p2-g1|^2)``.
    """
    p = pred[:, None]  # (P, 1, 2, 2)
    g = gt[None]  # (1, G, 2, 2)
    same = ((p - g) ** 2).sum((-1, -2))
    swapped = ((p - g[:, :, ::-1]) ** 2).sum((-1, -2))
    return np.minimum(same, swapped)


def order_predictions(scores: np.ndarray, max_predictions: int | None = MAX_PREDICTIONS) -> np.ndarray:
    """Indices of predictions by descending score (stable), capped. (N,) -> (M,)."""
    order = np.argsort(-np.asarray(scores, np.float64), kind="stable")
    if max_predictions is not None:
        order = order[:max_predictions]
    return order


def nearest_gt_tp(dist: np.ndarray, thresholds: Sequence[float]) -> np.ndarray:
    """TP flags under the nearest-GT-only rule.

    Args:
        dist: (P, G) distances, rows already in descending-score order.
        thresholds: T thresholds; a hit needs ``d < t`` (strict).
    Returns:
        (T, P) bool: prediction i is a TP at threshold t iff its nearest GT line (argmin over
        all G) is within ``t`` and no earlier prediction took that GT line.
    """
    n_pred = dist.shape[0]
    tp = np.zeros((len(thresholds), n_pred), bool)
    if n_pred == 0 or dist.shape[1] == 0:
        return tp
    nearest = dist.argmin(1)
    dmin = dist[np.arange(n_pred), nearest]
    for k, t in enumerate(thresholds):
        cand = np.flatnonzero(dmin < t)
        # Among the candidates (in score order) the first one for each GT line takes it.
        _, first = np.unique(nearest[cand], return_index=True)
        tp[k, cand[first]] = True
    return tp


def voc_ap(recall: np.ndarray, precision: np.ndarray) -> float:
    """VOC all-points AP of a PR curve (recall non-decreasing). Returns a fraction in [0, 1]."""
    r = np.concatenate([[0.0], np.asarray(recall, np.float64), [1.0]])
    p = np.concatenate([[0.0], np.asarray(precision, np.float64), [0.0]])
    p = np.maximum.accumulate(p[::-1])[::-1]
    i = np.flatnonzero(r[1:] != r[:-1])
    return float(((r[i + 1] - r[i]) * p[i + 1]).sum())


def max_f(recall: np.ndarray, precision: np.ndarray) -> float:
    """Largest F-score along a PR curve (fraction; 0 for an empty curve)."""
    r = np.asarray(recall, np.float64)
    p = np.asarray(precision, np.float64)
    if r.size == 0:
        return 0.0
    denom = p + r
    f = np.divide(2 * p * r, denom, out=np.zeros_like(denom), where=denom > 0)
    return float(f.max())


def pr_curve(tp: np.ndarray, scores: np.ndarray, n_gt: int) -> tuple[np.ndarray, np.ndarray]:
    """Pooled PR curve.

    Args:
        tp: (M,) bool TP flags of all predictions of a dataset; scores: (M,); n_gt: GT count.
    Returns:
        (recall (M,), precision (M,)) in descending-score order.
    """
    order = np.argsort(-np.asarray(scores, np.float64), kind="stable")
    tp = np.asarray(tp, bool)[order]
    ctp = np.cumsum(tp)
    cfp = np.cumsum(~tp)
    recall = ctp / max(n_gt, 1)
    precision = ctp / np.maximum(ctp + cfp, 1)
    return recall, precision


class GreedyAPAccumulator:
    """Pools nearest-GT-only TP/FP flags over images; shared by sAP and mid-point AP.

    Subclasses define ``_distances(pred, gt, image_size) -> (P, G)`` on the raw inputs.
    """

    def __init__(self, thresholds: Sequence[float], max_predictions: int | None = MAX_PREDICTIONS):
        self.thresholds = tuple(float(t) for t in thresholds)
        self.max_predictions = max_predictions
        self._tp: list[np.ndarray] = []  # each (T, P_i)
        self._scores: list[np.ndarray] = []
        self.n_gt = 0
        self.n_images = 0

    def _distances(self, pred, gt, image_size) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def add(self, pred_lines, scores, gt_lines, image_size: tuple[float, float]) -> None:
        """Add one image.

        Args:
            pred_lines: (P, 2, 2) xy in original pixels; scores: (P,);
            gt_lines: (G, 2, 2) xy in original pixels; image_size: (w, h).
        """
        pred_lines = np.asarray(pred_lines, np.float64).reshape(-1, 2, 2)
        gt_lines = np.asarray(gt_lines, np.float64).reshape(-1, 2, 2)
        scores = np.asarray(scores, np.float64).reshape(-1)
        if len(scores) != len(pred_lines):
            raise ValueError(f"{len(pred_lines)} lines but {len(scores)} scores")
        order = order_predictions(scores, self.max_predictions)
        pred_lines, scores = pred_lines[order], scores[order]
        dist = self._distances(pred_lines, gt_lines, image_size)
        self._tp.append(nearest_gt_tp(dist, self.thresholds))
        self._scores.append(scores)
        self.n_gt += len(gt_lines)
        self.n_images += 1

    def curves(self) -> dict[float, tuple[np.ndarray, np.ndarray]]:
        """``{threshold: (recall, precision)}`` over everything added."""
        scores = np.concatenate(self._scores) if self._scores else np.zeros(0)
        tps = np.concatenate(self._tp, 1) if self._tp else np.zeros((len(self.thresholds), 0), bool)
        return {t: pr_curve(tps[k], scores, self.n_gt) for k, t in enumerate(self.thresholds)}

    def best_threshold(self, threshold: float) -> tuple[float, float]:
        """``(score, F x100)``: the score cut-off where the pooled PR curve at this distance
        threshold reaches its largest F (what the paper uses to pick its 0.22)."""
        k = self.thresholds.index(float(threshold))
        scores = np.concatenate(self._scores) if self._scores else np.zeros(0)
        if scores.size == 0 or self.n_gt == 0:
            return 0.0, 0.0
        tp = np.concatenate(self._tp, 1)[k]
        order = np.argsort(-scores, kind="stable")
        r, p = pr_curve(tp, scores, self.n_gt)
        f = np.divide(2 * p * r, p + r, out=np.zeros_like(r), where=(p + r) > 0)
        i = int(f.argmax())
        return float(scores[order][i]), 100.0 * float(f[i])

    def ap(self) -> dict[float, float]:
        """``{threshold: AP x100}``. 0 when the dataset has no GT."""
        if self.n_gt == 0:
            return {t: 0.0 for t in self.thresholds}
        return {t: 100.0 * voc_ap(r, p) for t, (r, p) in self.curves().items()}


class SAPAccumulator(GreedyAPAccumulator):
    """Streaming sAP: ``add`` one image at a time, then ``compute``.

    >>> acc = SAPAccumulator()
    >>> acc.add(pred_lines, scores, gt_lines, (w, h))  # doctest: +SKIP
    >>> acc.compute()["sAP10"]  # doctest: +SKIP
    """

    def __init__(
        self,
        thresholds: Sequence[float] = SAP_THRESHOLDS,
        max_predictions: int | None = MAX_PREDICTIONS,
    ):
        super().__init__(thresholds, max_predictions)

    def _distances(self, pred, gt, image_size):
        return segment_distances(to_frame(pred, image_size), to_frame(gt, image_size))

    def compute(self) -> dict:
        """Metrics x100: ``sAP<t>`` and ``sF<t>`` per threshold, ``msAP`` (their mean), and
        ``curves`` ``{t: (recall, precision)}``. Keys use ``f"{t:g}"``, e.g. ``sAP10``."""
        curves = self.curves()
        out: dict = {}
        aps = []
        for t, (r, p) in curves.items():
            ap = 100.0 * voc_ap(r, p) if self.n_gt else 0.0
            aps.append(ap)
            out[f"sAP{t:g}"] = ap
            out[f"sF{t:g}"] = 100.0 * max_f(r, p) if self.n_gt else 0.0
        out["msAP"] = float(np.mean(aps))
        out["curves"] = curves
        return out
