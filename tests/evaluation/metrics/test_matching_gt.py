"""Ground-truth line correspondences (elsd_core.evaluation.matching_gt) and matching metrics."""

from __future__ import annotations

import json

import numpy as np
import pytest

from elsd_core.evaluation.matching_gt import (
    IGNORE,
    UNMATCHED,
    close_counts,
    gt_from_depth,
    gt_from_homography,
    sample_points,
)
from elsd_core.evaluation.metrics.matching import average_precision, pool_pairs, score_pair


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A 16-frame synthetic ScanNet-format room walk at 160x120 (depth 80x60), ~1 s."""
    from elsd_core.data.scannet import ScanNetScene
    from elsd_core.data.synthetic.writers import write_scannet

    root = write_scannet(
        tmp_path_factory.mktemp("scannet"), frames=16, seed=0, color_size=(160, 120), invalid_fraction=0.0
    )
    return ScanNetScene(root)


def _gt_lines(scene, i):
    d = json.loads((scene.root / "lines" / f"{i}.json").read_text())
    return (
        np.array(d["lines"], np.float32).reshape(-1, 2, 2),
        np.array(d["edge_id"]),
        np.array(d["edge_t"], np.float64).reshape(-1, 2),
    )


def _ambiguous(lines):
    """Lines with another line of the same image within 5 px over > 10 of 50 points: the
    protocol cannot tell them apart (thin boards give parallel edges < 1 px apart here)."""
    s = sample_points(lines, 50)
    c = close_counts(s, np.ones(s.shape[:2], bool), lines)
    np.fill_diagonal(c, 0)
    return ((c > 10) | (c.T > 10)).any(1)


def _depth_gt(scene, i, j, Kd=None):
    l0, _, _ = _gt_lines(scene, i)
    l1, _, _ = _gt_lines(scene, j)
    T = np.linalg.inv(scene.pose(j)) @ scene.pose(i)
    Kd = scene.K_depth if Kd is None else Kd
    return gt_from_depth(l0, l1, scene.depth(i), scene.depth(j), scene.K_color, scene.K_color, Kd, Kd, T)


def _agreement(scene, Kd=None):
    """Depth GT vs. the renderer's 3D edge ids on unambiguous lines, over pairs of frames
    at most 2 apart. precision: GT pairs whose lines share a 3D edge with overlapping
    spans; recall: same-edge pairs whose spans overlap by > 50 % of both lines' spans
    (on lines not IGNORE) that the GT finds."""
    from elsd_core.data.synthetic.pairs import multiview_matches

    n_gt = n_agree = n_ref = n_found = 0
    fr = scene.frames
    amb = {i: _ambiguous(_gt_lines(scene, i)[0]) for i in fr}
    for x in range(len(fr)):
        for y in range(x + 1, min(len(fr), x + 3)):
            i, j = fr[x], fr[y]
            (_, e0, t0), (_, e1, t1) = _gt_lines(scene, i), _gt_lines(scene, j)
            g = _depth_gt(scene, i, j, Kd)
            a0, a1 = amb[i], amb[j]
            ref = multiview_matches(e0, t0, e1, t1)
            ref_set = set(map(tuple, ref.tolist()))
            pred = [(a, int(b)) for a, b in enumerate(g["gt0"]) if b >= 0 and not a0[a] and not a1[b]]
            n_gt += len(pred)
            n_agree += sum(p in ref_set for p in pred)
            s0, s1 = np.sort(t0, 1)[ref[:, 0]], np.sort(t1, 1)[ref[:, 1]]
            ov = np.minimum(s0[:, 1], s1[:, 1]) - np.maximum(s0[:, 0], s1[:, 0])
            strong = ref[(ov > 0.5 * (s0[:, 1] - s0[:, 0])) & (ov > 0.5 * (s1[:, 1] - s1[:, 0]))]
            strong = [
                (a, b)
                for a, b in strong.tolist()
                if not a0[a] and not a1[b] and g["gt0"][a] != IGNORE and g["gt1"][b] != IGNORE
            ]
            n_ref += len(strong)
            n_found += sum(g["gt0"][a] == b for a, b in strong)
    return n_gt, n_agree / max(n_gt, 1), n_ref, n_found / max(n_ref, 1)


def test_depth_gt_agrees_with_renderer_edge_ids(scene):
    # Measured (seed 0): 83 GT pairs, 100 % share a 3D edge; 71 reference pairs, 100 % found.
    n_gt, precision, n_ref, recall = _agreement(scene)
    assert n_gt >= 60 and n_ref >= 50
    assert precision >= 0.95, precision
    assert recall >= 0.90, recall


def test_depth_resolution_is_taken_into_account(scene):
    """Depth is 80x60 for 160x120 colour: using the colour intrinsics to read the depth map
    would read the wrong pixels (and mostly outside the map)."""
    good = _depth_gt(scene, 0, 1)
    bad = _depth_gt(scene, 0, 1, Kd=scene.K_color)
    assert (good["gt0"] >= 0).sum() >= 20
    assert (bad["gt0"] == IGNORE).mean() > 0.5 > (good["gt0"] == IGNORE).mean()


def test_same_view_matches_itself(scene):
    l0, _, _ = _gt_lines(scene, 0)
    d = scene.depth(0)
    g = gt_from_depth(l0, l0, d, d, scene.K_color, scene.K_color, scene.K_depth, scene.K_depth, np.eye(4))
    # every line with depth is its own match (a near-duplicate collects fewer close points)
    known = g["gt0"] != IGNORE
    assert known.mean() > 0.9 and len(l0) >= 100
    np.testing.assert_array_equal(g["gt0"][known], np.flatnonzero(known))


def test_missing_depth_gives_ignore(scene):
    l0, _, _ = _gt_lines(scene, 0)
    l1, _, _ = _gt_lines(scene, 1)
    d0 = scene.depth(0).copy()
    d0[:, : d0.shape[1] // 2] = 0  # left half unknown
    T = np.linalg.inv(scene.pose(1)) @ scene.pose(0)
    g = gt_from_depth(l0, l1, d0, scene.depth(1), scene.K_color, scene.K_color, scene.K_depth, scene.K_depth, T)
    left = l0[:, :, 0].max(1) < 75  # entirely in the left half (x < 79.5)
    right = l0[:, :, 0].min(1) > 85
    assert left.sum() >= 5 and right.sum() >= 5
    assert (g["gt0"][left] == IGNORE).all()
    assert (g["gt0"][right] != IGNORE).mean() > 0.9


def test_no_overlap_no_matches(scene):
    l0, _, _ = _gt_lines(scene, 0)
    l1, _, _ = _gt_lines(scene, 1)
    far = np.eye(4)
    far[0, 3] = 1000.0  # camera 1 a kilometre to the side: nothing projects inside
    g = gt_from_depth(
        l0, l1, scene.depth(0), scene.depth(1), scene.K_color, scene.K_color, scene.K_depth, scene.K_depth, far
    )
    assert (g["gt0"] == UNMATCHED).all() and (g["gt1"] == UNMATCHED).all()
    # A real pair of the walk that the depth overlap estimate puts at 0.
    from elsd_core.data.scannet_pairs import estimate_overlap, relative_pose

    T = relative_pose(scene.pose(1), scene.pose(11))
    assert estimate_overlap(scene.depth(1), scene.depth(11), scene.K_depth, T) == 0.0
    assert (_depth_gt(scene, 1, 11)["gt0"] < 0).all()


def _unique(lines):
    """Drop exact duplicates (two 3D edges can project onto the same segment): between
    identical lines the assignment is a true tie, resolved by position."""
    _, first = np.unique(lines.reshape(len(lines), 4), axis=0, return_index=True)
    return lines[np.sort(first)]


def test_depth_gt_is_symmetric(scene):
    """Swapping the images transposes the labels (equal counts between near-duplicates are
    broken by the closeness of the points, the same both ways)."""
    l0 = _unique(_gt_lines(scene, 2)[0])
    l1 = _unique(_gt_lines(scene, 3)[0])
    T = np.linalg.inv(scene.pose(3)) @ scene.pose(2)
    args = (scene.K_color, scene.K_color, scene.K_depth, scene.K_depth)
    g01 = gt_from_depth(l0, l1, scene.depth(2), scene.depth(3), *args, T)
    g10 = gt_from_depth(l1, l0, scene.depth(3), scene.depth(2), *args, np.linalg.inv(T))
    assert (g01["gt0"] >= 0).sum() >= 10
    np.testing.assert_array_equal(g01["gt0"], g10["gt1"])
    np.testing.assert_array_equal(g01["gt1"], g10["gt0"])


# ----------------------------------------------------------------------------- homography


def _separated_lines():
    """Horizontal lines 20 px apart and vertical lines 25 px apart in a 320x240 image."""
    hor = [[[30 + 7 * k, 20 + 20 * k], [150 + 9 * k, 20 + 20 * k]] for k in range(10)]
    ver = [[[180 + 25 * k, 30 + 5 * k], [180 + 25 * k, 200 - 4 * k]] for k in range(5)]
    return np.array(hor + ver, np.float32)


def test_homography_gt_is_exact_on_a_known_warp():
    from elsd_core.data.synthetic.pairs import homography_pair, sample_homography

    lines = _separated_lines()
    img = np.zeros((240, 320, 3), np.uint8)
    for seed in range(5):
        rng = np.random.default_rng(seed)
        Hm = sample_homography((320, 240), rng, patch=0.9, rotation=0.3)
        pair = homography_pair(img, lines, rng, Hm=Hm)
        g = gt_from_homography(lines, pair["lines1"], Hm, (320, 240), (320, 240))
        expect = np.full(len(lines), UNMATCHED)
        expect[pair["matches"][:, 0]] = pair["matches"][:, 1]
        assert len(pair["matches"]) >= 8
        np.testing.assert_array_equal(g["gt0"], expect)
        # and back: B -> A with the inverse warp gives the transposed labels
        g10 = gt_from_homography(pair["lines1"], lines, np.linalg.inv(Hm), (320, 240), (320, 240))
        np.testing.assert_array_equal(g10["gt0"], g["gt1"])


def test_distance_extent_and_ratio_rules():
    Hm = np.eye(3)
    size = (200, 200)
    a = np.array([[[20, 100], [120, 100]]], np.float32)
    for dy, ok in ((4.0, True), (6.0, False)):
        b = a + np.array([0, dy], np.float32)
        assert bool(gt_from_homography(a, b, Hm, size, size)["gt0"][0] == 0) is ok
    # b covers 30 % of a (a->b 30 % > 20 %, b->a 100 %): a candidate; 15 %: not.
    for frac, ok in ((0.3, True), (0.15, False)):
        b = np.array([[[20, 100], [20 + 100 * frac, 100]]], np.float32)
        assert bool(gt_from_homography(a, b, Hm, size, size)["gt0"][0] == 0) is ok
    # collinear but disjoint: outside the extent, never close
    b = np.array([[[130, 100], [190, 100]]], np.float32)
    assert gt_from_homography(a, b, Hm, size, size)["gt0"][0] == UNMATCHED


def test_one_to_one_prefers_more_close_points():
    size = (200, 200)
    a = np.array([[[20, 100], [120, 100]]], np.float32)
    b = np.array([[[20, 103], [60, 103]], [[20, 101], [120, 101]]], np.float32)
    g = gt_from_homography(a, b, np.eye(3), size, size)
    assert g["gt0"].tolist() == [1] and g["gt1"].tolist() == [UNMATCHED, 0]


def test_empty_inputs():
    size = (100, 100)
    a = np.array([[[10, 10], [90, 10]]], np.float32)
    e = np.zeros((0, 2, 2), np.float32)
    for l0, l1 in ((e, a), (a, e), (e, e)):
        g = gt_from_homography(l0, l1, np.eye(3), size, size)
        assert g["gt0"].shape == (len(l0),) and g["gt1"].shape == (len(l1),)
        assert (g["gt0"] == UNMATCHED).all() and (g["gt1"] == UNMATCHED).all()
        assert g["counts01"].shape == (len(l0), len(l1))
    d = np.ones((10, 10), np.float32)
    K = np.array([[50.0, 0, 49.5], [0, 50, 49.5], [0, 0, 1]])
    g = gt_from_depth(e, a, d, d, K, K, K, K, np.eye(4))
    assert g["gt0"].shape == (0,) and g["gt1"].shape == (1,)
    r = score_pair(np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64), g["gt1"])
    assert r["n_pred"] == 0 and r["n_gt"] == 0
    pooled = pool_pairs([r])
    assert pooled["precision"] == pooled["recall"] == pooled["f_score"] == pooled["ap"] == 0.0
    assert pool_pairs([])["n_pairs"] == 0


# ---------------------------------------------------------------------------- metrics


def test_score_pair_counts_and_ignore():
    gt0 = np.array([0, 1, IGNORE, UNMATCHED, 3])
    gt1 = np.array([0, 1, UNMATCHED, 4, IGNORE])
    m = np.array([0, 2, 3, 1, 4])  # correct, wrong, ignored (a), wrong, ignored (b)
    s = np.array([0.9, 0.8, 0.7, 0.6, 0.5])
    r = score_pair(m, s, gt0, gt1)
    assert (r["n_pred"], r["n_correct"], r["n_gt"], r["n_ignored"]) == (3, 1, 3, 2)
    assert r["correct"].tolist() == [True, False, False]
    p = pool_pairs([r, r])
    assert p["precision"] == pytest.approx(1 / 3) and p["recall"] == pytest.approx(1 / 3)
    assert p["f_score"] == pytest.approx(1 / 3) and p["n_pairs"] == 2


def test_average_precision():
    # ranked correct, wrong, correct with 4 GT: precision 1 up to recall .25, then 2/3 to .5
    assert average_precision(np.array([3, 2, 1.0]), np.array([1, 0, 1], bool), 4) == pytest.approx(
        0.25 * 1 + 0.25 * 2 / 3
    )
    # order by score, not by position
    assert average_precision(np.array([1, 2, 3.0]), np.array([1, 0, 1], bool), 4) == pytest.approx(
        0.25 * 1 + 0.25 * 2 / 3
    )
    assert average_precision(np.array([1.0, 0.5]), np.array([0, 0], bool), 3) == 0.0


def test_hamming_matcher_is_mutual_nn():
    from elsd_core.evaluation.lbd import hamming_distance, match_hamming

    rng = np.random.default_rng(0)
    d0 = rng.integers(0, 256, (30, 32), dtype=np.uint8)
    d1 = np.concatenate(
        [d0[:20] ^ (rng.random((20, 32)) < 0.03).astype(np.uint8), rng.integers(0, 256, (15, 32), dtype=np.uint8)]
    )
    h = hamming_distance(d0, d1)
    m01, s01 = match_hamming(d0, d1)
    m10, _ = match_hamming(d1, d0)
    for i, j in enumerate(m01):  # cross-check: symmetric and mutual nearest in Hamming
        if j >= 0:
            assert m10[j] == i and h[i, j] == h[i].min() == h[:, j].min()
            assert s01[i] == pytest.approx(1 - 2 * h[i, j] / 256)
    assert (m01[:20] == np.arange(20)).all()
    assert set(np.flatnonzero(m10 >= 0)) == set(m01[m01 >= 0].tolist())


def test_average_precision_sorts_by_score():
    """Ranked by score the matches are wrong, correct, correct (AP 2/3 with 2 GT); in the
    order given they would be correct, correct, wrong (AP 1)."""
    scores = np.array([0.2, 0.5, 0.9])
    correct = np.array([True, True, False])
    # recall 0, .5, 1 at precision 0, 1/2, 2/3 -> made monotone: 2/3 over the whole range
    assert average_precision(scores, correct, 2) == pytest.approx(2 / 3)
    r = {"n_pred": 3, "n_correct": 2, "n_gt": 2, "n_ignored": 0, "scores": scores, "correct": correct}
    assert pool_pairs([r])["ap"] == pytest.approx(2 / 3)
    # Pooled over pairs, the ranking is over all matches of all pairs.
    a = score_pair(np.array([0, 1]), np.array([0.1, 0.9]), np.array([0, 0]), np.array([0, 0]))
    b = score_pair(np.array([0]), np.array([0.5]), np.array([0]), np.array([0]))
    assert a["correct"].tolist() == [True, False] and b["correct"].tolist() == [True]
    # pooled ranking: wrong .9, correct .5, correct .1 with 3 GT: precision 2/3 from recall
    # 0 to 2/3 -> 4/9 (in file order correct, wrong, correct it would be 5/9)
    assert pool_pairs([a, b])["ap"] == pytest.approx(4 / 9)


def test_precision_over_predictions_recall_over_gt():
    """4 counted predictions, 1 correct, 2 GT correspondences: P = 1/4, R = 1/2, F = 1/3."""
    gt0 = np.array([0, 1, UNMATCHED, UNMATCHED, UNMATCHED])
    gt1 = np.array([0, 1, UNMATCHED, UNMATCHED])
    m = np.array([0, 2, 3, 1, -1])  # correct, wrong, wrong, wrong, none
    r = score_pair(m, np.array([0.9, 0.8, 0.7, 0.6, 0.5]), gt0, gt1)
    assert (r["n_pred"], r["n_correct"], r["n_gt"]) == (4, 1, 2)
    p = pool_pairs([r])
    assert p["precision"] == pytest.approx(0.25) and p["recall"] == pytest.approx(0.5)
    assert p["f_score"] == pytest.approx(2 * 0.25 * 0.5 / 0.75)
    # the CLI's per-pair row, in percent
    from elsd_core.evaluation.matching import _row

    class _S:
        name0, name1, info = "a", "b", {}

    row = _row(_S(), {"lines": np.zeros((5, 2, 2))}, {"lines": np.zeros((4, 2, 2))}, r)
    assert (row["precision"], row["recall"], row["f_score"]) == (25.0, 50.0, 33.33)
