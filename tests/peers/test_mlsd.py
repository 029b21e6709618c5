"""M-LSD as a peer and teacher: decoding, the weights' loading, and the network's shapes.

The public weights are not in this repository: the tests with them run only where
``ELSD_MLSD_WEIGHTS`` names a folder holding them (or ``../shared/teachers/mlsd`` exists),
and skip with the reason otherwise. The rest use weights written here in the public
files' layout.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

from elsd_core.model.config import preset
from elsd_core.model.elsd import ELSD
from elsd_core.model.mlsd import PREFIXES, MLSDNet, init_backbone_from_mlsd, load_mlsd_net, mlsd_state_dict
from elsd_core.peers.mlsd import MLSD, MLSDConfig, PeerError, decode_centers, nms_centers

WEIGHTS = Path(os.environ.get("ELSD_MLSD_WEIGHTS", Path(__file__).resolve().parents[2] / "../shared/teachers/mlsd"))


def public_layout(net: MLSDNet) -> dict[str, torch.Tensor]:
    """``net``'s state dict under the public weights' names (the inverse renaming)."""
    out = {}
    for key, value in net.state_dict().items():
        for old, new in PREFIXES:
            if key.startswith(new):
                out[old + key[len(new) :]] = value
                break
        else:
            raise AssertionError(f"no public prefix for {key}")
    return out


@pytest.fixture(scope="module")
def fake_weights(tmp_path_factory) -> tuple[Path, MLSDNet]:
    torch.manual_seed(0)
    net = MLSDNet().eval()
    for m in net.modules():  # non-trivial batch-norm statistics
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.1, 0.1)
            m.running_var.uniform_(0.5, 1.5)
    path = tmp_path_factory.mktemp("mlsd") / "fake.pth"
    torch.save(public_layout(net), path)
    return path, net


def test_decode_centers_exact_segments_filtered_and_sorted():
    disp = np.zeros((8, 8, 4), np.float32)
    disp[2, 3] = (-2, 0, 2, 0)  # centre (x 3, y 2): horizontal, length 4
    disp[5, 6] = (0, -1, 0, 1)  # centre (x 6, y 5): vertical, length 2
    disp[1, 1] = (-3, -3, 3, 3)
    centers = np.array([[2, 3], [5, 6], [1, 1]])
    lines, scores = decode_centers(
        centers, np.array([0.5, 0.9, 0.01]), disp, MLSDConfig(threshold=0.05, min_length=1.0)
    )
    # the third is below the threshold; the order is by score
    np.testing.assert_allclose(lines, [[[6, 4], [6, 6]], [[1, 2], [5, 2]]])
    np.testing.assert_allclose(scores, [0.9, 0.5])
    lines, _ = decode_centers(centers, np.array([0.5, 0.9, 0.01]), disp, MLSDConfig(threshold=0.05, min_length=3.0))
    np.testing.assert_allclose(lines, [[[1, 2], [5, 2]]])


def test_nms_centers_keeps_local_maxima_in_order():
    logits = np.full((6, 7), -10.0, np.float32)
    logits[1, 1], logits[1, 2] = 2.0, 1.0  # the second is suppressed by its neighbour
    logits[4, 5] = 3.0
    centers, scores = nms_centers(logits, top_k=2)
    np.testing.assert_array_equal(centers, [[4, 5], [1, 1]])
    np.testing.assert_allclose(scores, 1 / (1 + np.exp([-3.0, -2.0])), rtol=1e-6)


def test_public_layout_loads_into_the_same_network(fake_weights):
    path, net = fake_weights
    loaded = load_mlsd_net(path)
    x = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        a, b = net(x), loaded(x)
    assert a.shape == (1, 16, 32, 48)
    torch.testing.assert_close(a, b)


def test_wrong_weights_are_refused(tmp_path):
    bad = tmp_path / "bad.pth"
    torch.save({"conv.weight": torch.zeros(1)}, bad)
    with pytest.raises(ValueError, match="not M-LSD tiny"):
        mlsd_state_dict(bad)
    with pytest.raises(PeerError, match="not M-LSD tiny"):
        MLSD(bad)
    with pytest.raises(PeerError, match="no M-LSD weights file"):
        MLSD(tmp_path / "missing.pth")
    (tmp_path / "w.onnx").write_bytes(b"x")
    with pytest.raises(PeerError, match=r".pth .PyTorch. or .tflite"):
        MLSD(tmp_path / "w.onnx")


def test_detect_scales_map_pixels_to_the_image(fake_weights, monkeypatch):
    path, _ = fake_weights
    peer = MLSD(path)
    disp = np.zeros((256, 256, 4), np.float32)
    disp[100, 50] = (-10, 0, 10, 0)  # map centre (50, 100), 20 map pixels long

    monkeypatch.setattr(peer, "model", lambda rgb: (np.array([[100, 50]]), np.array([0.8]), disp))
    lines, scores = peer.detect(np.zeros((240, 640, 3), np.uint8))
    # x: map -> 512 input (x2) -> 640 wide (x1.25); y: x2 then x 240 / 512
    np.testing.assert_allclose(lines, [[[100, 93.75], [150, 93.75]]])
    np.testing.assert_allclose(scores, [0.8])
    out = peer.detect_batch([np.zeros((240, 640, 3), np.uint8)])
    np.testing.assert_allclose(out[0]["lines"], lines)


def test_init_backbone_copies_the_encoder_and_decoder(fake_weights):
    path, teacher = fake_weights
    student = ELSD(preset("mbv2")).eval()
    n = init_backbone_from_mlsd(student, path)
    assert n == len([k for k in teacher.state_dict() if not k.startswith(("upsample.", "decoder.block16.conv3"))])
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        feat, _ = teacher.decoder(teacher.encoder(x))
        torch.testing.assert_close(student.backbone(x), feat)
    with pytest.raises(ValueError, match="mbv2 backbone"):
        init_backbone_from_mlsd(ELSD(preset("tiny")), path)


def test_init_backbone_with_maps_appends_the_teachers_maps(fake_weights):
    path, teacher = fake_weights
    student = ELSD(preset("mbv2", mlsd_maps=True, feature_channels=80)).eval()
    n = init_backbone_from_mlsd(student, path)
    assert n == len([k for k in teacher.state_dict() if not k.startswith("upsample.")])
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        feat, maps = teacher.decoder(teacher.encoder(x))
        torch.testing.assert_close(student.backbone(x), torch.cat((feat, maps), 1))
        assert student(x)["mid_logits"].shape[-2:] == (32, 32)


def test_init_of_a_tripoint_network_gives_the_teachers_maps(fake_weights):
    """A tri-point network started from M-LSD's weights: every tensor copied, and its
    centre logits and displacements are M-LSD's output maps."""
    from elsd_core.model.tripoints import CENTER

    path, teacher = fake_weights
    cfg = preset("mbv2", mlsd_maps=True, feature_channels=80, detector_heads="tripoints", length_norm=16.0)
    student = ELSD(cfg).eval()
    assert init_backbone_from_mlsd(student, path) == len(teacher.state_dict())
    x = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        want = teacher((x - student.mean) / student.std)
        got = student(x)
    torch.testing.assert_close(got["mid_logits"], want[:, CENTER : CENTER + 1])
    d = want[:, CENTER + 1 : CENTER + 5]
    torch.testing.assert_close(got["offset"], (d[:, :2] + d[:, 2:]) / 2)
    rho = torch.linalg.vector_norm(d[:, 2:] - d[:, :2], dim=1, keepdim=True)
    torch.testing.assert_close(got["length"] * 16.0, rho, atol=1e-5, rtol=1e-4)


@pytest.mark.skipif(
    not (WEIGHTS / "mlsd_tiny_512_retrained.pth").is_file(),
    reason="M-LSD's public weights are not here (set ELSD_MLSD_WEIGHTS)",
)
def test_public_pth_finds_the_edges_of_a_drawn_box():
    img = np.full((240, 320, 3), 40, np.uint8)
    img[60:180, 80:240] = 210
    lines, scores = MLSD(WEIGHTS / "mlsd_tiny_512_retrained.pth").detect(img)
    assert len(lines) >= 4 and np.all(np.diff(scores) <= 0)
    # the four strongest segments lie on the box's sides (within 3 px)
    ends = lines[:4].reshape(-1, 2)
    on_x = np.minimum(abs(ends[:, 0] - 80), abs(ends[:, 0] - 240)) < 3
    on_y = np.minimum(abs(ends[:, 1] - 60), abs(ends[:, 1] - 180)) < 3
    assert np.all(on_x | on_y)
