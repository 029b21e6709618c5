import numpy as np
import pytest

from elsd_core.inference.refine_kernels import padded_gradients, walk_endpoint


def gradient_row(support: list[bool], strong: float = 100.0) -> np.ndarray:
    """A padded gradient whose row y = 5 has d/dy = ``strong`` at x = 6 + j where
    ``support[j]``, and 0 elsewhere."""
    gx = np.zeros((12, 24), np.int16)
    gy = np.zeros((12, 24), np.int16)
    for j, ok in enumerate(support):
        gy[5, 6 + j] = strong if ok else 0
    return padded_gradients(gx, gy)


T, F = True, False


@pytest.mark.parametrize("support, expected", [
    ([F, T, T, F, T, F, F, F, T], 4),  # a gap of 3 after index 4 stops the walk there
    ([T, T, T, T, T, T, T, T, T], 8),  # all supported -> the outermost
    ([F, F, F, F, F, F, F, F, F], None),  # none -> the endpoint stays
    ([F, F, F, F, T, T, F, F, F], 5),  # leading misses do not stop the walk
    ([T, F, F, T, F, F, F, T, T], 3),  # a gap of 2 is bridged, 3 is not
])
def test_walk_endpoint_stops_at_the_first_gap(support, expected):
    # endpoint (10, 5), outwards +x, reach 4 px in 9 samples: sample j lies at x = 6 + j,
    # at signed distance j - 4 from the endpoint
    g = gradient_row(support)
    s = walk_endpoint(g, 10.0, 5.0, 1.0, 0.0, 0.0, 1.0, 4.0, 9, 50.0, 3, 0.0, 0.0)
    assert s == (0.0 if expected is None else expected - 4.0)


def test_walk_endpoint_alignment_and_band():
    g = gradient_row([T] * 9)
    g[1:, 1:, 0] = 200  # a strong gradient along the line everywhere: not aligned with the normal
    assert walk_endpoint(g, 10.0, 5.0, 1.0, 0.0, 0.0, 1.0, 4.0, 9, 50.0, 3, 0.0, 0.0) == 4.0
    assert walk_endpoint(g, 10.0, 5.0, 1.0, 0.0, 0.0, 1.0, 4.0, 9, 50.0, 3, 0.577, 0.0) == 0.0
    # the support lies 1 px beside the line: found only with a band of 1 px
    g = gradient_row([T] * 9)
    assert walk_endpoint(g, 10.0, 4.0, 1.0, 0.0, 0.0, 1.0, 4.0, 9, 50.0, 3, 0.0, 0.0) == 0.0
    assert walk_endpoint(g, 10.0, 4.0, 1.0, 0.0, 0.0, 1.0, 4.0, 9, 50.0, 3, 0.0, 1.0) == 4.0
