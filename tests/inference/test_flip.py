import dataclasses

import numpy as np
import pytest

from elsd_core.inference.flip import fuse_flipped, unflip
from elsd_core.model.config import DecodeConfig, override_decoding


def test_unflip_mirrors_about_the_pixel_centres():
    lines = np.array([[[0.0, 1.0], [9.0, 2.0]], [[3.5, 4.0], [4.5, 5.0]]], np.float32)
    out = unflip(lines, 10)
    np.testing.assert_array_equal(out[..., 0], [[9.0, 0.0], [5.5, 4.5]])
    np.testing.assert_array_equal(out[..., 1], lines[..., 1])
    np.testing.assert_array_equal(unflip(out, 10), lines)
    assert lines[0, 0, 0] == 0.0  # the input is left as it was


def test_fuse_pairs_segments_and_halves_the_rest():
    lines = np.array([[[0, 0], [10, 0]], [[50, 50], [60, 60]]], np.float32)
    scores = np.array([0.8, 0.6], np.float32)
    # The first mirrored segment is the first one, endpoints reversed, 0.5 px off; the
    # second pairs with nothing.
    lines_f = np.array([[[10.5, 0], [0.5, 0]], [[100, 100], [110, 100]]], np.float32)
    scores_f = np.array([0.4, 0.9], np.float32)
    out, out_scores = fuse_flipped(lines, scores, lines_f, scores_f, distance=2.0, max_lines=10)
    np.testing.assert_allclose(out_scores, [0.6, 0.45, 0.3])
    np.testing.assert_allclose(out[0], [[0.25, 0], [10.25, 0]])
    np.testing.assert_allclose(out[1], lines_f[1])
    np.testing.assert_allclose(out[2], lines[1])
    # Closer than the distance only: at 0.5 px apart each endpoint, 0.5 does not pair.
    _, apart = fuse_flipped(lines, scores, lines_f, scores_f, distance=0.5, max_lines=10)
    np.testing.assert_allclose(apart, [0.45, 0.4, 0.3, 0.2])
    top, top_scores = fuse_flipped(lines, scores, lines_f, scores_f, distance=2.0, max_lines=2)
    assert len(top) == 2 and np.allclose(top_scores, [0.6, 0.45])


@pytest.mark.parametrize("side", ["image", "mirror"])
def test_fuse_with_an_empty_side(side):
    one = np.array([[[0, 0], [10, 0]]], np.float32), np.array([0.5], np.float32)
    none = np.zeros((0, 2, 2), np.float32), np.zeros(0, np.float32)
    a, b = (none, one) if side == "image" else (one, none)
    lines, scores = fuse_flipped(*a, *b, distance=4.0, max_lines=5)
    np.testing.assert_allclose(lines, one[0])
    np.testing.assert_allclose(scores, [0.25])
    assert lines.dtype == np.float32 and scores.dtype == np.float32


def test_override_decoding_sets_the_flip():
    cfg = DecodeConfig()
    assert not cfg.flip
    assert override_decoding(cfg, flip=True).flip
    assert override_decoding(dataclasses.replace(cfg, flip=True)).flip  # None keeps it


def test_flipping_the_prepared_batch_is_preparing_the_mirrored_image(rng):
    """The detector mirrors the network's input instead of the image: the same thing,
    downscaled by area or not."""
    from elsd_core.inference.detector import Detector

    for size in (64, 128):  # 64: the photo is reduced by area; 128: resized up
        det = Detector.random("tiny", device="cpu", input_size=size)
        img = rng.integers(0, 255, (60, 96, 3), dtype=np.uint8)
        x, _ = det._prepare([img])
        x_m, _ = det._prepare([np.ascontiguousarray(img[:, ::-1])])
        np.testing.assert_allclose(x.flip(3).numpy(), x_m.numpy(), atol=1e-5)


def test_detector_flip_fuses_the_mirrored_pass(rng, monkeypatch):
    import elsd_core.inference.detector as detector

    calls = []
    real = detector.fuse_with_mirror
    monkeypatch.setattr(detector, "fuse_with_mirror", lambda *a: calls.append((len(a[0]), len(a[2][0]))) or real(*a))
    kw = dict(device="cpu", input_size=64, threshold=0.0, max_lines=40, refine=False)
    img = rng.integers(0, 255, (64, 80, 3), dtype=np.uint8)
    plain = _random_detector(**kw).detect(img)
    assert calls == []
    flipped = _random_detector(flip=True, **kw).detect(img)
    assert len(calls) == 1 and calls[0][0] > 0 and calls[0][1] > 0
    assert 0 < len(flipped["lines"]) <= 40 and np.all(np.diff(flipped["scores"]) <= 0)
    assert not np.array_equal(flipped["scores"], plain["scores"])
    xy = flipped["lines"].reshape(-1, 2)
    assert xy.min() >= 0 and xy[:, 0].max() <= 79 and xy[:, 1].max() <= 63


def _random_detector(**kw):
    from elsd_core.inference.detector import Detector

    return Detector.random("tiny", **kw)


def _dense_fusion(lines, scores, lines_f, scores_f, distance, max_lines):
    """fuse_flipped by the definition: every pair's distance, both endpoint orders."""
    a, b = lines.astype(np.float64), lines_f.astype(np.float64)
    same = ((a[:, None, 0] - b[None, :, 0]) ** 2).sum(-1) + ((a[:, None, 1] - b[None, :, 1]) ** 2).sum(-1)
    swap = ((a[:, None, 0] - b[None, :, 1]) ** 2).sum(-1) + ((a[:, None, 1] - b[None, :, 0]) ** 2).sum(-1)
    d = np.minimum(same, swap)
    nearest = d.argmin(1)
    rows = np.arange(len(a))
    paired = d[rows, nearest] <= distance**2
    partner = np.where((swap < same)[rows, nearest][:, None, None], lines_f[nearest][:, ::-1], lines_f[nearest])
    fused = np.where(paired[:, None, None], (lines + partner) / 2, lines)
    fused_scores = np.where(paired, (scores + scores_f[nearest]) / 2, scores / 2)
    alone = d.min(0) > distance**2
    out = np.concatenate([fused, lines_f[alone]]).astype(np.float32)
    out_scores = np.concatenate([fused_scores, scores_f[alone] / 2]).astype(np.float32)
    order = np.argsort(-out_scores, kind="stable")[:max_lines]
    return out[order], out_scores[order]


def test_fusion_equals_the_dense_definition(rng):
    lines = rng.uniform(0, 128, (400, 2, 2)).astype(np.float32)
    lines_f = (lines[rng.permutation(400)] + rng.normal(0, 2, (400, 2, 2))).astype(np.float32)
    lines_f[::3] = lines_f[::3, ::-1]  # a third with their endpoints the other way round
    scores, scores_f = rng.uniform(0, 1, 400).astype(np.float32), rng.uniform(0, 1, 400).astype(np.float32)
    got = fuse_flipped(lines, scores, lines_f, scores_f, 4.0, 1000)
    want = _dense_fusion(lines, scores, lines_f, scores_f, 4.0, 1000)
    assert 400 < len(got[0]) < 700  # most pair up, some do not
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
