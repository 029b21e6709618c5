import copy

import pytest
import torch

from elsd_core.model.config import preset
from elsd_core.model.elsd import ELSD
from elsd_core.model.fuse import fuse_for_inference
from elsd_core.model.fuse_heads import FusedDetectorHeads


def _trained_like(config):
    """A network whose heads have non-trivial weights and biases (not the init's)."""
    torch.manual_seed(0)
    net = ELSD(config).eval()
    with torch.no_grad():
        for name, p in net.named_parameters():
            if name.startswith(("midpoint", "centerness", "geometry", "offset")):
                p.add_(torch.randn_like(p) * 0.05)
    return net


@pytest.mark.parametrize("encoding", ["doubled", "direct"])
def test_fused_heads_give_the_separate_heads_maps(encoding, assert_same_maps):
    net = _trained_like(preset("tiny", input_size=64, angle_encoding=encoding))
    fused = fuse_for_inference(copy.deepcopy(net))
    assert isinstance(fused.fused_heads, FusedDetectorHeads)
    assert_same_maps(net, fused, torch.rand(2, 3, 64, 64), atol=1e-5, rtol=1e-4)
    # The separate heads stay (unused), with their original keys.
    heads = ("midpoint.", "centerness.", "geometry.", "offset.")
    assert {k for k in net.state_dict() if k.startswith(heads)} <= set(fused.state_dict())


def test_deformable_heads_are_left_separate():
    net = ELSD(preset("tiny", input_size=64, deformable=True)).eval()
    assert fuse_for_inference(net).fused_heads is None
    with pytest.raises(ValueError, match="plain first convolution"):
        FusedDetectorHeads(net.midpoint, net.centerness, net.geometry, net.offset)


def test_heads_fused_without_centerness_give_the_other_maps():
    net = _trained_like(preset("tiny", input_size=64))
    fused = fuse_for_inference(copy.deepcopy(net), centerness=False)
    x = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        a, b = net(x), fused(x)
    assert "cen_logits" in a and "cen_logits" not in b
    assert set(b) == set(a) - {"cen_logits"}
    for k in b:
        torch.testing.assert_close(b[k], a[k], atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("encoding,centerness", [("doubled", False), ("direct", True)])
def test_regression_at_given_pixels_equals_the_dense_maps(encoding, centerness):
    from elsd_core.inference.decode import gather_maps

    net = _trained_like(preset("tiny", input_size=64, angle_encoding=encoding))
    fused = fuse_for_inference(net, centerness=centerness)
    x = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        dense, peaks = fused(x), fused(x, dense_regression=False)
    local = {"mid_logits", "cen_logits"} & set(dense)
    assert set(peaks) == local | {"regression_features", "desc_map"}
    for k in local:
        torch.testing.assert_close(peaks[k], dense[k], atol=1e-5, rtol=1e-4)
    index = torch.stack([torch.randperm(32 * 32)[:50] for _ in range(2)])
    index[:, 0] = 0  # a corner, whose taps fall partly outside the features
    at = fused.regression_at(peaks, index)
    regression = {"length", "offset", "angle"} | ({"angle_vec"} if encoding == "doubled" else set())
    assert set(at) == regression
    want = gather_maps(dense, index, tuple(at))
    for k in at:
        torch.testing.assert_close(at[k], want[k], atol=1e-5, rtol=1e-4)


def test_only_fused_heads_compute_the_regression_at_given_pixels():
    net = ELSD(preset("tiny", input_size=64)).eval()
    with pytest.raises(ValueError, match="fused for inference"):
        net(torch.rand(1, 3, 64, 64), dense_regression=False)
    with pytest.raises(ValueError, match="fused for inference"):
        net.regression_at({}, torch.zeros((1, 1), dtype=torch.int64))
