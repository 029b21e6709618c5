"""Wireframe / YorkUrban loaders on fixtures written in the real file formats."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from elsd_core.data.wireframe import DatasetError, load_wireframe
from elsd_core.data.york import load_york


def write_image(path, w=64, h=48, color=(10, 200, 30)):
    path.parent.mkdir(parents=True, exist_ok=True)
    img = np.zeros((h, w, 3), np.uint8)
    img[:] = color  # BGR on disk
    assert cv2.imwrite(str(path), img)


L1 = [[1.5, 2.0, 30.0, 40.25], [5.0, 5.0, 60.0, 5.0]]


def test_lcnn_raw_form(tmp_path):
    write_image(tmp_path / "images" / "00031546.jpg")
    write_image(tmp_path / "images" / "b.png", 32, 20)
    entries = [{"filename": "00031546.jpg", "lines": L1}, {"filename": "b.png", "lines": []}]
    (tmp_path / "valid.json").write_text(json.dumps(entries))
    (tmp_path / "train.json").write_text(json.dumps(entries[:1]))
    samples = load_wireframe(tmp_path)
    assert [s.key for s in samples] == ["images/00031546.jpg", "images/b.png"]
    s = samples[0]
    assert s.lines.dtype == np.float32 and s.lines.shape == (2, 2, 2)
    np.testing.assert_allclose(s.lines[0], [[1.5, 2.0], [30.0, 40.25]])
    assert s.image_size == (64, 48)  # not in the JSON: read from the file
    assert samples[1].lines.shape == (0, 2, 2) and samples[1].image_size == (32, 20)
    img = s.load_image()
    assert img.shape == (48, 64, 3) and img.dtype == np.uint8
    np.testing.assert_allclose(img[0, 0], (30, 200, 10), atol=3)  # RGB (JPEG: +-3)
    assert len(load_wireframe(tmp_path, "train")) == 1


def test_hawp_forms(tmp_path):
    write_image(tmp_path / "images" / "a.png", 80, 60)
    train = [
        {
            "filename": "a.png",
            "height": 60,
            "width": 80,
            "junctions": [[1, 2], [30, 40], [70, 10]],
            "edges_positive": [[0, 1], [2, 1]],
            "edges_negative": [[0, 2]],
        }
    ]
    test = [{"filename": "a.png", "height": 60, "width": 80, "lines": L1, "junc": [[1.5, 2.0], [30.0, 40.25]]}]
    (tmp_path / "train.json").write_text(json.dumps(train))
    (tmp_path / "test.json").write_text(json.dumps(test))
    tr = load_wireframe(tmp_path, "train")[0]
    np.testing.assert_allclose(tr.lines, [[[1, 2], [30, 40]], [[70, 10], [30, 40]]])
    assert tr._size == (80, 60)  # from the annotation
    te = load_wireframe(tmp_path)[0]
    np.testing.assert_allclose(te.lines.reshape(-1, 4), L1)
    assert te.image_size == (80, 60)


def test_unknown_form_and_missing_files(tmp_path):
    (tmp_path / "images").mkdir()
    (tmp_path / "valid.json").write_text(json.dumps([{"file": "x.png", "segs": []}]))
    with pytest.raises(DatasetError, match="unknown annotation form"):
        load_wireframe(tmp_path)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DatasetError, match=r"valid\.json or test\.json") as e:
        load_wireframe(empty)
    assert "\n" not in str(e.value)
    with pytest.raises(DatasetError, match="does not exist"):
        load_wireframe(tmp_path / "nope")


def write_york(root, name, lines_2n):
    from scipy.io import savemat

    d = root / name
    write_image(d / f"{name}.jpg", 640, 480)
    savemat(
        str(d / f"{name}LinesAndVP.mat"),
        {"lines": np.asarray(lines_2n, np.float64), "vp_association": np.ones((len(lines_2n) // 2, 1))},
    )
    (d / f"{name}GroundTruthVP_CamParams.mat").write_bytes(b"not needed")


def test_york_original_layout(tmp_path):
    # rows 2k and 2k+1 are the endpoints of segment k
    write_york(tmp_path, "P1020171", [[10, 20], [300, 25], [5, 400], [6, 100]])
    write_york(tmp_path, "P1020170", [[1, 2], [3, 4]])
    (tmp_path / "README").write_text("x")
    samples = load_york(tmp_path)
    assert [s.key for s in samples] == ["P1020170/P1020170.jpg", "P1020171/P1020171.jpg"]
    np.testing.assert_allclose(samples[1].lines, [[[10, 20], [300, 25]], [[5, 400], [6, 100]]])
    assert samples[1].lines.dtype == np.float32
    assert samples[1].image_size == (640, 480)


def test_york_hawp_form_and_errors(tmp_path):
    write_image(tmp_path / "images" / "P1.png", 640, 480)
    (tmp_path / "test.json").write_text(
        json.dumps([{"filename": "P1.png", "height": 480, "width": 640, "lines": L1, "junc": []}])
    )
    assert load_york(tmp_path)[0].lines.shape == (2, 2, 2)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DatasetError, match=r"LinesAndVP.mat"):
        load_york(empty)


def test_reads_the_synthetic_engine_output(tmp_path):
    from elsd_core.data.synthetic.writers import write_wireframe

    counts = write_wireframe(tmp_path, 3, size=64, seed=1, val_fraction=0.34)
    samples = load_wireframe(tmp_path)  # valid split
    assert len(samples) == counts["valid"] == 1
    s = samples[0]
    assert s.image_size == (64, 64) and s.load_image().shape == (64, 64, 3)
    assert s.lines.ndim == 3 and s.lines.shape[1:] == (2, 2)
    assert len(load_wireframe(tmp_path, "train")) == 2
