"""Heatmap metrics AP^H and F^H (L-CNN / HAWP protocol, BSDS-style pixel correspondence).

- Lines are rasterised into binary maps at the original resolution: each segment is
  sampled at ``max(ceil(length), 1)`` evenly spaced points (endpoints included), rounded
  half-up to pixels, points outside the image dropped.
- At each score threshold ``t`` the predicted map holds the pixels of the lines with
  ``score >= t``; its pixels are matched one-to-one to GT pixels within
  ``0.01 x image diagonal`` (Euclidean, ``<=``) by a maximum-cardinality bipartite matching
  on the sparse graph of pixel pairs within tolerance (found with ``scipy.spatial.cKDTree``).
  All thresholds of an image are solved together, exactly, by one weighted assignment
  (see ``prefix_matched_counts``); ``matched_count`` solves one threshold as a max flow.
- Per threshold, tp / predicted / GT pixel counts are summed over the dataset; R = tp/gt,
  P = tp/predicted. F^H = max F over thresholds, AP^H = VOC AP over the (R, P) points.
- Thresholds: by default the distinct values among ``n_thresholds`` quantiles of the pooled
  (capped) prediction scores, so the list is dense whatever the score range of a method.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from elsd_core.evaluation.metrics.sap import MAX_PREDICTIONS, max_f, order_predictions, voc_ap

TOLERANCE = 0.01  # fraction of the image diagonal
N_THRESHOLDS = 100


def rasterize(lines: np.ndarray, image_size: tuple[int, int], scores: np.ndarray | None = None):
    """Pixels covered by segments.

    Args:
        lines: (N, 2, 2) xy in pixels; image_size: (w, h); scores: optional (N,).
    Returns:
        (pixels (K, 2) int64 unique xy, value (K,) float64): the largest score of the lines
        through each pixel (ones when ``scores`` is None). Sorted by descending value.
    """
    w, h = int(image_size[0]), int(image_size[1])
    lines = np.asarray(lines, np.float64).reshape(-1, 2, 2)
    if scores is None:
        scores = np.ones(len(lines))
    scores = np.asarray(scores, np.float64).reshape(-1)
    if len(lines) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    length = np.sqrt(((lines[:, 1] - lines[:, 0]) ** 2).sum(-1))
    n = np.maximum(np.ceil(length), 1).astype(np.int64)
    seg = np.repeat(np.arange(len(lines)), n)
    start = np.cumsum(n) - n
    k = np.arange(n.sum()) - np.repeat(start, n)
    t = k / np.maximum(np.repeat(n, n) - 1, 1)
    pts = lines[seg, 0] + t[:, None] * (lines[seg, 1] - lines[seg, 0])
    px = np.floor(pts + 0.5).astype(np.int64)
    inside = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    px, val = px[inside], scores[seg[inside]]
    # Highest value first, then keep the first occurrence of each pixel.
    order = np.argsort(-val, kind="stable")
    px, val = px[order], val[order]
    _, first = np.unique(px[:, 1] * w + px[:, 0], return_index=True)
    first = np.sort(first)
    return px[first], val[first]


def pixel_graph(pred_px: np.ndarray, gt_px: np.ndarray, tolerance: float):
    """Sparse bipartite graph of predicted/GT pixel pairs within ``tolerance`` (inclusive).

    Returns a (K, M) ``scipy.sparse.csr_matrix`` of ones, rows = predicted pixels.
    """
    from scipy.sparse import csr_matrix
    from scipy.spatial import cKDTree

    shape = (len(pred_px), len(gt_px))
    if shape[0] == 0 or shape[1] == 0:
        return csr_matrix(shape, dtype=np.int8)
    pairs = cKDTree(pred_px).sparse_distance_matrix(cKDTree(gt_px), tolerance, output_type="ndarray")
    data = np.ones(len(pairs), np.int8)
    return csr_matrix((data, (pairs["i"], pairs["j"])), shape=shape)


def matched_count(graph) -> int:
    """Size of a maximum-cardinality matching of a (K, M) csr bipartite graph.

    Solved as a unit-capacity max flow (source -> predicted -> GT -> sink) with Dinic's
    algorithm, ``scipy.sparse.csgraph.maximum_flow``, which is Hopcroft-Karp in all but name
    (O(E sqrt V)). ``scipy.sparse.csgraph.maximum_bipartite_matching`` gives the same
    cardinality but its depth-first phase does not prune dead ends (scipy issue #26147) and
    takes minutes on the layered graphs that rasterised lines make.
    """
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import maximum_flow

    if graph.shape[0] == 0 or graph.shape[1] == 0 or graph.nnz == 0:
        return 0
    coo = graph.tocoo()
    rows_used = np.unique(coo.row)
    cols_used = np.unique(coo.col)
    k, m = len(rows_used), len(cols_used)
    r = np.searchsorted(rows_used, coo.row)
    c = np.searchsorted(cols_used, coo.col)
    n = k + m + 2
    sink = n - 1
    src = np.concatenate([np.zeros(k, np.int64), r + 1, np.arange(m) + k + 1])
    dst = np.concatenate([np.arange(k) + 1, c + k + 1, np.full(m, sink)])
    net = csr_matrix((np.ones(len(src), np.int32), (src, dst)), shape=(n, n))
    return int(maximum_flow(net, 0, sink, method="dinic").flow_value)


def match_pixels(pred_px: np.ndarray, gt_px: np.ndarray, tolerance: float) -> int:
    """Number of predicted pixels matched one-to-one to GT pixels within ``tolerance``.

    Args:
        pred_px: (K, 2) xy; gt_px: (M, 2) xy; tolerance: pixels.
    """
    return matched_count(pixel_graph(np.asarray(pred_px), np.asarray(gt_px), tolerance))


def prefix_matched_counts(graph, prefix_sizes) -> np.ndarray:
    """Maximum-matching size of every row prefix of a bipartite graph, all in one solve.

    ``out[i]`` is the size of a maximum-cardinality matching of ``graph[:prefix_sizes[i]]``
    (rows = predicted pixels sorted by descending score, so the prefixes are the nested
    predicted sets of the thresholds), the same number ``matched_count`` gives for each
    prefix on its own.

    Why one solve suffices: the sets of rows that can be matched at once are the independent
    sets of a matroid (a transversal matroid), so the greedy set, built by taking the rows in
    order and keeping each one that can still be matched together with those kept, holds a
    maximum number of rows of every prefix. Giving each row a weight that is constant within
    a block (the rows between two consecutive prefix sizes) and strictly decreasing from one
    block to the next, every maximum-weight matching matches that many rows of every prefix
    (the weight is a positive combination of the prefix counts, each at most its maximum,
    which the greedy set reaches all at once). The maximum-weight matching is found as a
    minimum-cost full matching, ``scipy.sparse.csgraph.min_weight_full_bipartite_matching``
    (LAPJVsp, exact on these integer costs): the smaller side are the rows of the
    assignment, each edge costs ``block + 1`` of its predicted pixel, and each row also has a
    private "unmatched" column costing ``n_blocks + 2``, so a full matching always exists and
    minimising cost maximises the weights ``n_blocks + 1 - block`` of the matched pixels.

    Args:
        graph: (K, M) csr bipartite graph (``pixel_graph``); prefix_sizes: (T,) ints.
    Returns:
        (T,) int64.
    """
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import min_weight_full_bipartite_matching

    prefix_sizes = np.asarray(prefix_sizes, np.int64).reshape(-1)
    sizes = np.unique(np.clip(prefix_sizes, 0, graph.shape[0]))
    sizes = sizes[sizes > 0]
    if len(sizes) == 0 or graph.nnz == 0:
        return np.zeros(len(prefix_sizes), np.int64)
    n_blocks = len(sizes)
    coo = graph[: int(sizes[-1])].tocoo()
    if coo.nnz == 0:
        return np.zeros(len(prefix_sizes), np.int64)
    # Block of each row: the index of the smallest prefix that contains it.
    block = np.searchsorted(sizes, np.arange(int(sizes[-1])), side="right")
    rows_used, r = np.unique(coo.row, return_inverse=True)
    cols_used, c = np.unique(coo.col, return_inverse=True)
    edge_cost = block[coo.row] + 1.0
    gt_rows = len(cols_used) < len(rows_used)  # the GT pixels are the rows of the assignment
    if gt_rows:
        a, b, n_a, n_b = c, r, len(cols_used), len(rows_used)
    else:
        a, b, n_a, n_b = r, c, len(rows_used), len(cols_used)
    cost = csr_matrix(
        (
            np.concatenate([edge_cost, np.full(n_a, n_blocks + 2.0)]),
            (np.concatenate([a, np.arange(n_a)]), np.concatenate([b, n_b + np.arange(n_a)])),
        ),
        shape=(n_a, n_b + n_a),
    )
    row_ind, col_ind = min_weight_full_bipartite_matching(cost)
    real = col_ind < n_b
    if gt_rows:
        pred = rows_used[col_ind[real]]
    else:
        pred = rows_used[row_ind[real]]
    per_block = np.bincount(block[pred], minlength=n_blocks)
    counts = np.concatenate([[0], np.cumsum(per_block)])
    idx = np.searchsorted(sizes, np.clip(prefix_sizes, 0, graph.shape[0]), side="right")
    return counts[idx].astype(np.int64)


def image_counts(pred_lines, scores, gt_lines, image_size, thresholds, tolerance=TOLERANCE):
    """Per-threshold pixel counts of one image.

    The tp of all thresholds come from one ``prefix_matched_counts`` solve (the predicted
    sets are nested: pixels sorted by descending score, threshold ``t`` keeps a prefix).

    Args:
        pred_lines: (P, 2, 2); scores: (P,); gt_lines: (G, 2, 2), original pixels;
        image_size: (w, h); thresholds: (T,) score thresholds (``score >= t``);
        tolerance: fraction of the image diagonal.
    Returns:
        (tp (T,), n_pred (T,), n_gt) pixel counts.
    """
    w, h = image_size
    tol = tolerance * float(np.hypot(w, h))
    pred_px, act = rasterize(pred_lines, image_size, scores)  # act descending
    gt_px, _ = rasterize(gt_lines, image_size)
    thresholds = np.asarray(thresholds, np.float64).reshape(-1)
    # Number of predicted pixels with act >= t (act is sorted descending).
    n_pred = np.searchsorted(-act, -thresholds, side="right")
    k = int(n_pred.max()) if len(n_pred) else 0
    graph = pixel_graph(pred_px[:k], gt_px, tol)
    tp = prefix_matched_counts(graph, n_pred)
    return tp, n_pred.astype(np.int64), len(gt_px)


class HeatmapAccumulator:
    """AP^H / F^H over a dataset: ``add`` one image at a time, then ``compute``.

    Images are kept as their (capped) lines only; rasterisation and matching happen in
    ``compute`` once the pooled score distribution fixes the threshold list (unless
    ``thresholds`` is given).
    """

    def __init__(
        self,
        thresholds: Sequence[float] | None = None,
        n_thresholds: int = N_THRESHOLDS,
        tolerance: float = TOLERANCE,
        max_predictions: int | None = MAX_PREDICTIONS,
    ):
        self.thresholds = None if thresholds is None else np.asarray(thresholds, np.float64)
        self.n_thresholds = n_thresholds
        self.tolerance = tolerance
        self.max_predictions = max_predictions
        self._images: list[tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, int]]] = []

    def add(self, pred_lines, scores, gt_lines, image_size: tuple[int, int]) -> None:
        """Add one image: (P,2,2) lines, (P,) scores, (G,2,2) GT, all in original pixels;
        image_size (w, h)."""
        pred_lines = np.asarray(pred_lines, np.float64).reshape(-1, 2, 2)
        scores = np.asarray(scores, np.float64).reshape(-1)
        order = order_predictions(scores, self.max_predictions)
        gt_lines = np.asarray(gt_lines, np.float64).reshape(-1, 2, 2)
        self._images.append((pred_lines[order], scores[order], gt_lines, tuple(image_size)))

    def threshold_list(self) -> np.ndarray:
        """Thresholds, descending: the given ones, or distinct score quantiles."""
        if self.thresholds is not None:
            return np.sort(self.thresholds)[::-1]
        scores = np.concatenate([im[1] for im in self._images]) if self._images else np.zeros(0)
        if scores.size == 0:
            return np.zeros(0)
        q = np.linspace(0.0, 1.0, self.n_thresholds)
        return np.unique(np.quantile(scores, q, method="inverted_cdf"))[::-1]

    def __len__(self) -> int:
        return len(self._images)

    def compute(self, progress=None, counts=None) -> dict:
        """``{"APH", "FH"}`` x100 and ``curve``: (thresholds (T,), recall (T,), precision (T,)),
        with thresholds descending (recall ascending). ``progress()`` is called per image;
        ``counts`` replaces :func:`image_counts` (same signature; for benchmarks)."""
        counts = counts or image_counts
        thresholds = self.threshold_list()
        tp = np.zeros(len(thresholds), np.int64)
        n_pred = np.zeros(len(thresholds), np.int64)
        n_gt = 0
        for pred, scores, gt, size in self._images:
            t_i, p_i, g_i = counts(pred, scores, gt, size, thresholds, self.tolerance)
            tp += t_i
            n_pred += p_i
            n_gt += g_i
            if progress is not None:
                progress()
        keep = n_pred > 0
        thresholds, tp, n_pred = thresholds[keep], tp[keep], n_pred[keep]
        recall = tp / max(n_gt, 1)
        precision = tp / np.maximum(n_pred, 1)
        if n_gt == 0 or len(thresholds) == 0:
            aph = fh = 0.0
        else:
            aph, fh = 100.0 * voc_ap(recall, precision), 100.0 * max_f(recall, precision)
        return {"APH": aph, "FH": fh, "curve": (thresholds, recall, precision)}
