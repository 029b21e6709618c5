import pytest
import torch
import torch.nn.functional as F

from elsd_core.inference.decode import max_filter, nms


@pytest.mark.parametrize("kernel", [1, 3, 5])
def test_max_filter_equals_max_pool(kernel):
    x = torch.rand(3, 2, 17, 23)
    x[0, 0, 4, 5] = 5.0  # a peak, and ties on a plateau
    x[1, 1, 8:11, 8:11] = 2.0
    expected = F.max_pool2d(x, kernel, stride=1, padding=kernel // 2)
    assert torch.equal(max_filter(x, kernel), expected)


def test_max_filter_rejects_even_kernels():
    with pytest.raises(ValueError, match="odd"):
        max_filter(torch.rand(1, 1, 8, 8), 4)


def test_nms_keeps_only_local_maxima():
    s = torch.zeros(1, 1, 9, 9)
    s[0, 0, 2, 2], s[0, 0, 2, 3], s[0, 0, 7, 7] = 0.9, 0.5, 0.4
    kept = nms(s, 3)
    assert torch.equal(kept.nonzero()[:, 2:], torch.tensor([[2, 2], [7, 7]]))
    assert torch.equal(nms(s, 1), s)  # kernel 1: no suppression


def _maps(h=16, w=16):
    _yy, _xx = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    return {
        "offset": torch.zeros(1, 2, h, w),
        "angle": torch.zeros(1, 1, h, w),
        "length": torch.full((1, 1, h, w), 0.25),
    }  # 4 head px long, horizontal


def test_line_nms_keeps_the_best_of_near_copies():
    from elsd_core.inference.decode import line_nms

    maps = _maps()
    # A 3x3 block decoding one segment: every pixel's offset points at the centre (8, 8).
    yy, xx = torch.meshgrid(torch.arange(16), torch.arange(16), indexing="ij")
    maps["offset"] = torch.stack([8.0 - xx, 8.0 - yy]).float()[None].clamp(-1.5, 1.5)
    score = torch.zeros(1, 1, 16, 16)
    score[0, 0, 7:10, 7:10] = torch.tensor([[0.5, 0.6, 0.5], [0.6, 0.9, 0.6], [0.5, 0.6, 0.5]])
    kept = line_nms(score, maps, 1.0)
    assert torch.equal(kept.nonzero()[:, 2:], torch.tensor([[8, 8]]))
    assert kept[0, 0, 8, 8] == 0.9


def test_line_nms_keeps_different_segments_at_neighbouring_pixels():
    from elsd_core.inference.decode import line_nms

    maps = _maps()
    score = torch.zeros(1, 1, 16, 16)
    score[0, 0, 8, 8], score[0, 0, 9, 8] = 0.9, 0.8  # parallel, 1 px apart
    assert (line_nms(score, maps, 0.5) > 0).sum() == 2  # 1 px apart: not within 0.5
    assert (line_nms(score, maps, 1.5) > 0).sum() == 1
    maps["angle"][0, 0, 9, 8] = 0.5  # the neighbour vertical: a different segment
    assert (line_nms(score, maps, 1.5) > 0).sum() == 2
    maps["angle"][0, 0, 9, 8] = 1.0  # theta = pi: the same line, endpoints swapped
    assert (line_nms(score, maps, 1.5) > 0).sum() == 1


def test_ncs_without_a_centerness_map():
    from elsd_core.inference.decode import ncs_score

    mid = torch.randn(1, 1, 4, 4)
    torch.testing.assert_close(ncs_score(mid, None, power=0.0), torch.sigmoid(mid))
    with pytest.raises(ValueError, match="centerness"):
        ncs_score(mid, None, power=0.5)


def test_line_nms_angle_tolerance_and_lengths():
    from elsd_core.inference.decode import line_nms

    maps = _maps()
    score = torch.zeros(1, 1, 16, 16)
    score[0, 0, 8, 8], score[0, 0, 8, 9] = 0.9, 0.8  # collinear neighbours
    maps["length"][0, 0, 8, 9] = 0.05  # much shorter: still the same line
    assert (line_nms(score, maps, 0.5) > 0).sum() == 1
    maps["angle"][0, 0, 8, 9] = 5 / 180  # turned by 5 degrees
    assert (line_nms(score, maps, 0.5, angle_deg=10) > 0).sum() == 1
    assert (line_nms(score, maps, 0.5, angle_deg=2) > 0).sum() == 2


def test_decode_lengths_in_units_of_length_norm():
    """A crop-trained model's length map is in units of its crop's head side, whatever the
    size of the maps at inference; without length_norm the longer map side is the unit."""
    import numpy as np

    from elsd_core.inference.decode import decode
    from elsd_core.model.config import DecodeConfig
    from elsd_core.train.targets import make_targets, targets_as_maps

    line = np.array([[[4.0, 10.0], [24.0, 10.0]]], np.float32)  # 20 px, head 32x48
    t = make_targets(line, (48, 32))
    maps = targets_as_maps(t)
    cfg = DecodeConfig(threshold=0.5, centerness_power=0.0)
    out = decode(maps, cfg)
    got = out["lines"][0][out["valid"][0]].numpy()
    np.testing.assert_allclose(np.sort(got[0], axis=0), line[0], atol=1e-3)  # unit: 48
    maps["length"] = maps["length"] * 48 / 32  # the same line in units of a 32 px head
    out = decode(maps, cfg, length_norm=32)
    got = out["lines"][0][out["valid"][0]].numpy()
    np.testing.assert_allclose(np.linalg.norm(got[0, 1] - got[0, 0]), 20, atol=1e-3)


def _random_maps(h, w, seed=0):
    """What an untrained network gives: random logits and geometry (lengths >= 2 px)."""
    g = torch.Generator().manual_seed(seed)
    return {
        "mid_logits": torch.randn(1, 1, h, w, generator=g),
        "cen_logits": torch.randn(1, 1, h, w, generator=g),
        "angle": torch.rand(1, 1, h, w, generator=g),
        "length": 0.1 + 0.2 * torch.rand(1, 1, h, w, generator=g),
        "offset": torch.rand(1, 2, h, w, generator=g) - 0.5,
    }


def test_decode_top_k_is_exactly_max_lines():
    """K = min(max_lines, H*W): exactly the max_lines best NMS peaks, the K-th included."""
    from elsd_core.inference.decode import decode, ncs_score
    from elsd_core.model.config import DecodeConfig

    maps = _random_maps(16, 16)
    peaks = nms(ncs_score(maps["mid_logits"], maps["cen_logits"], 0.5)).flatten()
    ranked = peaks.sort(descending=True).values
    for k in (1, 7, 10):
        out = decode(maps, DecodeConfig(max_lines=k, threshold=0.0))
        assert out["lines"].shape == (1, k, 2, 2)
        assert out["scores"].shape == out["valid"].shape == out["index"].shape == (1, k)
        torch.testing.assert_close(out["scores"][0], ranked[:k])
        assert out["valid"].all()  # all k are peaks above 0
    # More than H*W asked: every pixel, once.
    out = decode(maps, DecodeConfig(max_lines=1000, threshold=0.0))
    assert out["scores"].shape == (1, 256)
    assert sorted(out["index"][0].tolist()) == list(range(256))


def test_decode_threshold_is_strict():
    """valid needs score > threshold: at threshold 0 the pixels NMS zeroed are not lines, so
    a random network gives its peaks only, not max_lines lines."""
    from elsd_core.inference.decode import decode, ncs_score
    from elsd_core.model.config import DecodeConfig

    maps = _random_maps(40, 40)  # 1600 pixels, far fewer local maxima
    n_peaks = int((nms(ncs_score(maps["mid_logits"], maps["cen_logits"], 0.5)) > 0).sum())
    out = decode(maps, DecodeConfig(max_lines=1000, threshold=0.0, min_length=0.0))
    assert out["scores"].shape == (1, 1000)
    assert int(out["valid"].sum()) == n_peaks < 1000
    assert (out["scores"][out["valid"]] > 0).all() and (out["scores"][~out["valid"]] == 0).all()
    # A peak scoring exactly the threshold is dropped: sigmoid(0) = 0.5 with NCS off.
    maps["mid_logits"] = torch.full((1, 1, 8, 8), -20.0)
    maps["mid_logits"][0, 0, 3, 3] = 0.0
    maps["mid_logits"][0, 0, 6, 6] = 0.01
    for key in ("angle", "length", "offset"):
        maps[key] = maps[key][..., :8, :8]
    cfg = DecodeConfig(threshold=0.5, centerness_power=0.0, max_lines=4)
    out = decode(maps, cfg)
    assert out["index"][0, :2].tolist() == [6 * 8 + 6, 3 * 8 + 3]
    assert out["valid"][0].tolist() == [True, False, False, False]


def test_line_nms_ties_go_to_the_earlier_pixel_in_raster_order():
    from elsd_core.inference.decode import line_nms

    def kept(pixels, angle):
        maps = _maps()
        maps["angle"][:] = angle
        score = torch.zeros(1, 1, 16, 16)
        for r, c in pixels:
            score[0, 0, r, c] = 0.9  # equal scores
        out = line_nms(score, maps, 0.5)
        return [tuple(p) for p in out[0, 0].nonzero().tolist()]

    assert kept([(8, 8), (8, 9)], 0.0) == [(8, 8)]  # same row: the left one
    assert kept([(8, 8), (9, 8)], 0.5) == [(8, 8)]  # same column, vertical: the upper one
    # Diagonal neighbours on a 135-degree line: (8, 9) comes first in raster order,
    # although it is the right one of the two.
    assert kept([(8, 9), (9, 8)], 0.75) == [(8, 9)]
    assert kept([(8, 8), (9, 9)], 0.25) == [(8, 8)]


def test_decode_at_the_midpoints_equals_the_dense_decoding():
    import functools

    from elsd_core.inference.decode import decode
    from elsd_core.model.config import DecodeConfig, preset
    from elsd_core.model.elsd import ELSD
    from elsd_core.model.fuse import fuse_for_inference

    torch.manual_seed(0)
    net = fuse_for_inference(ELSD(preset("tiny", input_size=64)).eval(), centerness=False)
    x = torch.rand(2, 3, 64, 64)
    cfg = DecodeConfig(threshold=0.0, max_lines=300, centerness_power=0.0)
    with torch.no_grad():
        dense, peaks = net(x), net(x, dense_regression=False)
        want = decode(dense, cfg, 16.0)
        got = decode(peaks, cfg, 16.0, functools.partial(net.regression_at, peaks))
    assert torch.equal(got["index"], want["index"]) and torch.equal(got["scores"], want["scores"])
    assert torch.equal(got["valid"], want["valid"])
    torch.testing.assert_close(got["lines"], want["lines"], atol=1e-4, rtol=1e-5)
    with pytest.raises(KeyError):  # the dense gather has no maps to read
        decode(peaks, cfg, 16.0)
