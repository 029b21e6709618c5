import pytest
import torch
from torch import nn

from elsd_core.model.config import PRESETS, preset
from elsd_core.model.deform_conv import DeformConv2d
from elsd_core.model.elsd import ELSD


@pytest.mark.parametrize("name", list(PRESETS))
def test_output_shapes(name):
    torch.manual_seed(0)
    cfg = preset(name)
    model = ELSD(cfg).eval()
    s = 64
    with torch.no_grad():
        out = model(torch.rand(2, 3, s, s))
    hs = s * 2 // cfg.feature_stride
    assert out["mid_logits"].shape == (2, 1, hs, hs)
    assert out["cen_logits"].shape == (2, 1, hs, hs)
    assert out["angle"].shape == (2, 1, hs, hs)
    assert out["length"].shape == (2, 1, hs, hs)
    assert out["offset"].shape == (2, 2, hs, hs)
    assert out["desc_map"].shape == (2, cfg.descriptor_map_channels, hs, hs)
    assert 0 <= out["angle"].min() and out["angle"].max() <= 1 and out["length"].min() >= 0
    lines = [torch.tensor([[[3.0, 4.0], [20.0, 25.0]], [[1.0, 1.0], [1.0, 30.0]]]), torch.zeros(0, 2, 2)]
    desc = model.describe(out["desc_map"], lines)
    assert desc[0].shape == (2, cfg.descriptor_dim) and desc[1].shape == (0, cfg.descriptor_dim)
    torch.testing.assert_close(desc[0].norm(dim=1), torch.ones(2))
    # Without descriptors the branch is skipped.
    assert "desc_map" not in model(torch.rand(1, 3, s, s), descriptors=False)


def test_head_resolution_of_presets():
    assert preset("res34").head_size == 256
    assert preset("lite").head_size == 256 and preset("lite").input_size == 256
    assert preset("tiny").head_size == 128


def test_deform_conv_equals_conv_with_zero_offsets():
    torch.manual_seed(0)
    dc = DeformConv2d(5, 7)
    conv = nn.Conv2d(5, 7, 3, padding=1)
    conv.weight.data.copy_(dc.weight.data)
    conv.bias.data.copy_(dc.bias.data)
    x = torch.randn(2, 5, 9, 11)
    torch.testing.assert_close(dc(x), conv(x), atol=1e-5, rtol=1e-5)
    # Integer offsets shift the sampling: +1 in x for all taps equals the conv of x shifted.
    off = torch.zeros(2, 18, 9, 11)
    off[:, 0::2] = 1.0
    shifted = torch.cat([x[..., 1:], torch.zeros_like(x[..., :1])], -1)
    # (Column 0 differs by construction: there the deformable taps still see x[..., 0].)
    torch.testing.assert_close(dc(x, off)[..., 1:], conv(shifted)[..., 1:], atol=1e-5, rtol=1e-5)


def test_deform_conv_gradients_reach_offsets():
    dc = DeformConv2d(3, 4)
    x = torch.randn(1, 3, 8, 8, requires_grad=True)
    off = torch.full((1, 18, 8, 8), 0.3, requires_grad=True)
    dc(x, off).square().sum().backward()
    assert off.grad is not None and off.grad.abs().sum() > 0 and torch.isfinite(off.grad).all()


def test_batchnorm_fusion_keeps_outputs():
    import copy

    from elsd_core.model.fuse import fuse_batchnorm

    torch.manual_seed(0)
    model = ELSD(preset("tiny")).eval()
    # Non-trivial BatchNorm statistics, as after training.
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
    fused = fuse_batchnorm(copy.deepcopy(model))
    assert sum(isinstance(m, nn.BatchNorm2d) for m in fused.modules()) < sum(
        isinstance(m, nn.BatchNorm2d) for m in model.modules()
    )
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        a, b = model(x), fused(x)
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=1e-4, rtol=1e-4)


def test_descriptors_not_collapsed_at_init():
    """Line pooling on a freshly built network gives distinct descriptors (a collapsed
    start, all descriptors one vector, gives the triplet loss no gradient)."""
    torch.manual_seed(0)
    model = ELSD(preset("tiny")).train()
    out = model(torch.rand(2, 3, 128, 128))
    lines = torch.rand(40, 2, 2) * 60
    d = model.describe(out["desc_map"], [lines])[0].detach()
    sim = d @ d.T
    assert (sim.sum() - 40) / (40 * 39) < 0.9


def test_doubled_angle_encoding():
    """angle_encoding="doubled": ``angle`` is theta / pi of the (cos 2t, sin 2t) output,
    and an unknown encoding is refused."""
    import math

    torch.manual_seed(0)
    model = ELSD(preset("tiny", angle_encoding="doubled")).eval()
    with torch.no_grad():
        out = model(torch.rand(1, 3, 64, 64), descriptors=False)
    vec, theta = out["angle_vec"], out["angle"] * math.pi
    assert vec.shape == (1, 2, 32, 32) and 0 <= out["angle"].min() and out["angle"].max() < 1
    unit = vec / vec.norm(dim=1, keepdim=True)
    torch.testing.assert_close(unit, torch.cat([(2 * theta).cos(), (2 * theta).sin()], 1), atol=1e-5, rtol=0)
    direct = ELSD(preset("tiny", angle_encoding="direct")).eval()
    assert "angle_vec" not in direct(torch.rand(1, 3, 64, 64), descriptors=False)
    with pytest.raises(ValueError, match="angle_encoding"):
        ELSD(preset("tiny", angle_encoding="polar"))


def test_network_refuses_wrong_channels_and_sides():
    import pytest
    import torch

    from elsd_core.model.config import preset
    from elsd_core.model.elsd import ELSD

    net = ELSD(preset("tiny")).eval()
    with torch.no_grad():
        with pytest.raises(ValueError, match=r"\(B, 3, H, W\).*\(1, 1, 64, 64\)"):
            net(torch.zeros(1, 1, 64, 64))  # grey image would pass as if it had 3 channels
        with pytest.raises(ValueError, match="multiples of 32, got 70x70"):
            net(torch.zeros(1, 3, 70, 70))  # gave 36x36 maps before
        with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
            net(torch.zeros(3, 64, 64))
        out = net(torch.zeros(2, 3, 64, 96))  # non-square multiples of 32 are fine
    assert out["mid_logits"].shape[-2:] == (32, 48)


def test_backbone_table_builds_each_name_and_names_them_when_unknown(monkeypatch):
    import dataclasses

    import pytest

    from elsd_core.model import backbone
    from elsd_core.model.config import preset

    cfg = preset("tiny")
    with pytest.raises(ValueError, match="unknown backbone 'nosuch' \\(resnet34, hourglass, tiny, mbv2\\)"):
        backbone.build_backbone(dataclasses.replace(cfg, backbone="nosuch"))
    marker = object()
    monkeypatch.setitem(backbone.BACKBONES, "custom", lambda config: marker)
    assert backbone.build_backbone(dataclasses.replace(cfg, backbone="custom")) is marker
    with pytest.raises(ValueError, match="feature stride 4"):
        backbone.build_backbone(dataclasses.replace(cfg, feature_stride=2))
