"""sAP on hand-computed cases (128x128 images, so the evaluation frame is the pixel frame)."""

from __future__ import annotations

import numpy as np
import pytest

from elsd_core.evaluation.metrics.sap import SAPAccumulator, nearest_gt_tp, segment_distances, voc_ap

S = (128, 128)


def seg(x1, y1, x2, y2):
    return [[x1, y1], [x2, y2]]


GT = np.array([seg(10, 10, 60, 10), seg(20, 40, 20, 100), seg(70, 70, 120, 110)], np.float32)


def run(pred, scores, gt=GT, size=S, **kw):
    acc = SAPAccumulator(**kw)
    acc.add(np.asarray(pred, np.float32).reshape(-1, 2, 2), scores, gt, size)
    return acc.compute()


def test_perfect_prediction_is_100():
    out = run(GT, [0.3, 0.9, 0.5])
    for k in ("sAP5", "sAP10", "sAP15", "msAP", "sF5", "sF10", "sF15"):
        assert out[k] == pytest.approx(100.0)


def test_swapped_endpoints_still_count():
    assert run(GT[:, ::-1], [0.3, 0.9, 0.5])["msAP"] == pytest.approx(100.0)


def test_distance_is_squared_and_min_over_orders():
    p = np.array([seg(0, 0, 10, 0)], float)
    g = np.array([seg(11, 0, 0, 2)], float)  # swapped order: 1 + 4 = 5
    assert segment_distances(p, g)[0, 0] == pytest.approx(5.0)


def test_duplicates_are_false_positives():
    gt = GT[:2]
    pred = np.stack([gt[0], gt[0], gt[1]])
    tp = nearest_gt_tp(segment_distances(pred.astype(float), gt.astype(float)), [5.0])
    assert tp.tolist() == [[True, False, True]]
    # recall .5 .5 1, precision 1 .5 .667 -> AP = .5 * 1 + .5 * 2/3
    assert run(pred, [0.9, 0.8, 0.7], gt)["sAP5"] == pytest.approx(100 * (0.5 + 0.5 * 2 / 3))


def test_nearest_gt_only_no_fallback():
    gt = np.array([seg(0, 10, 20, 10), seg(0, 11.5, 20, 11.5)], np.float32)
    pred = np.array([seg(0, 10, 20, 10), seg(0, 10.5, 20, 10.5)], np.float32)
    # pred 1: d(A) = 0.5, d(B) = 2; A is taken by pred 0 -> FP although B is within 5.
    tp = nearest_gt_tp(segment_distances(pred.astype(float), gt.astype(float)), [5.0])
    assert tp.tolist() == [[True, False]]
    assert run(pred, [0.9, 0.8], gt)["sAP5"] == pytest.approx(50.0)


def test_threshold_is_strict():
    gt = np.array([seg(10, 10, 60, 10)], np.float32)
    pred = np.array([seg(11, 12, 60, 10)], np.float32)  # d = 1 + 4 = 5 exactly
    out = run(pred, [1.0], gt)
    assert out["sAP5"] == 0.0
    assert out["sAP10"] == pytest.approx(100.0)
    assert out["sAP15"] == pytest.approx(100.0)


def test_rescaling_to_128_frame_per_axis():
    gt = np.array([seg(10, 10, 60, 10)], np.float32)
    pred = gt + np.array([4.0, 0.0], np.float32)  # dx = 4 px on both endpoints
    # 256 wide: dx = 2 in the frame, d = 8 -> TP at 10 and 15, FP at 5.
    wide = run(pred, [1.0], gt, size=(256, 128))
    assert (wide["sAP5"], wide["sAP10"]) == (0.0, pytest.approx(100.0))
    # 128 wide: d = 32 -> FP everywhere.
    assert run(pred, [1.0], gt)["sAP15"] == 0.0


def test_empty_predictions_and_empty_gt():
    assert run(np.zeros((0, 2, 2)), np.zeros(0))["msAP"] == 0.0
    # An image without GT contributes FPs only: pooled [FP .95, TP .9] -> AP 50.
    acc = SAPAccumulator()
    acc.add(GT[:1], [0.9], GT[:1], S)
    acc.add(GT[1:2], [0.95], np.zeros((0, 2, 2)), S)
    assert acc.compute()["sAP10"] == pytest.approx(50.0)
    # No GT in the whole dataset: 0 by convention, not an error.
    acc = SAPAccumulator()
    acc.add(GT, [1, 1, 1], np.zeros((0, 2, 2)), S)
    assert acc.compute()["msAP"] == 0.0


def test_cap_keeps_top_1000_by_score():
    gt = GT[:1]
    far = np.tile(np.array(seg(100, 100, 120, 120), np.float32), (1000, 1, 1))
    pred = np.concatenate([far, gt])
    scores = np.concatenate([np.ones(1000), [0.5]])
    assert run(pred, scores, gt)["sAP10"] == 0.0  # the TP is the 1001st
    # Uncapped: recall 1 at precision 1/1001.
    assert run(pred, scores, gt, max_predictions=None)["sAP10"] == pytest.approx(100 / 1001)


def test_voc_ap_all_points():
    assert voc_ap(np.array([0.5, 1.0]), np.array([1.0, 0.5])) == pytest.approx(0.75)
    # precision made monotone from the right: the dip at recall .5 is lifted to .8
    assert voc_ap(np.array([0.25, 0.5, 0.75]), np.array([1.0, 0.5, 0.8])) == pytest.approx(
        0.25 * 1.0 + 0.25 * 0.8 + 0.25 * 0.8
    )


def test_sf_is_max_f_on_curve():
    gt = GT[:2]
    pred = np.stack([gt[0], GT[2] + 30, gt[1]])
    out = run(pred, [0.9, 0.8, 0.7], gt)
    # curve: (R, P) = (.5, 1), (.5, .5), (1, 2/3); F = .667, .5, .8
    assert out["sF10"] == pytest.approx(80.0)


def test_best_threshold_is_the_score_at_max_f():
    from elsd_core.evaluation.metrics.sap import SAPAccumulator

    gt = np.array([[[0, 0], [100, 0]], [[0, 50], [100, 50]]], float)
    far = np.array([[[0, 100], [10, 110]]], float)
    pred = np.concatenate([gt, far])
    acc = SAPAccumulator()
    # Two TPs scored 0.9 and 0.3, an FP in between at 0.5: F is best keeping both TPs
    # (P = 2/3, R = 1, F = 0.8) versus stopping at 0.9 (P = 1, R = 0.5, F = 0.667).
    acc.add(pred, np.array([0.9, 0.3, 0.5]), gt, (128, 128))
    score, f = acc.best_threshold(10)
    assert score == pytest.approx(0.3) and f == pytest.approx(80.0)


def test_gt_of_an_image_without_predictions_counts_in_recall():
    """An image the detector found nothing in still has GT lines: they are missed, so they
    stay in the recall denominator (3 found of 5 -> recall at most 0.6)."""
    acc = SAPAccumulator()
    acc.add(GT, [0.3, 0.9, 0.5], GT, S)  # perfect on the first image
    acc.add(np.zeros((0, 2, 2)), np.zeros(0), GT[:2], S)  # nothing on the second
    assert acc.n_gt == 5 and acc.n_images == 2
    out = acc.compute()
    for t in ("5", "10", "15"):
        assert out[f"sAP{t}"] == pytest.approx(60.0)
        assert out[f"sF{t}"] == pytest.approx(100 * 2 * 0.6 / 1.6)
    r, _ = out["curves"][10.0]
    assert r[-1] == pytest.approx(0.6)
