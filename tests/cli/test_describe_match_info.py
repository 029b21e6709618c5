import json

import h5py
import numpy as np
import pytest
from image_factory import write_scene

from elsd_cli.app import app
from elsd_core.io.h5 import ResultsFile, list_images, list_pairs, read_features, read_matches


@pytest.fixture
def feats(runner, folder, tmp_path, fast_args):
    out = tmp_path / "feats.h5"
    r = runner.invoke(app, ["describe", str(folder), "-r", "-o", str(out), *fast_args])
    assert r.exit_code == 0, r.output
    return out


def test_describe_own_lines(feats):
    with h5py.File(feats, "r") as f:
        for k in list_images(f):
            feat = read_features(f, k)
            assert feat["descriptors"].shape == (len(feat["lines"]), 64)


def test_describe_given_lines(runner, folder, tmp_path, fast_args):
    given = tmp_path / "other_detector.h5"
    rf = ResultsFile(given)
    lines = np.array([[[1, 2], [40, 30]], [[5, 40], [60, 40]], [[10, 10], [10, 40]]], np.float32)
    rf.write_images([{"key": "a.png", "lines": lines, "scores": [0.9, 0.8, 0.7], "image_size": (64, 48)}])
    out = tmp_path / "desc.h5"
    r = runner.invoke(app, ["describe", str(folder), "-r", "--lines", str(given), "-o", str(out), *fast_args])
    assert r.exit_code == 1  # two images have no lines in the given file
    assert "no lines for it" in r.stderr and "sub/b.jpg" in r.stderr
    with h5py.File(out, "r") as f:
        assert list_images(f) == ["a.png"]
        feat = read_features(f, "a.png")
    np.testing.assert_allclose(feat["lines"], lines)
    np.testing.assert_allclose(feat["scores"], [0.9, 0.8, 0.7])
    assert feat["descriptors"].shape == (3, 64)
    r = runner.invoke(app, ["describe", str(folder), "--lines", str(tmp_path / "nope.h5"), *fast_args])
    assert r.exit_code == 2


def test_describe_lines_of_a_plain_h5py_file(runner, folder, tmp_path, fast_args):
    """The minimum layout of docs/conventions.md: ``lines`` per group, nothing else (#17)."""
    given = tmp_path / "other.h5"
    lines = np.array([[[1, 2], [40, 30]], [[5, 40], [60, 40]]], np.float64)
    with h5py.File(given, "w") as f:
        f["a.png/lines"] = lines  # no scores, no image_size, no file attributes
        f["sub/b.jpg/lines"] = lines[:1].astype(np.float32)
        f["sub/b.jpg/scores"] = [0.25]
        f["sub/b.jpg"].attrs["image_size"] = (80, 60)
        f["sub/deeper/c.png/lines"] = np.zeros((2, 3))  # not (N, 2, 2)
    out = tmp_path / "desc.h5"
    r = runner.invoke(app, ["describe", str(folder), "-r", "--lines", str(given), "-o", str(out), *fast_args])
    assert r.exit_code == 1, r.output  # c.png only
    msgs = [m for m in r.stderr.splitlines() if m.startswith("skipped")]
    assert len(msgs) == 1 and "sub/deeper/c.png" in msgs[0] and "expected (N, 2, 2)" in msgs[0], msgs
    assert "KeyError" not in r.output and "detection failed" not in r.output
    assert "2 images processed" in r.stdout
    with h5py.File(out, "r") as f:
        a, b = read_features(f, "a.png"), read_features(f, "sub/b.jpg")
    np.testing.assert_allclose(a["lines"], lines)
    assert a["scores"].tolist() == [1, 1] and a["descriptors"].shape == (2, 64)
    assert a["image_size"] == (64, 48)  # from the image
    assert b["scores"].tolist() == [0.25] and b["descriptors"].shape == (1, 64)
    r = runner.invoke(app, ["info", str(given), "--json"])
    assert r.exit_code == 0 and json.loads(r.stdout)["lines_total"] == 5


def test_describe_lines_of_another_image_size(runner, folder, tmp_path, fast_args):
    given = tmp_path / "other.h5"
    with h5py.File(given, "w") as f:
        f["a.png/lines"] = np.ones((1, 2, 2))
        f["a.png"].attrs["image_size"] = (640, 480)  # made on another copy of the image
    r = runner.invoke(app, ["describe", str(folder / "a.png"), "--lines", str(given),
                            "-o", str(tmp_path / "d.h5"), *fast_args])
    assert r.exit_code == 1 and "(640, 480)" in r.stderr and "(64, 48)" in r.stderr


