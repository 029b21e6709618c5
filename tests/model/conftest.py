"""Fixtures shared by the model tests."""

from __future__ import annotations

import pytest
import torch
from torch import nn


@pytest.fixture
def assert_same_maps():
    """``check(net, rewritten, x, atol, rtol)``: both networks give the same dict of maps
    on the batch ``x`` (the same keys, each map close)."""

    def check(net, rewritten, x: torch.Tensor, atol: float, rtol: float) -> None:
        with torch.no_grad():
            a, b = net(x), rewritten(x)
        assert a.keys() == b.keys()
        for k in a:
            torch.testing.assert_close(b[k], a[k], atol=atol, rtol=rtol)

    return check


@pytest.fixture
def trained_like():
    """:func:`make_trained_like`, for tests."""
    return make_trained_like


def make_trained_like(name: str = "tiny", **kw):
    """An ELSD network in eval mode with non-trivial BatchNorm statistics and biases, as
    after training (a fresh one has identity BatchNorms, which hide folding mistakes)."""
    from elsd_core.model.config import preset
    from elsd_core.model.elsd import ELSD

    torch.manual_seed(0)
    net = ELSD(preset(name, **kw)).eval()
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
                m.bias.uniform_(-0.3, 0.3)
    return net
