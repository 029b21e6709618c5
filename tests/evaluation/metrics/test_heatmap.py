"""AP^H / F^H on small rasters computed by hand."""

from __future__ import annotations

import numpy as np
import pytest

from elsd_core.evaluation.metrics.heatmap import (
    HeatmapAccumulator,
    image_counts,
    match_pixels,
    matched_count,
    pixel_graph,
    prefix_matched_counts,
    rasterize,
)

SIZE = (100, 100)  # diagonal 141.4 -> tolerance 1.414 px


def lines(*segs):
    return np.array(segs, np.float32).reshape(-1, 2, 2)


def pixset(px):
    return {tuple(p) for p in px.tolist()}


def test_rasterize_samples_ceil_length_points_rounded_half_up():
    # length 3 -> 3 points at x = 0, 1.5, 3 -> pixels 0, 2, 3
    px, val = rasterize(lines([[0, 0], [3, 0]]), (10, 10))
    assert pixset(px) == {(0, 0), (2, 0), (3, 0)}
    # length 4 from x=-2: x = -2, -0.67, 0.67, 2 -> -2, -1, 1, 2; outside dropped
    px, _ = rasterize(lines([[-2, 0], [2, 0]]), (10, 10))
    assert pixset(px) == {(1, 0), (2, 0)}
    # a pixel covered by two lines keeps the larger score
    px, val = rasterize(lines([[0, 0], [3, 0]], [[3, 0], [3, 3]]), (10, 10), np.array([0.2, 0.7]))
    assert dict(zip(map(tuple, px.tolist()), val.tolist()))[(3, 0)] == 0.7


def test_match_is_one_to_one_and_maximum():
    assert match_pixels([[0, 0], [1, 0]], [[0, 0]], 1.5) == 1
    # greedy a->c would leave b unmatched; the maximum matching is a->d, b->c
    a, b, c, d = [0, 0], [2, 0], [1, 0], [-1, 0]
    assert match_pixels([a, b], [c, d], 1.0) == 2
    assert match_pixels([a], [[3, 0]], 2.9) == 0


def test_flow_count_equals_scipy_bipartite_matching_on_small_graphs(rng):
    from scipy.sparse.csgraph import maximum_bipartite_matching

    from elsd_core.evaluation.metrics.heatmap import matched_count

    for _ in range(20):
        p = rng.integers(0, 12, (30, 2))
        g = rng.integers(0, 12, (25, 2))
        graph = pixel_graph(p, g, 1.5)
        ref = int((maximum_bipartite_matching(graph, perm_type="column") >= 0).sum())
        assert matched_count(graph) == ref


def test_aph_by_hand():
    gt = lines([[10, 10], [10, 20]])  # y = 10 11 12 13 14 16 17 18 19 20: 10 px
    a = [[10, 10], [10, 14]]  # y = 10 11 13 14: 4 px, all on the GT
    b = [[80, 80], [80, 85]]  # y = 80 81 83 84 85: 5 px, far
    assert len(rasterize(gt, SIZE)[0]) == 10
    tp, n_pred, n_gt = image_counts(lines(a, b), [0.9, 0.5], gt, SIZE, [0.9, 0.5])
    assert (tp.tolist(), n_pred.tolist(), n_gt) == ([4, 4], [4, 9], 10)
    acc = HeatmapAccumulator()
    acc.add(lines(a, b), [0.9, 0.5], gt, SIZE)
    out = acc.compute()
    # points (R, P) = (.4, 1), (.4, 4/9) -> AP = .4, F = 2 * .4 / 1.4
    assert out["APH"] == pytest.approx(40.0)
    assert out["FH"] == pytest.approx(100 * 0.8 / 1.4)
    assert out["curve"][0].tolist() == [0.9, 0.5]


def test_one_to_one_parallel_duplicates():
    gt = lines([[10, 10], [10, 20]])
    pred = lines([[11, 10], [11, 20]], [[9, 10], [9, 20]])  # both within 1.414 of the GT
    tp, n_pred, n_gt = image_counts(pred, [0.9, 0.8], gt, SIZE, [0.9, 0.8])
    assert (tp.tolist(), n_pred.tolist(), n_gt) == ([10, 10], [10, 20], 10)
    # tolerance scales with the diagonal: in a 1000x1000 image both lines still match, in a
    # 50x50 image (tolerance 0.71) neither does
    assert image_counts(pred, [0.9, 0.8], gt, (50, 50), [0.8])[0].tolist() == [0]


def test_pools_counts_over_images():
    gt = lines([[10, 10], [10, 20]])
    acc = HeatmapAccumulator(thresholds=[0.5])
    acc.add(gt, [1.0], gt, SIZE)  # 10/10
    acc.add(np.zeros((0, 2, 2)), [], gt, SIZE)  # 0/10 GT missed
    out = acc.compute()
    _, r, p = out["curve"]
    assert (r.tolist(), p.tolist()) == ([0.5], [1.0])
    assert out["FH"] == pytest.approx(100 * 2 * 0.5 / 1.5)


