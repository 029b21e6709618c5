import copy

import torch

from elsd_core.model.config import preset
from elsd_core.model.elsd import ELSD
from elsd_core.model.fuse import FusedDecoderBlock, fuse_batchnorm, fuse_decoder, fuse_for_inference


def test_fused_decoder_blocks_give_the_blocks_features(trained_like):
    net = trained_like(input_size=64)
    folded = fuse_batchnorm(copy.deepcopy(net))
    fused = fuse_decoder(copy.deepcopy(folded))
    blocks = fused.backbone.decoder.blocks
    assert len(blocks) == 2 and all(isinstance(b, FusedDecoderBlock) for b in blocks)
    # 96 x 64 input: the deepest feature is 6 x 4, so the skips are not all exact doublings
    # of odd sizes; the interpolation commutes with the 1x1 convolution at any size.
    for shape in ((2, 3, 64, 64), (1, 3, 96, 64)):
        x = torch.rand(*shape)
        with torch.no_grad():
            a, b = folded.backbone(x), fused.backbone(x)
        torch.testing.assert_close(b, a, atol=1e-5, rtol=1e-4)


def test_fuse_for_inference_keeps_every_map(assert_same_maps, trained_like):
    net = trained_like(input_size=64)
    fused = fuse_for_inference(copy.deepcopy(net))
    assert isinstance(fused.backbone.decoder.blocks[0], FusedDecoderBlock)
    assert_same_maps(net, fused, torch.rand(2, 3, 64, 64), atol=1e-4, rtol=1e-4)


def test_blocks_that_are_not_separable_stay():
    """The ResNet decoder's blocks start with a 3x3 convolution, which does not commute
    with the interpolation: they are left as they are."""
    net = fuse_batchnorm(ELSD(preset("res34", input_size=64)).eval())
    fuse_decoder(net)
    assert not any(isinstance(m, FusedDecoderBlock) for m in net.modules())


def test_normalized_input_skips_the_networks_normalization(trained_like):
    net = trained_like(input_size=64)
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        a = net(x)
        b = net((x - net.mean) / net.std, normalized=True)
    for k in a:
        torch.testing.assert_close(b[k], a[k], atol=1e-5, rtol=1e-4)
