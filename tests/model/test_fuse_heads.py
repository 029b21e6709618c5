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
