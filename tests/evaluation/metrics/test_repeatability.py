"""Repeatability under a homography: found lines count, moved ones do not, and lines
leaving the other image are not counted at all."""

from __future__ import annotations

import numpy as np

from elsd_core.data.synthetic.pairs import warp_points
from elsd_core.evaluation.metrics.repeatability import nearest_distances, repeatability

SIZE = (200, 100)
H = np.array([[1.2, 0.05, -10.0], [0.02, 1.1, -5.0], [1e-4, 0.0, 1.0]])
LINES = np.array([[[50, 50], [150, 60]], [[30, 20], [32, 80]], [[120, 30], [170, 40]]], float)


def test_exact_copy_is_fully_repeated():
    r = repeatability(LINES, warp_points(LINES, H), H, SIZE, SIZE)
    assert r["counted"] == 6 and r["rep"] == 1.0 and r["loc"] < 1e-9


def test_tolerance_is_the_root_of_summed_squared_endpoint_distances():
    moved = warp_points(LINES, H) + np.array([3.0, 0.0])  # in image 1: sqrt(3^2 + 3^2) px
    np.testing.assert_allclose(nearest_distances(LINES, moved, H, SIZE), np.sqrt(18))
    shift = np.array([[1.0, 0, 3.0], [0, 1.0, 0], [0, 0, 1.0]])  # the same both ways
    assert repeatability(LINES, LINES + [6.0, 0], shift, SIZE, SIZE, tolerance=4.3)["rep"] == 1.0
    assert repeatability(LINES, LINES + [6.0, 0], shift, SIZE, SIZE, tolerance=4.2)["rep"] == 0.0
    # The endpoint order of a line does not matter.
    assert repeatability(LINES, warp_points(LINES, H)[:, ::-1], H, SIZE, SIZE)["rep"] == 1.0


def test_lines_leaving_the_other_image_are_not_counted():
    outside = np.array([[[190, 90], [199, 99]]], float)  # maps beyond image 1's frame
    assert len(nearest_distances(outside, LINES, H, SIZE)) == 0
    r = repeatability(np.concatenate([LINES, outside]), warp_points(LINES, H), H, SIZE, SIZE)
    assert r["counted"] == 6 and r["rep"] == 1.0
    assert repeatability(LINES, np.zeros((0, 2, 2)), H, SIZE, SIZE)["rep"] == 0.0
