"""``DetectionOptions``: one set of options for the local and the Ray detection run."""

from __future__ import annotations

import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from elsd_core.data.images import list_images
from elsd_core.io.h5 import image_keys, read_features
from elsd_core.runs.pipeline import DetectionOptions, run_detection

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
from image_factory import write_scene


def test_of_replaces_named_fields_and_refuses_others():
    base = DetectionOptions(batch_size=8, descriptors=True)
    assert DetectionOptions.of(base, {}) is base and DetectionOptions.of(None, None) == DetectionOptions()
    changed = DetectionOptions.of(base, {"overwrite": True})
    assert (changed.batch_size, changed.descriptors, changed.overwrite) == (8, True, True)
    assert base.overwrite is False  # frozen: a copy is changed
    with pytest.raises(TypeError, match="'batchsize'"):
        DetectionOptions.of(base, {"batchsize": 2})
    seen = []
    hooks = DetectionOptions(on_image=lambda k, n: seen.append(k)).hooks
    assert set(hooks) == {"on_image", "on_error", "on_overlay_error"} and hooks["on_error"] is None


def test_options_object_and_keywords_write_the_same_file(tmp_path):
    from elsd_core.inference.detector import Detector

    write_scene(tmp_path / "imgs" / "a.png", 64, 48, seed=0)
    write_scene(tmp_path / "imgs" / "b.png", 80, 60, seed=1)
    items = list_images([tmp_path / "imgs"])
    det = Detector(model="random:tiny", device="cpu", input_size=64, threshold=0.0, max_lines=12)
    seen = []
    opts = DetectionOptions(batch_size=2, workers=0, descriptors=True, on_image=lambda k, n: seen.append(k))
    a = run_detection(det, items, tmp_path / "a.h5", opts)
    b = run_detection(det, items, tmp_path / "b.h5", batch_size=2, workers=0, descriptors=True)
    assert a.processed == b.processed == 2 and sorted(seen) == ["a.png", "b.png"]
    with h5py.File(tmp_path / "a.h5", "r") as fa, h5py.File(tmp_path / "b.h5", "r") as fb:
        assert image_keys(fa) == image_keys(fb)
        for k in image_keys(fa):
            x, y = read_features(fa, k), read_features(fb, k)
            np.testing.assert_array_equal(x["lines"], y["lines"])
            np.testing.assert_array_equal(x["descriptors"], y["descriptors"])
    again = run_detection(det, items, tmp_path / "a.h5", opts, overwrite=True)  # a keyword replaces a field
    assert again.processed == 2 and again.skipped == 0
