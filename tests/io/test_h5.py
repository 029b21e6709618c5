import h5py
import numpy as np
import pytest

from elsd_core.io.h5 import (
    ResultsFile, ResultsFileError, has_image, list_images, list_pairs, pair_key,
    read_features, read_file_attrs, read_matches, write_file_attrs, write_features,
)


def test_features_roundtrip_and_nesting(tmp_path):
    path = tmp_path / "r.h5"
    rf = ResultsFile(path, model="m", config={"a": 1, "b": [1, 2]})
    lines = np.arange(12, dtype=np.float32).reshape(3, 2, 2)
    rf.write_images([
        {"key": "sub/ü x.png", "lines": lines, "scores": np.ones(3), "image_size": (40, 30),
         "descriptors": np.ones((3, 8))},
        {"key": "empty.png", "lines": np.zeros((0, 2, 2)), "scores": np.zeros(0), "image_size": (8, 8)},
    ], model="m")
    with h5py.File(path, "r") as f:
        assert list_images(f) == ["empty.png", "sub/ü x.png"]
        r = read_features(f, "sub/ü x.png")
        assert r["lines"].dtype == np.float32 and r["lines"].shape == (3, 2, 2)
        assert r["descriptors"].shape == (3, 8) and r["image_size"] == (40, 30)
        assert r["model"] == "m" and r["elsd_version"]
        assert read_features(f, "empty.png")["lines"].shape == (0, 2, 2)
        attrs = read_file_attrs(f)
        assert attrs["config"] == {"a": 1, "b": [1, 2]} and attrs["elsd_version"]
        assert isinstance(f["sub"], h5py.Group)  # '/' in a key nests groups (hloc)
    assert ResultsFile(path).images == {"empty.png", "sub/ü x.png"}


def test_incomplete_group_not_listed(tmp_path):
    with h5py.File(tmp_path / "r.h5", "w") as f:
        f.create_group("half.png").create_dataset("scores", data=np.ones(2))
        assert list_images(f) == [] and not has_image(f, "half.png")
        write_features(f, "half.png", np.zeros((2, 2, 2)), np.ones(2), (10, 10))
        assert has_image(f, "half.png")
        with pytest.raises(ValueError):
            write_features(f, "bad.png", np.zeros((2, 2, 2)), np.ones(3), (10, 10))


def test_pairs(tmp_path):
    path = tmp_path / "m.h5"
    rf = ResultsFile(path)
    rf.write_pairs([("a/x.png", "b.png", np.array([1, -1, 0]), np.array([0.9, 0, 0.8]))])
    assert pair_key("a/x.png", "b.png") == "a-x.png/b.png"
    with h5py.File(path, "r") as f:
        assert list_pairs(f) == ["a-x.png/b.png"]
        m, s = read_matches(f, "a/x.png", "b.png")
        assert m.tolist() == [1, -1, 0] and s.dtype == np.float32
        with pytest.raises(KeyError):
            read_matches(f, "b.png", "a/x.png")
    assert ResultsFile(path).pairs == {"a-x.png/b.png"}


def test_unusable_paths(tmp_path):
    blocker = tmp_path / "regular_file"
    blocker.write_text("x")
    with pytest.raises(ResultsFileError, match="not a folder"):
        ResultsFile(blocker / "out.h5")
    with pytest.raises(ResultsFileError, match="not an HDF5 file"):
        ResultsFile(blocker)  # never clobbers a file that is not HDF5
    assert blocker.read_text() == "x"
    with pytest.raises(ResultsFileError, match="is a folder"):
        ResultsFile(tmp_path)


def test_file_attrs(tmp_path):
    with h5py.File(tmp_path / "a.h5", "w") as f:
        write_file_attrs(f, model="x", skip=None, settings={"k": [1]})
        a = read_file_attrs(f)
    assert a["model"] == "x" and a["settings"] == {"k": [1]} and "skip" not in a
