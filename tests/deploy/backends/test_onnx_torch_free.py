"""`elsd detect --backend onnxruntime` runs without importing torch (unless descriptors are asked)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "data"))
from image_factory import write_scene

# The command in a new process (the tests' own process has torch loaded), then what it loaded.
_RUN = (
    "import json, sys\nsys.argv = ['elsd'] + sys.argv[1:]\n"
    "from elsd_cli.app import main\n"
    "code = 0\n"
    "try:\n    main()\nexcept SystemExit as e:\n    code = e.code or 0\n"
    "print(json.dumps({'code': code, 'torch': 'torch' in sys.modules, "
    "'onnxruntime': 'onnxruntime' in sys.modules}))\n"
)


@pytest.fixture(scope="module")
def tiny_onnx(tmp_path_factory):
    pytest.importorskip("onnx", reason="exporting the test model needs onnx (pip install 'elsd[onnx]')")
    pytest.importorskip("onnxruntime", reason="the onnxruntime backend needs onnxruntime (pip install 'elsd[onnx]')")
    from elsd_core.deploy.export import export_onnx
    from elsd_core.inference.detector import Detector

    det = Detector("random:tiny", device="cpu", input_size=64)
    return export_onnx(det, tmp_path_factory.mktemp("m") / "tiny.onnx", dynamic=True)["path"]


def _run(args: list[str]) -> dict:
    r = subprocess.run([sys.executable, "-c", _RUN, *args], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_onnxruntime_detect_imports_no_torch(tiny_onnx, tmp_path):
    write_scene(tmp_path / "imgs" / "a.png", 80, 60, 0)
    write_scene(tmp_path / "imgs" / "b.jpg", 64, 90, 1)
    out = tmp_path / "o.h5"
    common = ["--backend", "onnxruntime", "--model", str(tiny_onnx), "--threshold", "0", "--workers", "0"]
    got = _run(["detect", str(tmp_path / "imgs"), "-o", str(out), "--refine", *common])
    assert got == {"code": 0, "torch": False, "onnxruntime": True}
    from elsd_core.io.h5 import read_all_features

    lines = read_all_features(out)
    assert set(lines) == {"a.png", "b.jpg"} and all(len(v["lines"]) > 0 for v in lines.values())
    # Descriptors pool the lines in PyTorch: torch is imported then.
    got = _run(["detect", str(tmp_path / "imgs"), "-o", str(tmp_path / "d.h5"), "--descriptors", *common])
    assert got == {"code": 0, "torch": True, "onnxruntime": True}
