import pytest
import torch
import torch.nn.functional as F

from elsd_core.decode import max_filter, nms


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
    yy, xx = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    return {"offset": torch.zeros(1, 2, h, w), "angle": torch.zeros(1, 1, h, w),
            "length": torch.full((1, 1, h, w), 0.25)}  # 4 head px long, horizontal


def test_line_nms_keeps_the_best_of_near_copies():
    from elsd_core.decode import line_nms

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
    from elsd_core.decode import line_nms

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
    from elsd_core.decode import ncs_score

    mid = torch.randn(1, 1, 4, 4)
    torch.testing.assert_close(ncs_score(mid, None, power=0.0), torch.sigmoid(mid))
    with pytest.raises(ValueError, match="centerness"):
        ncs_score(mid, None, power=0.5)


def test_line_nms_angle_tolerance_and_lengths():
    from elsd_core.decode import line_nms

    maps = _maps()
    score = torch.zeros(1, 1, 16, 16)
    score[0, 0, 8, 8], score[0, 0, 8, 9] = 0.9, 0.8  # collinear neighbours
    maps["length"][0, 0, 8, 9] = 0.05  # much shorter: still the same line
    assert (line_nms(score, maps, 0.5) > 0).sum() == 1
    maps["angle"][0, 0, 8, 9] = 5 / 180  # turned by 5 degrees
    assert (line_nms(score, maps, 0.5, angle_deg=10) > 0).sum() == 1
    assert (line_nms(score, maps, 0.5, angle_deg=2) > 0).sum() == 2
