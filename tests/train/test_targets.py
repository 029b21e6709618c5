import math

import numpy as np
import pytest

from elsd_core.geometry.lines import clip_segments, segments_to_cal
from elsd_core.inference.decode import decode, split_valid
from elsd_core.model.config import DecodeConfig
from elsd_core.train.targets import make_targets, targets_as_maps


def random_lines(rng, n, size, min_len=3.0, max_len=None, min_mid_gap=2.0):
    """Random segments with midpoints at least ``min_mid_gap`` apart (so each keeps its
    own midpoint pixel), including ones that run past the border."""
    max_len = max_len or size * 1.2
    out = []
    while len(out) < n:
        c = rng.uniform(-0.1 * size, 1.1 * size, 2)
        a = rng.uniform(0, math.pi)
        l = rng.uniform(min_len, max_len)
        d = 0.5 * l * np.array([math.cos(a), math.sin(a)])
        seg, keep = clip_segments(np.array([[c + d, c - d]]), (size, size), min_length=min_len)
        if not keep[0]:
            continue
        mid = seg[0].mean(0)
        if all(np.linalg.norm(mid - o.mean(0)) >= min_mid_gap for o in out):
            out.append(seg[0])
    return np.array(out, np.float32)


def endpoint_error(pred, gt):
    """Per GT line, the endpoint error (max over the two endpoints, best order) of the
    closest prediction."""
    d1 = np.abs(pred[:, None] - gt[None]).max(-1).max(-1)
    d2 = np.abs(pred[:, None, ::-1] - gt[None]).max(-1).max(-1)
    return np.minimum(d1, d2).min(0)


def round_trip(lines, size):
    t = make_targets(lines, size)
    maps = targets_as_maps(t)
    out = split_valid(decode(maps, DecodeConfig(threshold=0.5, max_lines=1000)))[0]
    return out["lines"].numpy(), out["scores"].numpy()


def test_targets_maps_content():
    lines = np.array([[[10.3, 20.6], [50.3, 20.6]]], np.float32)
    t = make_targets(lines, 64)
    cx, cy = 30.3, 20.6
    assert t["mid"][21, 30] == 1.0 and t["mask"][21, 30] and t["mask"].sum() == 1
    # The other three floor/ceil neighbours are below 1, everything else is 0.
    assert 0 < t["mid"][20, 30] < 1 and 0 < t["mid"][21, 31] < 1 and 0 < t["mid"][20, 31] < 1
    assert (t["mid"] > 0).sum() == 4
    np.testing.assert_allclose(t["offset"][:, 21, 30], [cx - 30, cy - 21], atol=1e-5)
    assert t["angle"][21, 30] == 0.0
    np.testing.assert_allclose(t["length"][21, 30], 40 / 64, rtol=1e-6)
    # Centerness: 1 at the midpoint, falling towards the endpoints, on the line only.
    assert t["cen"][21, 30] > 0.97 and t["cen"][21, 12] < 0.4 and t["cen"][30, 30] == 0
    # sqrt(min(d1,d2)/max(d1,d2)) at a quarter of the line: sqrt(10/30)
    np.testing.assert_allclose(t["cen"][21, 20], math.sqrt(10 / 30), atol=0.03)


def test_round_trip_random_sets(rng):
    size = 128
    for trial in range(5):
        gt = random_lines(rng, 60, size)
        gt, _ = clip_segments(gt, (size, size))
        pred, _ = round_trip(gt, size)
        err = endpoint_error(pred, gt)
        assert len(pred) == len(gt)
        assert err.max() < 1e-3, (trial, err.max())


def test_round_trip_special_lines():
    size = 128
    gt = np.array(
        [
            [[5, 64], [120, 64.2]],  # near-horizontal
            [[64.4, 3], [64.1, 124]],  # near-vertical, crossing the first
            [[20, 20], [22.5, 21]],  # very short
            [[0, 0], [127, 127]],  # long diagonal touching corners
            [[0, 100], [40, 127]],  # touching two borders
            [[127, 10], [90, 40]],  # touching the right border
        ],
        np.float32,
    )
    pred, _ = round_trip(gt, size)
    assert endpoint_error(pred, gt).max() < 1e-3


def test_ncs_removes_fragment_midpoint():
    """A long horizontal line crossed by a vertical one: the fragment from its left end to
    the crossing looks like a line to a midpoint detector. With NCS (P_mid * P_cen^0.5)
    the fragment's midpoint, where the centerness is low, falls under the threshold."""
    size = 100
    gt = np.array([[[10, 30], [90, 30]], [[30, 10], [30, 50]]], np.float32)
    t = make_targets(gt, size)
    frag = (30, 20)  # (row, col) of the midpoint of the fragment (10,30)-(30,30)
    t["mid"][frag] = 0.6  # a false midpoint response, with the fragment's geometry
    t["length"][frag] = 20 / size
    t["angle"][frag] = 0.0
    maps = targets_as_maps(t)
    cfg = DecodeConfig(threshold=0.4)
    with_ncs = split_valid(decode(maps, cfg))[0]["lines"].numpy()
    without = split_valid(decode(maps, DecodeConfig(threshold=0.4, centerness_power=0)))[0]

    def mids(lines):
        return {tuple(np.rint(seg.mean(0)).astype(int)) for seg in lines}

    assert (20, 30) in mids(without["lines"].numpy())
    assert (20, 30) not in mids(with_ncs)
    assert {(50, 30), (30, 30)} <= mids(with_ncs)


