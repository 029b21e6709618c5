"""Line matching metrics against ground-truth correspondences (docs/matching.md).

Per pair, predicted matches (from ``elsd_core.inference.matching.match_nn`` with cross-check) are
scored against the labels of ``elsd_core.evaluation.matching_gt``: a match (a, b) is *correct* when
``gt0[a] == b``; a match touching an IGNORE line is left out. Pooled over pairs:
precision = correct / predicted, recall = correct / GT correspondences, F = harmonic mean,
AP = VOC all-points average precision of the predicted matches ranked by score (recall
against all GT correspondences). Values are fractions here; the CLI prints percentages.
"""

from __future__ import annotations

import numpy as np

__all__ = ["average_precision", "f_score", "pool_pairs", "score_pair"]


def f_score(p: float, r: float) -> float:
    return 2 * p * r / (p + r) if p + r > 0 else 0.0


def score_pair(matches0: np.ndarray, scores0: np.ndarray, gt0: np.ndarray, gt1: np.ndarray) -> dict:
    """Score one pair's predicted matches.

    Args:
        matches0: (N0,) index into image 1's lines or -1; scores0: (N0,) higher = surer.
        gt0: (N0,), gt1: (N1,) labels (index, -1 unmatched, -2 IGNORE).
    Returns:
        dict with n_pred, n_correct, n_gt, n_ignored (int) and ``scores`` (M,) float64,
        ``correct`` (M,) bool for the M counted predictions.
    """
    m = np.asarray(matches0, np.int64).reshape(-1)
    s = np.asarray(scores0, np.float64).reshape(-1)
    gt0 = np.asarray(gt0, np.int64).reshape(-1)
    gt1 = np.asarray(gt1, np.int64).reshape(-1)
    if len(m) != len(gt0):
        raise ValueError(f"matches0 has {len(m)} entries but gt0 {len(gt0)}")
    i = np.flatnonzero(m >= 0)
    j = m[i]
    if len(j) and j.max() >= len(gt1):
        raise ValueError("matches0 points past the lines of image 1")
    ignored = (gt0[i] == -2) | (gt1[j] == -2)
    i, j = i[~ignored], j[~ignored]
    correct = gt0[i] == j
    return {
        "n_pred": int(len(i)),
        "n_correct": int(correct.sum()),
        "n_gt": int((gt0 >= 0).sum()),
        "n_ignored": int(ignored.sum()),
        "scores": s[i],
        "correct": correct,
    }


def average_precision(scores: np.ndarray, correct: np.ndarray, n_gt: int) -> float:
    """VOC all-points AP (fraction) of predictions ranked by descending score.

    Args:
        scores: (M,), correct: (M,) bool; n_gt: number of GT correspondences.
    """
    if n_gt <= 0 or len(scores) == 0:
        return 0.0
    order = np.argsort(-np.asarray(scores, np.float64), kind="stable")
    tp = np.cumsum(np.asarray(correct, bool)[order])
    rec = tp / n_gt
    prec = tp / np.arange(1, len(tp) + 1)
    r = np.concatenate([[0.0], rec, [1.0]])
    p = np.concatenate([[0.0], prec, [0.0]])
    p = np.maximum.accumulate(p[::-1])[::-1]
    k = np.flatnonzero(r[1:] != r[:-1])
    return float(np.sum((r[k + 1] - r[k]) * p[k + 1]))


def pool_pairs(results: list[dict]) -> dict:
    """Pool :func:`score_pair` results: precision, recall, f_score, ap (fractions) and the
    totals n_pairs, n_pred, n_correct, n_gt."""
    n_pred = sum(r["n_pred"] for r in results)
    n_correct = sum(r["n_correct"] for r in results)
    n_gt = sum(r["n_gt"] for r in results)
    p = n_correct / n_pred if n_pred else 0.0
    rec = n_correct / n_gt if n_gt else 0.0
    scores = np.concatenate([r["scores"] for r in results]) if results else np.zeros(0)
    correct = np.concatenate([r["correct"] for r in results]) if results else np.zeros(0, bool)
    return {
        "precision": p,
        "recall": rec,
        "f_score": f_score(p, rec),
        "ap": average_precision(scores, correct, n_gt),
        "n_pairs": len(results),
        "n_pred": n_pred,
        "n_correct": n_correct,
        "n_gt": n_gt,
    }
