import numpy as np
import pytest

from elsd_core.inference.detector import Detector, to_rgb_uint8
from elsd_core.model.checkpoint import CheckpointError, save_checkpoint
from elsd_core.model.frozen import FrozenForward


def test_random_detector_outputs_in_original_coordinates(rng):
    det = Detector.random("tiny", device="cpu", input_size=128, threshold=0.0, max_lines=50)
    img = rng.integers(0, 255, (90, 200, 3), dtype=np.uint8)
    out = det.detect(img, descriptors=True)
    n = len(out["lines"])
    assert out["lines"].shape == (n, 2, 2) and out["lines"].dtype == np.float32
    assert out["scores"].shape == (n,) and out["descriptors"].shape == (n, 64)
    assert 0 < n <= 50
    assert np.all(np.diff(out["scores"]) <= 0)
    assert out["lines"][..., 0].min() >= 0 and out["lines"][..., 0].max() <= 199
    assert out["lines"][..., 1].min() >= 0 and out["lines"][..., 1].max() <= 89
    np.testing.assert_allclose(np.linalg.norm(out["descriptors"], axis=1), 1, atol=1e-5)
    # Batched detection equals one-by-one detection.
    img2 = rng.integers(0, 255, (64, 64), dtype=np.uint8)
    batch = det.detect_batch([img, img2])
    np.testing.assert_allclose(batch[0]["lines"], out["lines"], atol=1e-3)
    np.testing.assert_allclose(batch[1]["lines"], det.detect(img2)["lines"], atol=1e-3)
    # describe() on the detected lines gives the detector's descriptors.
    desc = det.describe(img, out["lines"])
    np.testing.assert_allclose(desc, out["descriptors"], atol=1e-4)


def test_detector_from_checkpoint(tmp_path):
    from elsd_core.model.config import preset
    from elsd_core.model.elsd import ELSD

    cfg = preset("tiny", input_size=64)
    path = save_checkpoint(tmp_path / "x.pt", ELSD(cfg), cfg)
    again = Detector(path, device="cpu", threshold=0.0)
    img = np.full((64, 64, 3), 128, np.uint8)
    img[20:24] = 255
    np.testing.assert_allclose(
        again.detect(img)["scores"][:5], Detector(path, device="cpu", threshold=0.0).detect(img)["scores"][:5]
    )
    with pytest.raises(CheckpointError, match="no model named") as err:
        Detector("no-such-model", device="cpu")
    assert "default, fast, sap, thorough, tiny, accurate (another name for tiny)" in str(err.value)
    with pytest.raises(ValueError, match="multiple of 32"):
        Detector.random("tiny", input_size=100)


def test_to_rgb_uint8():
    assert to_rgb_uint8(np.zeros((4, 5), np.uint8)).shape == (4, 5, 3)
    assert to_rgb_uint8(np.zeros((4, 5, 4), np.uint8)).shape == (4, 5, 3)
    assert to_rgb_uint8(np.full((4, 5, 3), 65535, np.uint16)).max() == 255
    with pytest.raises(ValueError):
        to_rgb_uint8(np.zeros((4, 5, 2), np.uint8))


def test_frozen_and_eager_detectors_agree(rng):
    """The default CPU path (frozen TorchScript graphs) gives the eager network's lines."""
    kw = dict(device="cpu", input_size=64, threshold=0.0, max_lines=40)
    frozen, eager = Detector.random("tiny", **kw), Detector.random("tiny", freeze=False, **kw)
    assert isinstance(frozen._forward, FrozenForward) and eager._forward.func is eager.forward_net
    img = rng.integers(0, 255, (80, 100, 3), dtype=np.uint8)
    a, b = frozen.detect(img, descriptors=True), eager.detect(img, descriptors=True)
    np.testing.assert_allclose(a["lines"], b["lines"], atol=1e-3)
    np.testing.assert_allclose(a["descriptors"], b["descriptors"], atol=1e-4)


