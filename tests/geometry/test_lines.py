import math

import numpy as np
import pytest
import torch

from elsd_core.geometry.lines import cal_to_segments, canonical_order, clip_segments, rescale_segments, segments_to_cal


def test_cal_round_trip_and_order_invariance(rng):
    segs = rng.uniform(-50, 300, (200, 2, 2))
    c, a, l = segments_to_cal(segs)
    assert np.all((a >= 0) & (a < math.pi))
    c2, a2, l2 = segments_to_cal(segs[:, ::-1])
    np.testing.assert_allclose(c, c2)
    np.testing.assert_allclose(l, l2)
    np.testing.assert_allclose(a, a2, atol=1e-9)
    back = cal_to_segments(c, a, l)
    # Same segment up to endpoint order.
    d_same = np.abs(back - segs).max((1, 2))
    d_swap = np.abs(back - segs[:, ::-1]).max((1, 2))
    assert np.all(np.minimum(d_same, d_swap) < 1e-9)


def test_cal_known_values():
    segs = np.array([[[0, 0], [10, 0]], [[0, 0], [0, 10]], [[10, 0], [0, 10]]], float)
    _, a, l = segments_to_cal(segs)
    np.testing.assert_allclose(a, [0, math.pi / 2, 3 * math.pi / 4])
    np.testing.assert_allclose(l, [10, 10, math.hypot(10, 10)])
    # Near-horizontal lines pointing left wrap to an angle near 0 or near pi, never pi.
    _, a, _ = segments_to_cal(np.array([[[10, 0], [0, -1e-12]]]))
    assert 0 <= a[0] < math.pi


def test_torch_matches_numpy(rng):
    segs = rng.uniform(0, 100, (50, 2, 2))
    c, a, _l = segments_to_cal(segs)
    ct, at, _lt = segments_to_cal(torch.from_numpy(segs))
    np.testing.assert_allclose(ct.numpy(), c)
    np.testing.assert_allclose(at.numpy(), a)
    np.testing.assert_allclose(canonical_order(torch.from_numpy(segs)).numpy(), canonical_order(segs))


def test_clip_segments():
    segs = np.array(
        [
            [[-10, 5], [20, 5]],  # crosses the left border
            [[2, 2], [8, 8]],  # inside
            [[-5, -5], [-1, -9]],  # outside
            [[5, -10], [5, 30]],  # crosses top and bottom
            [[0, 0], [9, 9]],  # exactly on the corners
        ],
        float,
    )
    out, keep = clip_segments(segs, (10, 10))
    assert keep.tolist() == [True, True, False, True, True]
    np.testing.assert_allclose(out[0], [[0, 5], [9, 5]])
    np.testing.assert_allclose(out[1], segs[1])
    np.testing.assert_allclose(out[2], [[5, 0], [5, 9]])
    np.testing.assert_allclose(out[3], segs[4])
    _, keep = clip_segments(segs, (10, 10), min_length=8.9)
    assert keep.tolist() == [True, False, False, True, True]


def test_rescale_pixel_centres():
    pts = np.array([[[0.0, 0.0], [511.0, 511.0]]])
    out = rescale_segments(pts, (512, 512), (256, 256))
    np.testing.assert_allclose(out, [[[-0.25, -0.25], [255.25, 255.25]]])
    np.testing.assert_allclose(rescale_segments(out, (256, 256), (512, 512)), pts)
    with pytest.raises(TypeError):
        segments_to_cal([[0, 0], [1, 1]])