def test_empty():
    acc = HeatmapAccumulator()
    acc.add(np.zeros((0, 2, 2)), [], lines([[10, 10], [10, 20]]), SIZE)
    assert acc.compute()["APH"] == 0.0
    acc = HeatmapAccumulator()
    acc.add(lines([[10, 10], [10, 20]]), [1.0], np.zeros((0, 2, 2)), SIZE)
    assert acc.compute()["APH"] == 0.0


def _reference_prefix_counts(graph, prefix_sizes):
    """Slow exact reference: one scipy Hopcroft-Karp matching per prefix, from scratch."""
    from scipy.sparse.csgraph import maximum_bipartite_matching

    out = []
    for k in prefix_sizes:
        sub = graph[: int(k)]
        if sub.shape[0] == 0 or sub.nnz == 0:
            out.append(0)
            continue
        out.append(int((maximum_bipartite_matching(sub, perm_type="column") >= 0).sum()))
    return out


def test_prefix_counts_equal_one_matching_per_prefix_on_random_graphs(rng):
    """The one-solve counts of nested prefixes equal a from-scratch maximum matching of
    each prefix, on random clustered pixel sets (many ties and contested GT pixels), with
    prefix sizes in any order, repeated, 0, at the ends and past the end."""
    for trial in range(60):
        n_pred, n_gt = rng.integers(1, 60), rng.integers(1, 40)
        side = int(rng.integers(4, 14))
        p = rng.integers(0, side, (n_pred, 2))
        g = rng.integers(0, side, (n_gt, 2))
        graph = pixel_graph(p, g, float(rng.choice([1.0, 1.5, 2.0, 3.0])))
        sizes = rng.integers(0, n_pred + 1, int(rng.integers(1, 12)))
        sizes = np.concatenate([sizes, [n_pred, 0, 1, n_pred + 5]])
        rng.shuffle(sizes)
        got = prefix_matched_counts(graph, sizes).tolist()
        assert got == _reference_prefix_counts(graph, sizes), trial
        # every prefix size at once (each row its own block) and the flow count agree too
        every = np.arange(n_pred + 1)
        assert prefix_matched_counts(graph, every).tolist() == _reference_prefix_counts(graph, every), trial
        assert prefix_matched_counts(graph, [n_pred])[0] == matched_count(graph)


def test_prefix_counts_where_greedy_order_matters():
    # rows 0, 1 both see only GT 0; row 2 sees GT 0 and GT 1: the best matching of all rows
    # (size 2) need not be a best matching of the prefix [0, 1] -- the counts must still be
    # maximal for each prefix: 1, 1, 2.
    from scipy.sparse import csr_matrix

    graph = csr_matrix(np.array([[1, 0], [1, 0], [1, 1]], np.int8))
    assert prefix_matched_counts(graph, [1, 2, 3]).tolist() == [1, 1, 2]
    # row 0 can take either GT pixel; row 1 only GT 0 -> prefix 1: 1, prefix 2: 2
    graph = csr_matrix(np.array([[1, 1], [1, 0]], np.int8))
    assert prefix_matched_counts(graph, [2, 1, 0]).tolist() == [2, 1, 0]
    assert prefix_matched_counts(csr_matrix((3, 0), dtype=np.int8), [1, 3]).tolist() == [0, 0]


def test_image_counts_equal_one_max_flow_per_threshold(rng):
    """image_counts on random segments against the per-threshold reference: rasterise, then
    one max flow of the predicted pixels with score >= t, for every threshold."""
    size = (60, 45)
    tol = 0.01 * float(np.hypot(*size)) * 3  # 3 % of the diagonal: dense contested graphs
    for trial in range(8):
        pred = rng.uniform(-5, 65, (int(rng.integers(1, 25)), 2, 2))
        scores = rng.choice(np.linspace(0.1, 1.0, 7), len(pred))  # ties between lines
        gt = rng.uniform(0, 60, (int(rng.integers(1, 10)), 2, 2))
        thresholds = np.unique(np.concatenate([scores, rng.uniform(0, 1.1, 5)]))[::-1]
        tp, n_pred, n_gt = image_counts(pred, scores, gt, size, thresholds, 0.03)
        pred_px, act = rasterize(pred, size, scores)
        gt_px, _ = rasterize(gt, size)
        assert n_gt == len(gt_px)
        for t, tp_t, n_t in zip(thresholds, tp, n_pred):
            keep = act >= t
            assert n_t == keep.sum()
            assert tp_t == match_pixels(pred_px[keep], gt_px, tol), (trial, t)
