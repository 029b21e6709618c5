import copy

import numpy as np
import pytest
import torch
from torch import nn

from elsd_core.model.frozen import FrozenForward
from elsd_core.model.fuse import fuse_for_inference
from elsd_core.model.onednn import ConvAct, FusedSeparableBlock, OneDNNConvAct, fuse_pointwise, onednn_available

needs_onednn = pytest.mark.skipif(not onednn_available(), reason="this PyTorch has no oneDNN fused convolution")


@pytest.fixture
def tiny_image() -> np.ndarray:
    """A 96x80 RGB image with a bright rectangle (edges to detect)."""
    img = np.full((80, 96, 3), 40, np.uint8)
    img[20:60, 25:75] = 200
    return img


@pytest.fixture
def fused_tiny(trained_like):
    """The tiny network with non-trivial BatchNorm statistics, fused for inference as
    ``Detector`` fuses it (without the centerness head, channels-last)."""
    net = fuse_for_inference(trained_like(input_size=64), centerness=False)
    return net.to(memory_format=torch.channels_last)


def test_conv_act_is_conv_plus_other_then_relu():
    torch.manual_seed(0)
    conv = nn.Conv2d(4, 6, 3, padding=1)
    x, other = torch.randn(2, 4, 9, 7), torch.randn(2, 6, 9, 7)
    with torch.no_grad():
        torch.testing.assert_close(ConvAct(conv, relu=True)(x, other), torch.relu(conv(x) + other))
        torch.testing.assert_close(ConvAct(conv, relu=False)(x), conv(x))
        assert (ConvAct(conv, relu=True)(x) >= 0).all()


@needs_onednn
@pytest.mark.parametrize(
    "relu, groups, stride, dilation, bias",
    [(True, 1, 1, 1, True), (False, 1, 2, 1, True), (True, 4, 1, 2, False), (True, 8, 2, 1, True)],
)
def test_onednn_conv_act_gives_the_conv_act(relu, groups, stride, dilation, bias):
    torch.manual_seed(1)
    conv = nn.Conv2d(8, 8, 3, stride, padding=dilation, dilation=dilation, groups=groups, bias=bias).eval()
    plain, fused = ConvAct(conv, relu), OneDNNConvAct(conv, relu)
    for shape in ((1, 8, 13, 17), (2, 8, 64, 48)):  # not the layout's nominal size
        x = torch.randn(*shape).to(memory_format=torch.channels_last)
        with torch.no_grad():
            want = plain(x)
            other = torch.randn_like(want)
            torch.testing.assert_close(fused(x), want, atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(fused(x, other), plain(x, other), atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(fused(x.contiguous()), want, atol=1e-5, rtol=1e-5)


@needs_onednn
def test_fuse_pointwise_keeps_every_map_eager_and_frozen(assert_same_maps, fused_tiny):
    net = fused_tiny
    rewritten = fuse_pointwise(copy.deepcopy(net))
    # every separable block, the decoder's skip additions and the heads' first layer
    blocks = [m for m in rewritten.modules() if isinstance(m, FusedSeparableBlock)]
    assert len(blocks) == 6 + 2  # 3 stages x 2, and one in each decoder block
    assert isinstance(rewritten.fused_heads.first, OneDNNConvAct)
    assert all(isinstance(b.skip, OneDNNConvAct) for b in rewritten.backbone.decoder.blocks)
    assert not any(type(m) is ConvAct for m in rewritten.modules())
    for shape in ((2, 3, 64, 64), (1, 3, 96, 64)):
        x = torch.rand(*shape).to(memory_format=torch.channels_last)
        assert_same_maps(
            lambda v: net(v, normalized=True, dense_regression=False),
            lambda v: rewritten(v, normalized=True, dense_regression=False),
            x,
            atol=1e-5,
            rtol=1e-5,
        )
    frozen = FrozenForward(rewritten, normalized=True)
    x = torch.rand(1, 3, 64, 64).to(memory_format=torch.channels_last)
    with torch.inference_mode():
        for _ in range(3):  # eager, then traced and frozen, then the graph again
            got = frozen(x, descriptors=True)
        want = net(x, normalized=True)
    assert [g for g, _ in frozen._graphs.values()] != [None]  # traced, not eager
    for k in want:
        torch.testing.assert_close(got[k], want[k], atol=1e-5, rtol=1e-5)


def test_fuse_pointwise_refuses_what_it_cannot_rewrite(monkeypatch, fused_tiny):
    from elsd_core.model import onednn

    with pytest.raises(ValueError, match="eval mode"):
        fuse_pointwise(copy.deepcopy(fused_tiny).train())
    monkeypatch.setattr(onednn, "onednn_available", lambda: False)
    with pytest.raises(RuntimeError, match="no oneDNN"):
        fuse_pointwise(fused_tiny)


@needs_onednn
def test_detector_runs_the_onednn_copy_and_keeps_its_plain_network(tiny_image, monkeypatch):
    from elsd_core.inference.detector import Detector

    kw = dict(device="cpu", input_size=64, threshold=0.0, max_lines=40)
    det = Detector.random("tiny", **kw)
    assert any(isinstance(m, OneDNNConvAct) for m in det.forward_net.modules())
    assert not any(isinstance(m, OneDNNConvAct) for m in det.net.modules())  # exportable
    monkeypatch.setattr(Detector, "_onednn_copy", lambda self: self.net)
    plain = Detector.random("tiny", **kw)
    assert plain.forward_net is plain.net
    a, b = det.detect(tiny_image, descriptors=True), plain.detect(tiny_image, descriptors=True)
    assert len(a["lines"]) == len(b["lines"]) == 40
    np.testing.assert_allclose(a["lines"], b["lines"], atol=1e-3)
    np.testing.assert_allclose(a["scores"], b["scores"], atol=1e-5)
    np.testing.assert_allclose(a["descriptors"], b["descriptors"], atol=1e-4)


def test_detector_falls_back_to_the_plain_network_when_the_rewrite_fails(monkeypatch, tiny_image):
    from elsd_core.inference.detector import Detector
    from elsd_core.model import onednn

    monkeypatch.setattr(onednn, "onednn_available", lambda: True)

    def broken(net):
        raise RuntimeError("no such operation")

    monkeypatch.setattr(onednn, "fuse_pointwise", broken)
    with pytest.warns(RuntimeWarning, match="no such operation"):
        det = Detector.random("tiny", device="cpu")
    assert det.forward_net is det.net
    assert det.detect(tiny_image)["lines"].ndim == 3
