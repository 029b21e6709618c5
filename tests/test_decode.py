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
