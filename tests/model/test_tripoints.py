"""Tri-point detector maps (M-LSD's centre and displacement maps read as ELSD's maps)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from elsd_core.inference.decode import decode
from elsd_core.inference.detector import Detector
from elsd_core.model.config import DecodeConfig, RefineConfig, preset
from elsd_core.model.elsd import ELSD
from elsd_core.model.tripoints import CENTER, TriPointMaps, tripoint_maps
from elsd_core.train.losses import detector_loss


def tripoint_config(**overrides):
    """A small tri-point network config (128 input, no refinement, no NCS)."""
    decode_cfg = DecodeConfig(
        threshold=0.05, max_lines=50, centerness_power=0.0, min_length=1.0, refine=RefineConfig(enabled=False)
    )
    fields = dict(
        mlsd_maps=True,
        feature_channels=80,
        detector_heads="tripoints",
        input_size=128,
        keep_aspect=False,
        length_norm=64.0,
        decode=decode_cfg,
    )
    return preset("mbv2", **{**fields, **overrides})


def one_peak_maps(x: int, y: int, d: tuple[float, float, float, float], size: int = 16) -> torch.Tensor:
    """M-LSD maps (1, 16, size, size): one confident centre at (x, y) with displacements d."""
    up = torch.zeros(1, 16, size, size)
    up[:, CENTER] = -10.0
    up[0, CENTER, y, x] = 5.0
    up[0, CENTER + 1 : CENTER + 5, y, x] = torch.tensor(d)
    return up


@pytest.mark.parametrize("d", [(-2.0, 0.4, 2.0, -0.4), (0.3, 3.0, -0.1, -2.5), (1.0, 1.2, -1.4, -0.8)])
def test_decoded_segment_is_the_centre_plus_the_two_displacements(d):
    maps = tripoint_maps(one_peak_maps(6, 9, d), length_norm=64.0)
    out = decode(maps, DecodeConfig(threshold=0.5, centerness_power=0.0, min_length=1.0), length_norm=64.0)
    lines = out["lines"][0][out["valid"][0]].numpy()
    assert lines.shape == (1, 2, 2)
    want = np.array([[6 + d[0], 9 + d[1]], [6 + d[2], 9 + d[3]]], np.float32)
    got = lines[0] if np.abs(lines[0] - want).max() < np.abs(lines[0][::-1] - want).max() else lines[0][::-1]
    np.testing.assert_allclose(got, want, atol=1e-4)


def test_maps_angle_length_and_offset():
    maps = tripoint_maps(one_peak_maps(3, 4, (-3.0, 0.0, 3.0, 0.0), size=8), length_norm=2.0)
    assert maps["length"][0, 0, 4, 3].item() == pytest.approx(3.0)  # rho 6 over norm 2
    assert maps["offset"][0, :, 4, 3].tolist() == [0.0, 0.0]
    assert maps["angle"][0, 0, 4, 3].item() == pytest.approx(0.0, abs=1e-6) or maps["angle"][
        0, 0, 4, 3
    ].item() == pytest.approx(1.0, abs=1e-6)
    vertical = tripoint_maps(one_peak_maps(3, 4, (0.0, -1.0, 0.0, 1.0), size=8), length_norm=2.0)
    assert vertical["angle"][0, 0, 4, 3].item() == pytest.approx(0.5)
    two_theta = 2 * math.pi * 0.5
    np.testing.assert_allclose(vertical["angle_vec"][0, :, 4, 3].numpy(), [math.cos(two_theta), 0.0], atol=1e-6)


def test_config_errors_are_one_line():
    with pytest.raises(ValueError, match="detector_heads must be"):
        ELSD(tripoint_config(detector_heads="lcnn"))
    with pytest.raises(ValueError, match="mbv2 backbone with mlsd_maps"):
        ELSD(tripoint_config(mlsd_maps=False, feature_channels=64))
    with pytest.raises(ValueError, match="positive length_norm"):
        TriPointMaps(0.0)


def test_network_has_no_elsd_heads_and_its_maps_are_the_tripoint_maps():
    torch.manual_seed(0)
    net = ELSD(tripoint_config()).eval()
    assert not hasattr(net, "midpoint") and net.tripoints is not None
    x = torch.rand(1, 3, 128, 96)
    with torch.no_grad():
        out = net(x)
        feat = net.backbone((x - net.mean) / net.std)
        want = tripoint_maps(net.tripoints.upsample(feat[:, -16:]), 64.0)
    assert "cen_logits" not in out and out["desc_map"].shape[-2:] == (64, 48)
    for k, v in want.items():
        torch.testing.assert_close(out[k], v)


def test_checkpoint_detects_alike_frozen_and_plain(tmp_path):
    from elsd_core.model.checkpoint import save_checkpoint

    torch.manual_seed(1)
    cfg = tripoint_config(decode=dataclasses.replace(tripoint_config().decode, threshold=0.0, min_length=0.0))
    net = ELSD(cfg).eval()
    with torch.no_grad():  # untrained displacements are tiny: make every segment ~10 px long
        net.tripoints.upsample.bias[CENTER + 1 : CENTER + 5] = torch.tensor([-5.0, 1.0, 5.0, -1.0])
    path = save_checkpoint(tmp_path / "tp.pt", net, cfg)
    img = (np.random.default_rng(0).random((100, 140, 3)) * 255).astype(np.uint8)
    a = Detector(path, device="cpu", freeze=False).detect(img, descriptors=True)
    frozen = Detector(path, device="cpu")  # oneDNN copy; a graph is traced on a shape's second call
    frozen.detect(img, descriptors=True)
    b = frozen.detect(img, descriptors=True)
    graphs = frozen._forward._graphs.values()
    assert graphs and all(g is not None for g, _ in graphs), "the second call should run a traced graph"
    assert len(a["lines"]) > 10
    np.testing.assert_allclose(a["lines"], b["lines"], atol=1e-3)
    np.testing.assert_allclose(a["descriptors"], b["descriptors"], atol=1e-4)
    assert a["descriptors"].shape == (len(a["lines"]), 64)


def test_detector_loss_without_a_centerness_map():
    torch.manual_seed(2)
    net = ELSD(tripoint_config()).train()
    maps = net(torch.rand(2, 3, 128, 128), descriptors=False)
    h = maps["mid_logits"].shape[-1]
    targets = {
        "mid": torch.zeros(2, 1, h, h),
        "cen": torch.zeros(2, 1, h, h),
        "angle": torch.zeros(2, 1, h, h),
        "length": torch.zeros(2, 1, h, h),
        "offset": torch.zeros(2, 2, h, h),
        "mask": torch.zeros(2, 1, h, h),
        "line_mask": torch.zeros(2, 1, h, h),
    }
    targets["mid"][:, :, 5, 5] = 1.0
    targets["mask"][:, :, 5, 5] = 1.0
    loss = detector_loss(maps, targets)
    assert loss["cen"].item() == 0.0 and torch.isfinite(loss["total"])
    loss["total"].backward()
    assert net.tripoints.upsample.weight.grad.abs().sum() > 0
