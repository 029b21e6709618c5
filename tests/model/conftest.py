"""Fixtures shared by the model tests."""
from __future__ import annotations

import pytest
import torch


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