def test_match_pairs(runner, feats, tmp_path):
    pairs = tmp_path / "pairs.txt"
    pairs.write_text("# comment\na.png sub/b.jpg\n\nsub/b.jpg sub/deeper/c.png\na.png missing.png\n")
    out = tmp_path / "matches.h5"
    args = ["match", "--pairs", str(pairs), "--features", str(feats), "-o", str(out)]
    r = runner.invoke(app, args)
    assert r.exit_code == 1 and "'missing.png' is not in" in r.stderr
    assert "2 pairs matched" in r.stdout
    with h5py.File(out, "r") as f:
        assert list_pairs(f) == ["a.png/sub-b.jpg", "sub-b.jpg/sub-deeper-c.png"]
        m, s = read_matches(f, "a.png", "sub/b.jpg")
        assert m.shape == (12,) and m.dtype == np.int32 and s.shape == (12,)
        assert ((m >= -1) & (m < 12)).all() and (s[m < 0] == 0).all()
    r = runner.invoke(app, args)
    assert "0 pairs matched, 2 already in the file" in r.stdout
    r = runner.invoke(app, [*args, "--overwrite", "--ratio", "0"])
    with h5py.File(out, "r") as f:
        assert (read_matches(f, "a.png", "sub/b.jpg")[0] == -1).all()


def test_match_pairs_errors(runner, tmp_path, folder, fast_args):
    lines_only = tmp_path / "lines.h5"
    runner.invoke(app, ["detect", str(folder), "-o", str(lines_only), *fast_args])
    pairs = tmp_path / "pairs.txt"
    pairs.write_text("a.png a.png\n")
    r = runner.invoke(app, ["match", "--pairs", str(pairs), "--features", str(lines_only)])
    assert r.exit_code == 2 and "no descriptors" in r.stderr
    r = runner.invoke(app, ["match", "--pairs", str(pairs)])
    assert r.exit_code == 2 and "--features" in r.stderr
    r = runner.invoke(app, ["match", "only_one.png"])
    assert r.exit_code == 2 and "exactly two" in r.stderr
    pairs.write_text("a.png b.png c.png\n")
    feats = tmp_path / "feats.h5"
    runner.invoke(app, ["describe", str(folder), "-o", str(feats), *fast_args])
    r = runner.invoke(app, ["match", "--pairs", str(pairs), "--features", str(feats), "-o", str(tmp_path / "m.h5")])
    assert r.exit_code == 2 and "pairs.txt:1" in r.stderr


def test_match_pairs_names_with_spaces(runner, tmp_path, fast_args):
    write_scene(tmp_path / "in" / "my photo.png", 40, 30, seed=1)
    write_scene(tmp_path / "in" / "other one.png", 40, 30, seed=2)
    feats = tmp_path / "f.h5"
    assert runner.invoke(app, ["describe", str(tmp_path / "in"), "-o", str(feats), *fast_args]).exit_code == 0
    (tmp_path / "p.txt").write_text("my photo.png other one.png\n")
    r = runner.invoke(app, ["match", "--pairs", str(tmp_path / "p.txt"), "--features", str(feats), "-o", str(tmp_path / "m.h5")])
    assert r.exit_code == 0, r.output


def test_match_two_images(runner, folder, tmp_path, fast_args):
    import cv2

    fast_args = fast_args[:-2]  # no --workers here

    out, ov = tmp_path / "m.h5", tmp_path / "m.png"
    r = runner.invoke(app, ["match", str(folder / "a.png"), str(folder / "sub/b.jpg"), "-o", str(out), "--overlay", str(ov), *fast_args])
    assert r.exit_code == 0, r.output
    assert "12 lines" in r.stdout and "matches" in r.stdout
    with h5py.File(out, "r") as f:
        assert list_images(f) == ["a.png", "b.jpg"] and list_pairs(f) == ["a.png/b.jpg"]
        assert f["a.png"]["descriptors"].shape == (12, 64)
    img = cv2.imread(str(ov))
    assert img.shape == (60, 64 + 10 + 80, 3)
    # Matching an image with itself: every match is perfect (an untrained network may
    # give several lines the same descriptor, so not necessarily to itself).
    r = runner.invoke(app, ["match", str(folder / "a.png"), str(folder / "a.png"), "-o", str(tmp_path / "self.h5"), *fast_args])
    assert r.exit_code == 0, r.output
    with h5py.File(tmp_path / "self.h5", "r") as f:
        m = f[list_pairs(f)[0]]["matches0"][()]
        sc = f[list_pairs(f)[0]]["matching_scores0"][()]
    assert (m >= 0).any() and np.allclose(sc[m >= 0], 1, atol=1e-4)


def test_info(runner, feats, tmp_path):
    r = runner.invoke(app, ["info", str(feats)])
    assert r.exit_code == 0, r.output
    assert "images" in r.stdout and "random:tiny" in r.stdout
    assert "refinement off" in " ".join(r.stdout.split())  # the random model's setting
    r = runner.invoke(app, ["info", str(feats), "--json", "--images"])
    s = json.loads(r.stdout)
    assert s["images"] == 3 and s["lines_total"] == 36 and s["descriptor_dim"] == 64
    assert s["model"] == "random:tiny" and s["per_image"]["sub/b.jpg"] == 12 and s["pairs"] == 0
    r = runner.invoke(app, ["info", str(tmp_path / "nope.h5")])
    assert r.exit_code == 2 and "no such file" in r.stderr
    (tmp_path / "t.h5").write_text("text")
    r = runner.invoke(app, ["info", str(tmp_path / "t.h5")])
    assert r.exit_code == 2 and "is not an HDF5 results file" in r.stderr
    assert "not touching it" not in r.stderr  # reading never writes: no advice to delete
