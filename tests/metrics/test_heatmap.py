"""AP^H / F^H on small rasters computed by hand."""
from __future__ import annotations

import numpy as np
import pytest

from elsd_core.metrics.heatmap import (
    HeatmapAccumulator,
    image_counts,
    match_pixels,
    pixel_graph,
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

    from elsd_core.metrics.heatmap import matched_count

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
