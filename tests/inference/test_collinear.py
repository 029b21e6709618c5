import dataclasses

import cv2
import numpy as np
import pytest

from elsd_core.inference.collinear import _candidates, merge_collinear
from elsd_core.inference.refine import image_gradients
from elsd_core.model.config import RefineConfig

CFG = RefineConfig(enabled=True, merge_gap=8.0)


@pytest.fixture(scope="module")
def grads():
    """A long bright bar (top edge at y = 49.5 from x = 20 to 379) and, to its right,
    two separate boxes whose top edges are collinear (y = 149.5) with a dark gap
    between them (x 200-219)."""
    img = np.full((240, 400), 40, np.uint8)
    img[50:90, 20:380] = 200
    img[150:190, 60:200] = 200
    img[150:190, 220:360] = 200
    return image_gradients(cv2.GaussianBlur(img, (5, 5), 1.0))


def test_pieces_of_one_edge_merge_into_one_segment(grads):
    pieces = np.array(
        [
            [[20.0, 49.5], [120.0, 49.5]],  # gap of 6 px over the edge
            [[126.0, 49.6], [250.0, 49.4]],
            [[240.0, 49.5], [379.0, 49.5]],
        ],
        np.float32,
    )  # overlaps the second
    lines, scores = merge_collinear(pieces, np.array([0.9, 0.8, 0.5]), grads, CFG)
    assert len(lines) == 1 and scores.tolist() == [pytest.approx(0.9)]
    xs = sorted(lines[0, :, 0])
    assert xs[0] == pytest.approx(20, abs=0.5) and xs[1] == pytest.approx(379, abs=0.5)
    assert np.abs(lines[0, :, 1] - 49.5).max() < 0.2


def test_no_merge_across_an_unsupported_gap_or_a_turn_or_when_off(grads):
    boxes = np.array([[[60.0, 149.5], [199.0, 149.5]], [[220.0, 149.5], [359.0, 149.5]]], np.float32)
    lines, _ = merge_collinear(boxes, np.array([0.9, 0.8]), grads, dataclasses.replace(CFG, merge_gap=30.0))
    assert len(lines) == 2  # collinear, 21 px apart, but no edge between them
    turned = np.array([[[20.0, 49.5], [120.0, 49.5]], [[122.0, 49.5], [220.0, 55.0]]], np.float32)  # 3.2 deg
    assert len(merge_collinear(turned, np.array([0.9, 0.8]), grads, CFG)[0]) == 2
    far = np.array([[[20.0, 49.5], [120.0, 49.5]], [[135.0, 49.5], [250.0, 49.5]]], np.float32)  # 15 px gap
    assert len(merge_collinear(far, np.array([0.9, 0.8]), grads, CFG)[0]) == 2
    pieces = far.copy()
    out, _s = merge_collinear(pieces, np.array([0.9, 0.8]), grads, dataclasses.replace(CFG, merge_gap=0.0))
    np.testing.assert_array_equal(out, pieces)


def test_candidates_are_a_superset_of_near_pairs():
    rng = np.random.default_rng(0)
    lines = rng.uniform(0, 200, (60, 2, 2)).astype(np.float32)
    pairs = {tuple(p) for p in _candidates(lines, 6.0, 1.5).tolist()}
    ends = lines.reshape(-1, 2)
    for i in range(60):
        for j in range(i + 1, 60):
            # an endpoint of one within 6 px of the other's segment must be a candidate
            for e, seg in (
                (ends[2 * i], lines[j]),
                (ends[2 * i + 1], lines[j]),
                (ends[2 * j], lines[i]),
                (ends[2 * j + 1], lines[i]),
            ):
                d = seg[1] - seg[0]
                t = np.clip((e - seg[0]) @ d / (d @ d), 0, 1)
                if np.linalg.norm(seg[0] + t * d - e) <= 1.5:
                    assert (i, j) in pairs
