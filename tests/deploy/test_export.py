"""ONNX export of the tiny preset: metadata, parity with PyTorch, the check gate, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")


@pytest.fixture(scope="module")
def det():
    from elsd_core.inference.detector import Detector

    return Detector("random:tiny", device="cpu", input_size=64, threshold=0.0, max_lines=50)


@pytest.fixture(scope="module")
def exported(det, tmp_path_factory):
    from elsd_core.deploy.export import export_onnx

    path = tmp_path_factory.mktemp("onnx") / "tiny.onnx"
    return export_onnx(det, path, dynamic=True)


def test_export_metadata_and_check(det, exported):
    from elsd_core.deploy.export import decode_state
    from elsd_core.model.config import to_dict

    assert exported["path"].is_file()
    assert set(exported["check"]) == {"random", "synthetic", "random_64x96"}
    for diffs in exported["check"].values():
        assert max(v for k, v in diffs.items() if k != "scale") < 1e-4
    sess = ort.InferenceSession(str(exported["path"]), providers=["CPUExecutionProvider"])
    meta = sess.get_modelmeta().custom_metadata_map
    assert meta["elsd.format"] == "elsd-onnx"
    assert json.loads(meta["elsd.model_config"]) == json.loads(json.dumps(to_dict(det.config)))
    assert json.loads(meta["elsd.outputs"])[-1] == "desc_map"
    state = decode_state(meta["elsd.pooling_state"])
    for k, v in det.net.pooling.state_dict().items():
        np.testing.assert_array_equal(state[k], v.numpy())


def test_dynamic_export_takes_other_sizes(det, exported):
    import torch

    sess = ort.InferenceSession(str(exported["path"]), providers=["CPUExecutionProvider"])
    x = np.random.default_rng(3).random((2, 3, 96, 64), dtype=np.float32)
    got = dict(zip([o.name for o in sess.get_outputs()], sess.run(None, {"image": x})))
    with torch.inference_mode():
        ref = det.net(torch.from_numpy(x))
    assert got["mid_logits"].shape == (2, 1, 48, 32)
    assert set(got) <= set(ref)
    for k in got:
        d = np.abs(got[k] - ref[k].numpy())
        if k == "angle":  # periodic
            d = np.minimum(d, 1 - d)
        assert d.max() < 1e-4, k


def test_fixed_export_refuses_other_input_size(det, tmp_path):
    from elsd_core.deploy.backends.onnx import OnnxDetector, OnnxModelError
    from elsd_core.deploy.export import export_onnx

    path = export_onnx(det, tmp_path / "fixed.onnx")["path"]
    assert OnnxDetector(path).config.input_size == 64
    with pytest.raises(OnnxModelError, match="dynamic=True"):
        OnnxDetector(path, input_size=96)


def test_keep_aspect_model_exports_dynamic_axes_and_matches_torch(tmp_path, rng):
    import dataclasses

    from elsd_core.deploy.backends.onnx import OnnxDetector
    from elsd_core.deploy.export import export_onnx
    from elsd_core.inference.detector import Detector

    det = Detector("random:tiny", device="cpu", input_size=64, threshold=0.0, max_lines=50)
    det.config = dataclasses.replace(det.config, keep_aspect=True, length_norm=32.0)
    out = export_onnx(det, tmp_path / "aspect.onnx")  # not asked for --dynamic
    assert out["dynamic"]
    onnx_det = OnnxDetector(out["path"])
    assert onnx_det.config.keep_aspect and onnx_det.config.length_norm == 32.0
    img = rng.integers(0, 255, (48, 96, 3), dtype=np.uint8)  # -> 64x32 input
    a, b = det.detect(img), onnx_det.detect(img)
    np.testing.assert_allclose(a["lines"], b["lines"], atol=1e-2)


def test_check_beyond_tolerance_writes_nothing(det, tmp_path, monkeypatch):
    import elsd_core.deploy.export as ex

    real = ex.compare

    def worse(*a, **k):  # what a broken conversion would give
        out = real(*a, **k)
        out["synthetic"]["mid_logits"] += 0.5
        return out

    monkeypatch.setattr(ex, "compare", worse)
    with pytest.raises(ex.ExportError, match="tolerance"):
        ex.export_onnx(det, tmp_path / "bad.onnx")
    assert list(tmp_path.iterdir()) == []


def test_cli_export(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    import elsd_core.deploy.export as ex
    from elsd_cli.app import app

    out = tmp_path / "m.onnx"
    args = ["export", "-m", "random:tiny", "--input-size", "64", "-o", str(out)]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    assert "check random: max abs diff" in r.output and "check synthetic" in r.output
    assert out.is_file()

    real = ex.compare
    monkeypatch.setattr(ex, "compare", lambda *a, **k: {n: {**d, "angle": 1.0} for n, d in real(*a, **k).items()})
    bad = tmp_path / "bad.onnx"
    r = CliRunner().invoke(app, args[:-1] + [str(bad)])
    assert r.exit_code == 1 and not bad.exists()
    assert "tolerance" in r.output


@pytest.mark.slow
def test_dynamic_export_of_deformable_model(tmp_path):
    """The deformable convolution's grid scale follows the input size in the graph: the
    export's built-in check covers a non-square input of another size."""
    from elsd_core.deploy.export import export_onnx
    from elsd_core.inference.detector import Detector

    det = Detector("random:lite", device="cpu", input_size=64)
    result = export_onnx(det, tmp_path / "lite.onnx", dynamic=True)
    assert any(k != "random" and k != "synthetic" for k in result["check"]), result["check"]
    assert result["worst"] < 1e-4


@pytest.mark.slow
def test_fixed_export_of_deformable_model(tmp_path):
    from elsd_core.deploy.export import export_onnx
    from elsd_core.inference.detector import Detector

    det = Detector("random:lite", device="cpu", input_size=64)
    result = export_onnx(det, tmp_path / "lite.onnx")
    assert result["worst"] < 1e-4 and (tmp_path / "lite.onnx").is_file()


def test_export_without_ncs_leaves_the_centerness_map_out(tmp_path, rng):
    """A decoding without NCS (the default model's) fuses the network without its
    centerness head; the export has no cen_logits output and still detects the same lines."""
    import dataclasses

    import torch

    from elsd_core.deploy.backends.onnx import OnnxDetector
    from elsd_core.deploy.export import export_onnx
    from elsd_core.inference.detector import Detector
    from elsd_core.model.checkpoint import save_checkpoint
    from elsd_core.model.config import preset
    from elsd_core.model.elsd import ELSD

    config = preset("tiny", input_size=64)
    config = dataclasses.replace(
        config, decode=dataclasses.replace(config.decode, centerness_power=0.0, threshold=0.0, max_lines=50)
    )
    # An untrained network's scores tie to 1e-7 (seeds 0, 6, 7, 10 here), and the two
    # backends may order such ties differently: a seed whose scores do not.
    torch.manual_seed(1)
    ckpt = save_checkpoint(tmp_path / "m.pt", ELSD(config), config)
    det = Detector(ckpt, device="cpu")
    result = export_onnx(det, tmp_path / "m.onnx")
    onnx_det = OnnxDetector(result["path"])
    assert "cen_logits" not in onnx_det.net.outputs and "mid_logits" in onnx_det.net.outputs
    img = rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)
    np.testing.assert_allclose(onnx_det.detect(img)["lines"], det.detect(img)["lines"], atol=1e-2)
