"""onnxruntime backend: same lines, scores and descriptors as the PyTorch backend."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "data"))
from image_factory import scene, write_scene

SETTINGS = dict(input_size=64, threshold=0.0, max_lines=1000)  # every NMS peak: no top-K cut


@pytest.fixture(scope="module")
def onnx_path(tmp_path_factory):
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    from elsd_core.deploy.export import export_onnx
    from elsd_core.inference.detector import Detector

    det = Detector("random:tiny", device="cpu", input_size=64)
    return export_onnx(det, tmp_path_factory.mktemp("m") / "tiny.onnx", dynamic=True)["path"]


def _pair_up(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """For each segment of ``a`` (N, 2, 2), the index of the closest one of ``b``; asserts
    both hold the same segments (order may differ where scores tie to ~1e-9)."""
    assert a.shape == b.shape
    d = np.abs(a.reshape(-1, 1, 4) - b.reshape(1, -1, 4)).max(-1)
    j = d.argmin(1)
    assert d[np.arange(len(a)), j].max() < 1e-3
    assert len(set(j.tolist())) == len(a)
    return j


def test_lines_scores_descriptors_match_torch(onnx_path):
    from elsd_core.deploy.backends.onnx import OnnxDetector
    from elsd_core.inference.detector import Detector

    tdet = Detector("random:tiny", device="cpu", **SETTINGS)
    odet = OnnxDetector(onnx_path, **SETTINGS)
    assert odet.config == tdet.config and odet.has_descriptors
    images = [scene(100, 80, 0), scene(64, 64, 1), scene(50, 90, 2)]
    for a, b in zip(tdet.detect_batch(images, descriptors=True), odet.detect_batch(images, descriptors=True)):
        assert len(a["lines"]) > 20
        j = _pair_up(a["lines"], b["lines"])
        np.testing.assert_allclose(b["scores"][j], a["scores"], atol=1e-5)
        np.testing.assert_allclose(b["descriptors"][j], a["descriptors"], atol=1e-4)
    lines = tdet.detect(images[0])["lines"]
    np.testing.assert_allclose(odet.describe(images[0], lines), tdet.describe(images[0], lines), atol=1e-4)
    assert set(odet.detect(images[1])) == {"lines", "scores"}


def test_flip_matches_torch(onnx_path):
    from elsd_core.deploy.backends.onnx import OnnxDetector
    from elsd_core.inference.detector import Detector

    tdet = Detector("random:tiny", device="cpu", flip=True, **SETTINGS)
    odet = OnnxDetector(onnx_path, flip=True, **SETTINGS)
    assert odet.config.decode.flip and odet.config == tdet.config
    img = scene(100, 80, 0)
    a, b = tdet.detect(img), odet.detect(img)
    assert len(a["lines"]) > len(Detector("random:tiny", device="cpu", **SETTINGS).detect(img)["lines"])
    j = _pair_up(a["lines"], b["lines"])
    np.testing.assert_allclose(b["scores"][j], a["scores"], atol=1e-5)


def test_other_input_size_on_dynamic_export(onnx_path):
    from elsd_core.deploy.backends.onnx import OnnxDetector
    from elsd_core.inference.detector import Detector

    kw = {**SETTINGS, "input_size": 96}
    a = Detector("random:tiny", device="cpu", **kw).detect(scene(90, 70, 3))
    b = OnnxDetector(onnx_path, **kw).detect(scene(90, 70, 3))
    _pair_up(a["lines"], b["lines"])


def test_cli_detect_backends_agree(onnx_path, tmp_path):
    from typer.testing import CliRunner

    from elsd_cli.app import app
    from elsd_core.io.h5 import read_all_features

    write_scene(tmp_path / "imgs" / "a.png", 80, 60, 0)
    write_scene(tmp_path / "imgs" / "b.jpg", 64, 90, 1)
    common = [
        "--input-size",
        "64",
        "--threshold",
        "0",
        "--max-lines",
        "1000",
        "--workers",
        "0",
        "--descriptors",
        "--device",
        "cpu",
    ]
    runner = CliRunner()
    r = runner.invoke(
        app, ["detect", str(tmp_path / "imgs"), "-o", str(tmp_path / "t.h5"), "-m", "random:tiny", *common]
    )
    assert r.exit_code == 0, r.output
    r = runner.invoke(
        app,
        [
            "detect",
            str(tmp_path / "imgs"),
            "-o",
            str(tmp_path / "o.h5"),
            "-m",
            str(onnx_path),
            "--backend",
            "onnxruntime",
            *common,
        ],
    )
    assert r.exit_code == 0, r.output
    t, o = read_all_features(tmp_path / "t.h5"), read_all_features(tmp_path / "o.h5")
    assert set(t) == set(o) == {"a.png", "b.jpg"}
    for k in t:
        j = _pair_up(t[k]["lines"], o[k]["lines"])
        np.testing.assert_allclose(o[k]["descriptors"][j], t[k]["descriptors"], atol=1e-4)
    assert o["a.png"]["model"] == "random:tiny (onnxruntime)"


def test_cli_describe_and_match_take_the_backend(onnx_path, tmp_path):
    from typer.testing import CliRunner

    from elsd_cli.app import app
    from elsd_core.io.h5 import open_results, read_all_features, read_matches

    write_scene(tmp_path / "a.png", 80, 60, 0)
    write_scene(tmp_path / "b.png", 80, 60, 1)
    common = ["--input-size", "64", "--threshold", "0", "--max-lines", "1000", "--device", "cpu"]
    runner = CliRunner()
    out = {}
    for tag, model, backend in [("t", "random:tiny", "torch"), ("o", str(onnx_path), "onnxruntime")]:
        r = runner.invoke(
            app,
            [
                "describe",
                str(tmp_path / "a.png"),
                "-o",
                str(tmp_path / f"d{tag}.h5"),
                "-m",
                model,
                "--backend",
                backend,
                "--workers",
                "0",
                *common,
            ],
        )
        assert r.exit_code == 0, r.output
        r = runner.invoke(
            app,
            [
                "match",
                str(tmp_path / "a.png"),
                str(tmp_path / "b.png"),
                "-o",
                str(tmp_path / f"m{tag}.h5"),
                "-m",
                model,
                "--backend",
                backend,
                *common,
            ],
        )
        assert r.exit_code == 0, r.output
        with open_results(tmp_path / f"m{tag}.h5") as f:
            out[tag] = (
                read_all_features(tmp_path / f"d{tag}.h5")["a.png"],
                read_all_features(tmp_path / f"m{tag}.h5"),
                read_matches(f, "a.png", "b.png")[0],
            )
    (dt, ft, mt), (do, fo, mo) = out["t"], out["o"]
    assert do["model"] == "random:tiny (onnxruntime)"
    j = _pair_up(dt["lines"], do["lines"])
    np.testing.assert_allclose(do["descriptors"][j], dt["descriptors"], atol=1e-4)
    # Same matches up to the order of lines: image b's index maps through its own pairing.
    ja = _pair_up(ft["a.png"]["lines"], fo["a.png"]["lines"])
    jb = _pair_up(ft["b.png"]["lines"], fo["b.png"]["lines"])
    assert (mt >= 0).sum() > 0
    np.testing.assert_array_equal(np.where(mt >= 0, jb[np.maximum(mt, 0)], -1), mo[ja])


def test_cli_backend_usage_errors(tmp_path):
    from typer.testing import CliRunner

    from elsd_cli.app import app

    write_scene(tmp_path / "a.png", 64, 64, 0)
    runner = CliRunner()
    r = runner.invoke(
        app,
        [
            "detect",
            str(tmp_path / "a.png"),
            "-o",
            str(tmp_path / "x.h5"),
            "-m",
            "random:tiny",
            "--backend",
            "onnxruntime",
        ],
    )
    assert r.exit_code == 2 and ".onnx" in r.output
    r = runner.invoke(
        app, ["detect", str(tmp_path / "a.png"), "-o", str(tmp_path / "x.h5"), "-m", "m.onnx", "--backend", "torch"]
    )
    assert r.exit_code == 2 and "--backend onnxruntime" in r.output


def test_missing_onnxruntime_is_one_line(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from elsd_cli.app import app

    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import fails as if not installed
    model = tmp_path / "m.onnx"
    model.write_bytes(b"not used")
    write_scene(tmp_path / "a.png", 64, 64, 0)
    r = CliRunner().invoke(app, ["detect", str(tmp_path / "a.png"), "-o", str(tmp_path / "x.h5"), "-m", str(model)])
    assert r.exit_code == 2
    assert "pip install 'elsd[onnx]'" in r.output and len(r.output.strip().splitlines()) == 1


def test_torch_threads_restores_the_thread_count():
    from elsd_core.deploy.backends.onnx import torch_threads

    before = torch.get_num_threads()
    with pytest.raises(KeyError):
        with torch_threads(1):
            assert torch.get_num_threads() == 1
            raise KeyError
    assert torch.get_num_threads() == before