def test_refine_override(rng, monkeypatch):
    import elsd_core.inference.postprocess as inference

    calls = []
    real = inference.refine_detections
    monkeypatch.setattr(
        inference,
        "refine_detections",
        lambda image, lines, scores, cfg: calls.append(len(lines)) or real(image, lines, scores, cfg),
    )
    kw = dict(device="cpu", input_size=64, threshold=0.0, max_lines=30)
    plain = Detector.random("tiny", **kw)
    refined = Detector.random("tiny", refine=True, **kw)
    assert not plain.config.decode.refine.enabled and refined.config.decode.refine.enabled
    img = np.zeros((70, 90, 3), np.uint8)
    img[20:50, 30:70] = 220  # edges to refine onto
    a = plain.detect(img)
    assert calls == []
    b = refined.detect(img)
    assert calls == [len(a["lines"])]  # every detected line went through refinement
    assert len(b["lines"]) <= len(a["lines"]) and np.all(np.diff(b["scores"]) <= 0)
    xy = b["lines"].reshape(-1, 2)
    assert xy.min() >= 0 and xy[:, 0].max() <= 89 and xy[:, 1].max() <= 69


def test_line_nms_drops_near_duplicate_segments(monkeypatch):
    """Without pixel NMS, the 3x3 block around a midpoint decodes 9 copies of one segment
    (dense regression targets); line NMS keeps the best-scored copy."""
    import dataclasses

    import torch

    det = Detector.random("tiny", device="cpu", input_size=64, threshold=0.5)
    h = w = 32  # head maps of a 64 input
    mid = torch.full((1, 1, h, w), -10.0)
    mid[0, 0, 9:12, 19:22] = torch.tensor([[1.0, 2, 1], [2, 4, 2], [1, 2, 1]])
    yy, xx = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    offset = torch.stack([20.0 - xx, 10.0 - yy]).float()[None].clamp(-1.5, 1.5)
    maps = {
        "mid_logits": mid,
        "cen_logits": torch.zeros(1, 1, h, w),
        "angle": torch.full((1, 1, h, w), 0.25),
        "length": torch.full((1, 1, h, w), 0.3),
        "offset": offset,
    }
    monkeypatch.setattr(det, "forward_maps", lambda x, descriptors=False, **_: maps)
    img = np.zeros((64, 64, 3), np.uint8)
    d = det.config.decode
    for nms_kernel, line_nms, expected in ((1, 0.0, 9), (1, 1.0, 1), (3, 0.0, 1)):
        det.config = dataclasses.replace(
            det.config, decode=dataclasses.replace(d, nms_kernel=nms_kernel, line_nms=line_nms)
        )
        out = det.detect(img)
        assert len(out["lines"]) == expected, (nms_kernel, line_nms)
    peak = 1 / (1 + np.exp(-4.0)) * 0.5**d.centerness_power  # NCS with P_cen = 0.5
    assert out["scores"][0] == pytest.approx(peak, rel=1e-5)


@pytest.mark.parametrize("power", [0.0, 0.5])
def test_centerness_head_runs_only_when_the_decoding_reads_it(tmp_path, rng, power):
    import dataclasses

    from elsd_core.model.config import preset
    from elsd_core.model.elsd import ELSD

    config = preset("tiny", input_size=64)
    config = dataclasses.replace(config, decode=dataclasses.replace(config.decode, centerness_power=power))
    path = tmp_path / "m.pt"
    save_checkpoint(path, ELSD(config), config)
    det = Detector(path, device="cpu")
    x, _ = det._prepare([rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)])
    assert ("cen_logits" in det.forward_maps(x)) == (power != 0)
    det.detect(rng.integers(0, 255, (50, 70, 3), dtype=np.uint8))


def test_network_input_shape_keeps_the_aspect_ratio():
    from elsd_core.model.config import network_input_shape

    assert network_input_shape(640, 480, 384) == (384, 384)
    assert network_input_shape(640, 480, 384, keep_aspect=True) == (384, 288)
    assert network_input_shape(480, 640, 320, keep_aspect=True) == (256, 320)  # 240 -> 256
    assert network_input_shape(1000, 10, 256, keep_aspect=True) == (256, 32)


