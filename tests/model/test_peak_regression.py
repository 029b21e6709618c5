import pytest
import torch
from torch import nn

from elsd_core.model.peak_regression import regress_at, regression_taps


@pytest.mark.parametrize("channels_last", [False, True])
def test_regress_at_equals_the_transposed_convolution(channels_last):
    torch.manual_seed(0)
    up = nn.ConvTranspose2d(6, 3, kernel_size=4, stride=2, padding=1)
    features = torch.randn(2, 6, 5, 7)
    if channels_last:
        features = features.contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        dense = up(features)  # (2, 3, 10, 14)
    h2, w2 = dense.shape[-2:]
    corners = [0, w2 - 1, (h2 - 1) * w2, h2 * w2 - 1]  # taps outside the input on two sides
    index = torch.stack([torch.tensor(corners + torch.randperm(h2 * w2)[:20].tolist()) for _ in range(2)])
    got = regress_at(features, index, regression_taps(up.weight), up.bias.detach().numpy())
    want = dense.flatten(2).gather(2, index[:, None].expand(-1, 3, -1))
    assert got.shape == (2, 3, 24)
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)


def test_regress_at_refuses_what_it_cannot_compute():
    up = nn.ConvTranspose2d(4, 2, kernel_size=4, stride=2, padding=1)
    taps, bias = regression_taps(up.weight), up.bias.detach().numpy()
    with pytest.raises(ValueError, match="outside"):
        regress_at(torch.randn(1, 4, 3, 3), torch.tensor([[36]]), taps, bias)
    with pytest.raises(ValueError, match="channels"):
        regress_at(torch.randn(1, 5, 3, 3), torch.tensor([[0]]), taps, bias)
    with pytest.raises(ValueError, match="transposed-convolution weight"):
        regression_taps(torch.randn(4, 2, 3, 3))
    assert regression_taps(up.weight).shape == (4, 4, 2, 4)
    empty = regress_at(torch.randn(1, 4, 3, 3), torch.zeros((1, 0), dtype=torch.int64), taps, bias)
    assert empty.shape == (1, 2, 0)
