import torch

from elsd_core.model.config import LinePoolingConfig
from elsd_core.model.pooling import LinePooling, line_sample_grid


def test_sample_grid_geometry():
    cfg = LinePoolingConfig(samples_along=5, samples_across=3, width=2.0)
    lines = torch.tensor([[[10.0, 0.0], [0.0, 0.0]]])  # horizontal, reversed order
    g = line_sample_grid(lines, cfg)
    assert g.shape == (1, 5, 3, 2)
    # Canonical order: from (10, 0) (angle 0 points to +x from the centre) to (0, 0).
    torch.testing.assert_close(g[0, :, 1, 0], torch.tensor([10.0, 7.5, 5.0, 2.5, 0.0]))
    torch.testing.assert_close(g[0, 0, :, 1].abs(), torch.tensor([1.0, 0.0, 1.0]))


def test_descriptor_independent_of_endpoint_order_and_batch():
    torch.manual_seed(0)
    cfg = LinePoolingConfig()
    pool = LinePooling(8, 16, cfg)
    desc_map = torch.randn(2, 8, 32, 32)
    lines = torch.tensor([[[3.0, 4.0], [20.0, 25.0]], [[5.0, 30.0], [28.0, 2.0]]])
    a = pool(desc_map, [lines, lines[:1]])
    b = pool(desc_map, [lines.flip(1), torch.zeros(0, 2, 2)])
    torch.testing.assert_close(a[0], b[0])
    assert b[1].shape == (0, 16)
    # Different images give different descriptors for the same segment.
    assert (a[0][0] - a[1][0]).abs().max() > 1e-3