def test_keep_aspect_detector_runs_each_shape_and_maps_back(rng):
    import dataclasses

    det = Detector.random("tiny", device="cpu", input_size=128, threshold=0.0, max_lines=40, freeze=False)
    det.config = dataclasses.replace(det.config, keep_aspect=True, length_norm=64.0)
    shapes = []
    forward = det._forward
    det._forward = lambda x, descriptors=False, **kw: (
        shapes.append(tuple(x.shape[-2:])),
        forward(x, descriptors=descriptors, **kw),
    )[1]
    wide = rng.integers(0, 255, (96, 192, 3), dtype=np.uint8)
    tall = rng.integers(0, 255, (160, 80, 3), dtype=np.uint8)
    both = det.detect_batch([wide, tall, wide], descriptors=True)
    assert sorted(shapes) == [(64, 128), (128, 64)]  # (H, W): one batch per input shape
    for img, out in zip([wide, tall, wide], both):
        h, w = img.shape[:2]
        assert len(out["lines"]) and out["descriptors"].shape == (len(out["lines"]), 64)
        assert out["lines"][..., 0].max() <= w - 1 and out["lines"][..., 1].max() <= h - 1
    np.testing.assert_allclose(both[0]["lines"], both[2]["lines"])
    np.testing.assert_allclose(both[1]["lines"], det.detect(tall)["lines"], atol=1e-3)


def test_prepared_batch_is_the_networks_normalized_input(rng):
    """The PyTorch detector normalizes in _prepare and runs the network with
    normalized=True: the maps are the network's on the RGB image in [0, 1]."""
    import torch

    from elsd_core.inference.detector import normalized_batch

    det = Detector.random("tiny", device="cpu", input_size=64, freeze=False)
    img = rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)
    x, _ = det._prepare([img])
    assert det.input_normalized and x.is_contiguous(memory_format=torch.channels_last)
    rgb = torch.from_numpy(img).permute(2, 0, 1)[None].float() / 255
    torch.testing.assert_close(x, (rgb - det.net.mean) / det.net.std, atol=1e-5, rtol=1e-5)
    with torch.inference_mode():
        got, want = det.forward_maps(x, descriptors=True), det.net(rgb)
    assert got.keys() == want.keys()
    for k in want:
        torch.testing.assert_close(got[k], want[k], atol=1e-4, rtol=1e-4)
    batch = np.stack([img, img[::-1]])
    np.testing.assert_allclose(normalized_batch(batch)[1], normalized_batch(batch[1:])[0])


def test_downscaled_photo_is_prepared_by_pixel_area(rng):
    """A photo larger than the network input is resized by pixel area and normalized in one
    pass (elsd_core.inference.area_resize): cv2.INTER_AREA's values, normalized."""
    import cv2

    from elsd_core.inference.detector import normalized_batch

    det = Detector.random("tiny", device="cpu", input_size=64, freeze=False)
    img = cv2.GaussianBlur(rng.integers(0, 255, (90, 120, 3), dtype=np.uint8), (5, 5), 1)
    x, sizes = det._prepare([img, img[::-1]])
    assert sizes == [(120, 90)] * 2 and x.shape == (2, 3, 64, 64)
    want = normalized_batch(
        np.stack([cv2.resize(im, (64, 64), interpolation=cv2.INTER_AREA) for im in (img, img[::-1])])
    )
    np.testing.assert_allclose(x.permute(0, 2, 3, 1).numpy(), want, atol=1e-5)


def test_cpu_detection_regresses_at_the_midpoints_only_and_gives_the_same_lines(rng, monkeypatch):
    import dataclasses

    det = Detector.random("tiny", device="cpu", input_size=64, threshold=0.0)
    assert det.regression_at_peaks()
    img = rng.integers(0, 255, (64, 96, 3), dtype=np.uint8)
    calls = []
    forward = det._forward
    monkeypatch.setattr(det, "_forward", lambda x, **kw: (calls.append(kw), forward(x, **kw))[1])
    got = det.detect(img, descriptors=True)
    assert calls[-1].get("dense_regression") is False
    monkeypatch.setattr(det, "regression_at_peaks", lambda: False)
    want = det.detect(img, descriptors=True)
    assert "dense_regression" not in calls[-1]
    assert len(got["lines"]) == len(want["lines"]) > 0
    np.testing.assert_allclose(got["lines"], want["lines"], atol=1e-3)
    np.testing.assert_allclose(got["descriptors"], want["descriptors"], atol=1e-5)
    monkeypatch.undo()
    det.config = dataclasses.replace(det.config, decode=dataclasses.replace(det.config.decode, line_nms=1.0))
    assert not det.regression_at_peaks()  # line NMS reads the dense maps