def test_empty_targets():
    t = make_targets(np.zeros((0, 2, 2)), (32, 16))
    assert t["mid"].shape == (16, 32) and t["num_lines"] == 0 and not t["mask"].any()
    out = split_valid(decode(targets_as_maps(t), DecodeConfig(threshold=0.5)))[0]
    assert len(out["lines"]) == 0


def test_round_trip_scores_sap_100(rng):
    """GT -> targets -> decoded as a perfect prediction -> back in image pixels: the
    project's own sAP gives 100 at every threshold."""
    from elsd_core.evaluation.metrics.sap import SAPAccumulator
    from elsd_core.geometry.lines import rescale_segments

    size, head = (640, 480), 128
    acc = SAPAccumulator()
    for _ in range(4):
        gt_head = random_lines(rng, 40, head)
        gt_head, _ = clip_segments(gt_head, (head, head))
        pred_head, scores = round_trip(gt_head, head)
        gt = rescale_segments(gt_head, (head, head), size)
        pred = rescale_segments(pred_head, (head, head), size)
        acc.add(pred, scores, gt, size)
    res = acc.compute()
    for key in ("sAP5", "sAP10", "sAP15"):
        assert res[key] == pytest.approx(100.0), key


def test_dense_regression_targets_decode_from_neighbours(rng):
    """reg_radius=1: every pixel of the 3x3 block around a midpoint decodes that segment
    (offsets are relative to each pixel); the midpoint pixel keeps the paper's targets."""
    size = 64
    gt = random_lines(rng, 6, size, min_len=8.0, min_mid_gap=6.0)
    gt, _ = clip_segments(gt, (size, size))
    paper = make_targets(gt, size)
    dense = make_targets(gt, size, reg_radius=1)
    m = paper["mask"]
    assert dense["mask"].sum() > 4 * m.sum() and dense["mask"][m].all()
    for key in ("angle", "length"):
        assert np.array_equal(dense[key][m], paper[key][m]), key
    assert np.array_equal(dense["offset"][:, m], paper["offset"][:, m])
    # Every supervised pixel decodes (pixel + offset, angle, length) exactly to one GT line.
    centers, angles, lengths = segments_to_cal(gt.astype(np.float64))
    ys, xs = np.nonzero(dense["mask"])
    assert len(ys) > 0
    for x, y in zip(xs, ys):
        got = np.array([x, y]) + dense["offset"][:, y, x]
        k = np.linalg.norm(centers - got, axis=1).argmin()
        assert np.linalg.norm(centers[k] - got) < 1e-4
        assert abs(dense["offset"][:, y, x]).max() <= 1.5 + 1e-6
        assert dense["angle"][y, x] == pytest.approx(angles[k] / math.pi, abs=1e-5)
        assert dense["length"][y, x] == pytest.approx(lengths[k] / size, abs=1e-5)


def test_line_angle_targets_cover_line_pixels():
    size = 32
    lines = np.array([[[2, 5], [28, 5]], [[16, 2], [16, 30]]], np.float32)  # a cross
    t = make_targets(lines, size, line_angles=True)
    assert t["line_mask"][5, 2:29].all() and t["line_mask"][2:31, 16].all()
    assert t["line_mask"].sum() == (t["cen"] > 0).sum()
    assert np.allclose(t["angle"][5, 3:10], 0.0)  # horizontal: theta = 0
    assert np.allclose(t["angle"][20:28, 16], 0.5)  # vertical: theta = pi / 2
    assert t["angle"][5, 16] == 0.5  # the longer (vertical) line wins the crossing
    assert not make_targets(lines, size)["line_mask"].any()


def test_midpoints_on_the_border_pixels():
    """Midpoints on the last column / row (and the first) keep their own pixel, and the
    regression block around them is cut at the border, not wrapped to the other side."""
    w, h = 32, 24
    gt = np.array(
        [
            [[31, 4], [31, 20]],  # right border: midpoint (31, 12)
            [[2, 23], [20, 23]],  # bottom border: midpoint (11, 23)
            [[0, 3], [0, 9]],  # left border: midpoint (0, 6)
            [[22, 0], [28, 0]],  # top border: midpoint (25, 0)
        ],
        np.float32,
    )
    mids = [(12, 31), (23, 11), (6, 0), (0, 25)]  # (row, col)
    t = make_targets(gt, (w, h))
    assert (t["mid"] == 1).sum() == 4 and t["mask"].sum() == 4
    for r, c in mids:
        assert t["mid"][r, c] == 1.0 and t["mask"][r, c] and t["cen"][r, c] == 1.0
        np.testing.assert_allclose(t["offset"][:, r, c], 0.0, atol=1e-6)
    out = split_valid(decode(targets_as_maps(t), DecodeConfig(threshold=0.5)))[0]
    assert len(out["lines"]) == 4
    assert endpoint_error(out["lines"].numpy(), gt).max() < 1e-3
    dense = make_targets(gt, (w, h), reg_radius=1)
    ys, xs = np.nonzero(dense["mask"])
    # 3x3 blocks cut to 2x3 / 3x2 by the border: 4 * 6 pixels, each next to its midpoint.
    assert len(ys) == 24
    near = np.abs(np.array(mids)[None] - np.stack([ys, xs], 1)[:, None]).max(-1).min(1)
    assert (near <= 1).all()
