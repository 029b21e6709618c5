import numpy as np

from elsd_core.io.viz import distinct_colors, draw_lines, draw_matches, save_png, score_colors


def test_draw_lines_shape_and_colour():
    img = np.zeros((30, 40, 3), np.uint8)
    lines = np.array([[[2, 15], [37, 15]]], np.float32)
    out = draw_lines(img, lines, np.array([1.0]))
    assert out.shape == (30, 40, 3) and out.dtype == np.uint8
    r, g, b = out[15, 20].tolist()
    top = score_colors(np.array([1.0]))[0]  # turbo's top end is red
    assert top[0] > top[1] + 50 and r > g + 50 and r > b + 50
    assert out[2, 20].tolist() == [0, 0, 0]
    assert draw_lines(img, np.zeros((0, 2, 2)), np.zeros(0)).shape == (30, 40, 3)


def test_draw_matches_and_save(tmp_path):
    a = np.zeros((30, 40, 3), np.uint8)
    b = np.zeros((50, 20, 3), np.uint8)
    l0 = np.array([[[1, 1], [30, 20]], [[5, 5], [5, 25]]], np.float32)
    l1 = np.array([[[1, 1], [15, 40]]], np.float32)
    out = draw_matches(a, b, l0, l1, np.array([0, -1]))
    assert out.shape == (50, 40 + 10 + 20, 3)
    big = draw_matches(np.zeros((3000, 2000, 3), np.uint8), b, l0, l1, np.array([-1, -1]), max_side=600)
    assert big.shape[0] == 600
    save_png(tmp_path / "sub" / "x ü.png", out)
    assert (tmp_path / "sub" / "x ü.png").read_bytes()[:4] == b"\x89PNG"
    assert distinct_colors(0).shape == (0, 3) and len({tuple(c) for c in distinct_colors(5)}) == 5


def test_colour_map_spans_the_score_range_and_has_a_legend():
    top, bottom = score_colors(np.array([1.0]))[0], score_colors(np.array([0.0]))[0]
    # Scores of a real detector (0.3 .. 0.9): the best line gets the top colour, the worst
    # the bottom one.
    colours = score_colors(np.array([0.3, 0.6, 0.9]), 0.3, 0.9)
    assert colours[2].tolist() == top.tolist() and colours[0].tolist() == bottom.tolist()
    assert score_colors(np.array([0.5]), 0.5, 0.5)[0].tolist() == top.tolist()
    img = np.zeros((200, 300, 3), np.uint8)
    lines = np.array([[[10, 20], [150, 20]], [[10, 60], [150, 60]]], np.float32)
    out = draw_lines(img, lines, np.array([0.3, 0.9]))

    def nearest(px):  # the turbo colour closest to a (anti-aliased) line pixel
        lut = score_colors(np.linspace(0, 1, 256))
        return int(np.abs(lut.astype(int) - px.astype(int)).sum(1).argmin())

    # 0.9 (y = 60) is the highest score: the top colour; 0.3 (y = 20) the bottom one.
    assert nearest(out[59:62, 80].max(0)) > 240 and nearest(out[19:22, 80].max(0)) < 15
    # The legend: a colour bar from bottom to top colour in the bottom-right corner.
    corner = out[150:, 180:].reshape(-1, 3)
    colours_in = {tuple(c) for c in corner.tolist()}
    assert tuple(top.tolist()) in colours_in and tuple(bottom.tolist()) in colours_in
    plain = draw_lines(img, lines, np.array([0.3, 0.9]), legend=False)
    assert not plain[150:, 180:].any() and (out != plain).any()
    # ... labelled with the range: text pixels (white) appear.
    assert (out[150:, 180:] == 255).all(-1).any()
    assert not draw_lines(img, lines)[150:, 180:].any()  # no scores: no legend


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = np.diff(np.r_[0, mask.astype(int), 0])
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def test_draw_matches_readable_with_200_matches():
    """Issue 17, item 8: thin lines coloured by score, only the best ``max_draw`` drawn,
    a colour bar and "showing N of M"."""
    n, step = 200, 5
    ys = step * np.arange(n) + 4.0
    lines = np.stack([np.stack([np.full(n, 50.0), ys], 1), np.stack([np.full(n, 250.0), ys], 1)], 1)
    scores = np.random.default_rng(0).permutation(np.linspace(0.2, 0.95, n)).astype(np.float32)
    img = np.zeros((1000, 300, 3), np.uint8)
    out = draw_matches(img, img, lines, lines, np.arange(n), scores, max_draw=50)
    assert out.shape == (1000, 610, 3)
    # The links cross the white gap between the images: one thin run per drawn match.
    gap = out[:, 305]
    starts, ends = _runs((gap != 255).any(1))
    best50 = np.sort(ys[np.argsort(-scores)[:50]])
    assert len(starts) == 50 and (ends - starts).max() <= 3  # 1 px lines (anti-aliased)
    np.testing.assert_allclose((starts + ends - 1) / 2, best50, atol=1)
    lut = score_colors(np.linspace(0, 1, 256))

    def nearest(px):
        return int(np.abs(lut.astype(int) - px.astype(int)).sum(1).argmin())

    best, worst_drawn = ys[np.argmax(scores)], best50[np.argmin(scores[((best50 - 4) / step).astype(int)])]
    assert nearest(gap[int(best)]) > 240 and nearest(gap[int(worst_drawn)]) < 15
    # Segments are thin too: each line of image 0 is at most 3 rows at x = 100, none merge.
    starts, ends = _runs((out[:, 100] != 0).any(1))
    assert len(starts) == n and (ends - starts).max() <= 3
    # Legend in the bottom-right corner, the count in the top-left one (white text).
    corner = {tuple(c) for c in out[900:, 450:].reshape(-1, 3).tolist()}
    assert tuple(lut[0].tolist()) in corner and tuple(lut[-1].tolist()) in corner
    assert (out[:40, :250] == 255).all(-1).any()
    plain = draw_matches(img, img, lines, lines, np.arange(n), scores, max_draw=50, legend=False)
    assert not (plain[:40, :250] == 255).all(-1).any()
    # All drawn when under the cap; without scores, distinct colours, spread over the list.
    assert len(_runs((draw_matches(img, img, lines, lines, np.arange(n), scores)[:, 305] != 255).any(1))[0]) == n
    starts, _ = _runs((draw_matches(img, img, lines, lines, np.arange(n), max_draw=20)[:, 305] != 255).any(1))
    assert len(starts) == 20 and starts[0] < 10 and starts[-1] > 980
