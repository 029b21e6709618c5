import numpy as np

from elsd_core.data.clutter import add_clutter, blob_outlines, visible_parts


def test_visible_parts_cuts_lines_under_the_mask():
    hidden = np.zeros((50, 100), bool)
    hidden[:, 40:60] = True  # a vertical band
    lines = np.array(
        [
            [[10, 10], [90, 10]],  # crosses the band: two pieces
            [[10, 30], [30, 30]],  # left of it: unchanged
            [[45, 5], [55, 45]],  # inside it: gone
            [[36, 40], [50, 40]],
        ],
        np.float32,
    )  # 3.5 visible px: dropped
    out = visible_parts(lines, hidden, min_length=4.0)
    assert len(out) == 3
    np.testing.assert_array_equal(out[2], lines[1])
    left, right = sorted(out[:2], key=lambda s: s[:, 0].min())
    assert left[:, 0].min() == 10 and 38.5 <= left[:, 0].max() < 40
    assert 59 <= right[:, 0].min() <= 60.5 and right[:, 0].max() == 90
    np.testing.assert_allclose(np.stack([left, right])[:, :, 1], 10)


def test_visible_parts_of_no_lines():
    assert visible_parts(np.zeros((0, 2, 2)), np.zeros((8, 8), bool)).shape == (0, 2, 2)


def test_blob_outlines_are_closed_curves_around_their_centres():
    rng = np.random.default_rng(0)
    out = blob_outlines(np.array([[50.0, 60.0], [10.0, 10.0]]), np.array([20.0, 5.0]), rng)
    assert out.shape == (2, 64, 2)
    r = np.linalg.norm(out[0] - [50, 60], axis=1)
    assert r.min() > 0.3 * 20 * 0.5 - 1e-3 and r.max() < 20 * 2.5
    # no three consecutive vertices are collinear: the outline bends everywhere
    a, b, c = out[0], np.roll(out[0], -1, 0), np.roll(out[0], -2, 0)
    cross = (b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]
    assert np.abs(cross).min() > 1e-3


def test_add_clutter_changes_the_image_and_keeps_lines_in_it():
    rng = np.random.default_rng(3)
    img = np.full((64, 64, 3), 128, np.uint8)
    lines = rng.uniform(0, 63, (30, 2, 2)).astype(np.float32)
    out, kept = add_clutter(img, lines, np.random.default_rng(1))
    assert out.shape == img.shape and out.dtype == np.uint8
    assert (out != img).any()
    assert kept.dtype == np.float32 and kept.shape[1:] == (2, 2)
    assert (kept >= -1e-3).all() and (kept <= 63 + 1e-3).all()
    # the same generator state gives the same result (training samples are reproducible)
    out2, kept2 = add_clutter(img, lines, np.random.default_rng(1))
    np.testing.assert_array_equal(out, out2)
    np.testing.assert_array_equal(kept, kept2)
