import json

import h5py
import numpy as np
import pytest
from image_factory import write_scene

from elsd_cli.app import app
from elsd_core.io.h5 import ResultsFile, image_keys, list_pairs, read_features, read_matches


@pytest.fixture
def feats(runner, folder, tmp_path, fast_args):
    out = tmp_path / "feats.h5"
    r = runner.invoke(app, ["describe", str(folder), "-r", "-o", str(out), *fast_args])
    assert r.exit_code == 0, r.output
    return out


def test_describe_own_lines(feats):
    with h5py.File(feats, "r") as f:
        for k in image_keys(f):
            feat = read_features(f, k)
            assert feat["descriptors"].shape == (len(feat["lines"]), 64)


def test_describe_given_lines(runner, folder, tmp_path, lines_args):
    given = tmp_path / "other_detector.h5"
    rf = ResultsFile(given)
    lines = np.array([[[1, 2], [40, 30]], [[5, 40], [60, 40]], [[10, 10], [10, 40]]], np.float32)
    rf.write_images([{"key": "a.png", "lines": lines, "scores": [0.9, 0.8, 0.7], "image_size": (64, 48)}])
    out = tmp_path / "desc.h5"
    r = runner.invoke(app, ["describe", str(folder), "-r", "--lines", str(given), "-o", str(out), *lines_args])
    assert r.exit_code == 1  # two images have no lines in the given file
    assert "no lines for it" in r.stderr and "sub/b.jpg" in r.stderr
    with h5py.File(out, "r") as f:
        assert image_keys(f) == ["a.png"]
        feat = read_features(f, "a.png")
    np.testing.assert_allclose(feat["lines"], lines)
    np.testing.assert_allclose(feat["scores"], [0.9, 0.8, 0.7])
    assert feat["descriptors"].shape == (3, 64)
    r = runner.invoke(app, ["describe", str(folder), "--lines", str(tmp_path / "nope.h5"), *lines_args])
    assert r.exit_code == 2


def test_describe_lines_of_a_plain_h5py_file(runner, folder, tmp_path, lines_args):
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
    r = runner.invoke(app, ["describe", str(folder), "-r", "--lines", str(given), "-o", str(out), *lines_args])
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


def test_describe_lines_of_another_image_size(runner, folder, tmp_path, lines_args):
    given = tmp_path / "other.h5"
    with h5py.File(given, "w") as f:
        f["a.png/lines"] = np.ones((1, 2, 2))
        f["a.png"].attrs["image_size"] = (640, 480)  # made on another copy of the image
    r = runner.invoke(
        app, ["describe", str(folder / "a.png"), "--lines", str(given), "-o", str(tmp_path / "d.h5"), *lines_args]
    )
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


def test_match_file_settings_describe_every_pair(runner, feats, tmp_path):
    """The matches file's settings describe all its pairs: adding with other settings is
    refused naming only what differs; --overwrite starts a new file (#17)."""
    from elsd_core.io.h5 import read_file_attrs

    (tmp_path / "p1.txt").write_text("a.png sub/b.jpg\n")
    (tmp_path / "p2.txt").write_text("sub/b.jpg sub/deeper/c.png\n")
    out = tmp_path / "matches.h5"

    def run(pairs, *extra):
        return runner.invoke(
            app, ["match", "--pairs", str(tmp_path / pairs), "--features", str(feats), "-o", str(out), *extra]
        )

    assert run("p1.txt").exit_code == 0
    with h5py.File(out, "r") as f:
        attrs = read_file_attrs(f)
        before = f["a.png/sub-b.jpg/matches0"][()]
    assert attrs["settings"]["ratio"] is None and attrs["settings"]["cross_check"] is True
    assert attrs["settings"]["min_score"] == 0.6  # the default chosen in docs/matching.md
    from elsd_core import read_matches as read_pair

    m_ba, _ = read_pair(out, "sub/b.jpg", "a.png")  # stored the other way round
    assert (before >= 0).any() and len(m_ba) == 12
    assert all(m_ba[j] == i for i, j in enumerate(before) if j >= 0)
    assert attrs["settings"]["features"] == "feats.h5" and attrs["settings"]["model"] == "random:tiny"
    r = run("p2.txt", "--ratio", "0.9")
    assert r.exit_code == 2, r.output
    msg = r.stderr.strip()
    assert len(msg.splitlines()) == 1 and "ratio None -> 0.9" in msg and "--overwrite" in msg
    assert "cross_check" not in msg and "min_score" not in msg and "features" not in msg
    with h5py.File(out, "r") as f:  # untouched
        assert list_pairs(f) == ["a.png/sub-b.jpg"] and read_file_attrs(f)["settings"]["ratio"] is None
    assert run("p2.txt").exit_code == 0  # same settings: added
    r = run("p2.txt", "--ratio", "0.9", "--overwrite")
    assert r.exit_code == 0, r.output
    with h5py.File(out, "r") as f:  # a new file: only the pair of this run, with its settings
        assert list_pairs(f) == ["sub-b.jpg/sub-deeper-c.png"]
        attrs = read_file_attrs(f)
    assert attrs["settings"]["ratio"] == 0.9 and attrs["matching"]["ratio"] == 0.9
    # A file of an older elsd (pairs, no settings) is not added to either.
    with h5py.File(out, "a") as f:
        del f.attrs["settings"]
    r = run("p1.txt")
    assert r.exit_code == 2 and "without a record of the settings" in r.stderr
    assert run("p1.txt", "--overwrite").exit_code == 0
    with h5py.File(out, "r") as f:
        assert (f["a.png/sub-b.jpg/matches0"][()] == before).all()


def test_match_two_images_settings_and_overlay(runner, folder, tmp_path, fast_args):
    fast_args = fast_args[:-2]  # no --workers here
    out = tmp_path / "m.h5"
    two = ["match", str(folder / "a.png"), str(folder / "sub/b.jpg"), "-o", str(out), *fast_args]
    assert runner.invoke(app, two).exit_code == 0
    r = runner.invoke(app, [*two, "--no-cross-check"])
    assert r.exit_code == 2 and "cross_check True -> False" in r.stderr and "decode" not in r.stderr
    r = runner.invoke(
        app, [*two, "--no-cross-check", "--overwrite", "--overlay", str(tmp_path / "o.png"), "--max-draw", "3"]
    )
    assert r.exit_code == 0, r.output
    with h5py.File(out, "r") as f:
        from elsd_core.io.h5 import read_file_attrs

        assert read_file_attrs(f)["settings"]["cross_check"] is False
    assert (tmp_path / "o.png").read_bytes()[:4] == b"\x89PNG"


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
    r = runner.invoke(
        app, ["match", "--pairs", str(tmp_path / "p.txt"), "--features", str(feats), "-o", str(tmp_path / "m.h5")]
    )
    assert r.exit_code == 0, r.output


def test_match_two_images(runner, folder, tmp_path, fast_args):
    import cv2

    fast_args = fast_args[:-2]  # no --workers here

    out, ov = tmp_path / "m.h5", tmp_path / "m.png"
    r = runner.invoke(
        app,
        ["match", str(folder / "a.png"), str(folder / "sub/b.jpg"), "-o", str(out), "--overlay", str(ov), *fast_args],
    )
    assert r.exit_code == 0, r.output
    assert "12 lines" in r.stdout and "matches" in r.stdout
    with h5py.File(out, "r") as f:
        assert image_keys(f) == ["a.png", "b.jpg"] and list_pairs(f) == ["a.png/b.jpg"]
        assert f["a.png"]["descriptors"].shape == (12, 64)
    img = cv2.imread(str(ov))
    assert img.shape == (60, 64 + 10 + 80, 3)
    # Matching an image with itself: every match is perfect (an untrained network may
    # give several lines the same descriptor, so not necessarily to itself).
    r = runner.invoke(
        app, ["match", str(folder / "a.png"), str(folder / "a.png"), "-o", str(tmp_path / "self.h5"), *fast_args]
    )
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


def test_info_names_the_refinement_passes(runner, folder, tmp_path, fast_args):
    out = tmp_path / "refined.h5"
    r = runner.invoke(app, ["detect", str(folder / "a.png"), "-o", str(out), *fast_args, "--refine"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["info", str(out)])
    assert "refinement on (1 pass)" in " ".join(r.stdout.split())  # RefineConfig's default


def test_info_names_the_flip():
    import dataclasses

    from elsd_cli.commands.info import _config_text
    from elsd_core.model.config import DecodeConfig, preset

    cfg = dataclasses.asdict(preset("tiny"))
    assert "flip" not in _config_text(cfg)
    cfg["decode"] = dataclasses.asdict(DecodeConfig(flip=True, max_lines=1000))
    assert _config_text(cfg).endswith("max_lines 1000, refinement off, test-time flip")


def test_match_pairs_that_would_share_a_group(runner, tmp_path, fast_args):
    """hloc's pair groups replace '/' by '-': (a.png, sub/b.jpg) and (a.png, sub-b.jpg)
    would be one group, so one pair would replace or skip the other; both are refused."""
    for name, seed in (("a.png", 0), ("sub/b.jpg", 1), ("sub-b.jpg", 2)):
        write_scene(tmp_path / "in" / name, 48, 36, seed=seed)
    feats = tmp_path / "f.h5"
    assert runner.invoke(app, ["describe", str(tmp_path / "in"), "-r", "-o", str(feats), *fast_args]).exit_code == 0
    out = tmp_path / "m.h5"

    def run(text):
        (tmp_path / "p.txt").write_text(text)
        return runner.invoke(
            app, ["match", "--pairs", str(tmp_path / "p.txt"), "--features", str(feats), "-o", str(out)]
        )

    r = run("a.png sub/b.jpg\na.png sub-b.jpg\n")
    assert r.exit_code == 2 and "would share the group 'a.png/sub-b.jpg'" in r.stderr
    assert not out.exists()
    r = run("a.png sub/b.jpg\na.png sub/b.jpg\n")  # listed twice: matched once
    assert r.exit_code == 0 and "1 pairs matched" in r.stdout
    r = run("a.png sub-b.jpg\n")  # the file's group holds the other pair
    assert r.exit_code == 2 and "holds the pair (a.png, sub/b.jpg)" in r.stderr
    with h5py.File(out, "r") as f:
        assert list_pairs(f) == ["a.png/sub-b.jpg"] and f["a.png/sub-b.jpg"].attrs["name1"] == "sub/b.jpg"


def test_two_image_matches_add_up_in_one_file(runner, folder, tmp_path, fast_args):
    """`match A B -o m.h5` then `match A C -o m.h5`: both pairs are in the file (the pair
    group a.png/b.jpg lies inside the image group a.png, which the second run kept)."""
    fast_args = fast_args[:-2]  # no --workers here
    out = tmp_path / "m.h5"

    def two(x, y, *extra):
        return runner.invoke(app, ["match", str(x), str(y), "-o", str(out), *fast_args, *extra])

    assert two(folder / "a.png", folder / "sub/b.jpg").exit_code == 0
    with h5py.File(out, "r") as f:
        ab, lines_a = read_matches(f, "a.png", "b.jpg"), read_features(f, "a.png")["lines"]
    r = two(folder / "a.png", folder / "sub/deeper/c.png")
    assert r.exit_code == 0, r.output
    with h5py.File(out, "r") as f:
        assert list_pairs(f) == ["a.png/b.jpg", "a.png/c.png"]
        assert image_keys(f) == ["a.png", "b.jpg", "c.png"]
        np.testing.assert_array_equal(read_matches(f, "a.png", "b.jpg")[0], ab[0])
        np.testing.assert_array_equal(read_features(f, "a.png")["lines"], lines_a)
    r = runner.invoke(app, ["info", str(out), "--json"])
    assert json.loads(r.stdout)["pairs"] == 2
    # Another image named a.png: its lines differ from the stored ones, which the pairs index.
    write_scene(tmp_path / "other" / "a.png", 72, 40, seed=7)
    r = two(tmp_path / "other" / "a.png", folder / "sub/b.jpg")
    assert r.exit_code == 2 and "already holds other lines for 'a.png'" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    with h5py.File(out, "r") as f:  # untouched
        assert list_pairs(f) == ["a.png/b.jpg", "a.png/c.png"]
        np.testing.assert_array_equal(read_features(f, "a.png")["lines"], lines_a)
        np.testing.assert_array_equal(read_matches(f, "a.png", "b.jpg")[0], ab[0])


def test_detect_and_describe_refuse_a_matches_file(runner, feats, folder, tmp_path, fast_args):
    """A matches file of --pairs holds pair groups only: detect/describe into it would
    relabel it and overwrite the pair groups (a.png/sub-b.jpg lies in a.png)."""
    (tmp_path / "p.txt").write_text("a.png sub/b.jpg\n")
    out = tmp_path / "matches.h5"
    r = runner.invoke(app, ["match", "--pairs", str(tmp_path / "p.txt"), "--features", str(feats), "-o", str(out)])
    assert r.exit_code == 0, r.output
    before = out.read_bytes()
    for command in ("detect", "describe"):
        r = runner.invoke(app, [command, str(folder / "a.png"), "-o", str(out), *fast_args])
        assert r.exit_code == 2, (command, r.output)
        msg = r.stderr.strip()
        assert len(msg.splitlines()) == 1 and "is a matches file (1 pair, from elsd match)" in msg
        assert f"elsd {command} does not write into it" in msg and "Traceback" not in r.output
        assert out.read_bytes() == before  # untouched
    with h5py.File(out, "r") as f:
        assert list_pairs(f) == ["a.png/sub-b.jpg"] and f.attrs["created_by"] == "elsd match"


def test_info_of_a_folder_says_so(runner, tmp_path):
    r = runner.invoke(app, ["info", str(tmp_path)])
    assert r.exit_code == 2 and "is a folder" in r.stderr and ".h5" in r.stderr
    assert "no such file" not in r.stderr


def test_info_shows_what_pairs_and_tracks_files_record(runner, feats, tmp_path):
    """No "model None" row: a --pairs matches file records its model in settings, a
    tracks file none (the row is left out)."""
    from elsd_core.runs.tracking import write_tracks

    (tmp_path / "p.txt").write_text("a.png sub/b.jpg\n")
    pairs = tmp_path / "matches.h5"
    runner.invoke(app, ["match", "--pairs", str(tmp_path / "p.txt"), "--features", str(feats), "-o", str(pairs)])
    tracks = tmp_path / "tracks.h5"
    write_tracks(
        tracks,
        "clip.mp4",
        ["clip.mp4/000000", "clip.mp4/000001"],
        [np.arange(2), np.arange(2)],
        [(np.array([0, 1]), np.ones(2))],
        created_by="elsd match --track",
        features="f.h5",
    )
    for path, model in ((pairs, "random:tiny"), (tracks, None)):
        r = runner.invoke(app, ["info", str(path)])
        assert r.exit_code == 0, r.output
        rows = {line.split()[0]: " ".join(line.split()[1:]) for line in r.stdout.splitlines() if line.strip()}
        assert "None" not in rows.values(), rows
        assert rows.get("model") == model and rows["pairs"] == "1"
        assert json.loads(runner.invoke(app, ["info", str(path), "--json"]).stdout)["model"] == model


def test_info_shows_the_lines_file_of_describe_lines(runner, folder, tmp_path, lines_args):
    given = tmp_path / "other.h5"
    with h5py.File(given, "w") as f:
        f["a.png/lines"] = np.array([[[1, 2], [40, 30]]], np.float32)
    out = tmp_path / "desc.h5"
    r = runner.invoke(app, ["describe", str(folder / "a.png"), "--lines", str(given), "-o", str(out), *lines_args])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["info", str(out)])
    assert "lines_from" in r.stdout and "other.h5" in r.stdout
    assert json.loads(runner.invoke(app, ["info", str(out), "--json"]).stdout)["lines_from"] == "other.h5"


def test_describe_lines_refuses_the_detection_options(runner, folder, tmp_path, lines_args):
    """With --lines nothing is detected: --threshold, --max-lines and --refine would be
    ignored but recorded in the file's settings, so they are refused."""
    given = tmp_path / "other.h5"
    with h5py.File(given, "w") as f:
        f["a.png/lines"] = np.array([[[1, 2], [40, 30]]], np.float32)
    out = tmp_path / "desc.h5"
    for extra in (
        ["--threshold", "0.5"],
        ["--max-lines", "10"],
        ["--no-refine"],
        ["--threshold", "0.5", "--max-lines", "10"],
    ):
        r = runner.invoke(
            app, ["describe", str(folder / "a.png"), "--lines", str(given), "-o", str(out), *lines_args, *extra]
        )
        assert r.exit_code == 2, r.output
        lines = [ln for ln in r.output.splitlines() if ln.strip()]
        assert len(lines) == 1 and "--lines" in lines[0] and extra[0] in lines[0], r.output
        assert not out.exists()


def test_match_overwrite_says_how_many_groups_it_dropped(runner, feats, tmp_path):
    pairs, one = tmp_path / "pairs.txt", tmp_path / "one.txt"
    pairs.write_text("a.png sub/b.jpg\nsub/b.jpg sub/deeper/c.png\n")
    one.write_text("a.png sub/b.jpg\n")
    out = tmp_path / "m.h5"
    assert runner.invoke(app, ["match", "--pairs", str(pairs), "--features", str(feats), "-o", str(out)]).exit_code == 0
    r = runner.invoke(app, ["match", "--pairs", str(one), "--features", str(feats), "-o", str(out), "--overwrite"])
    assert r.exit_code == 0, r.output
    assert "--overwrite dropped 1 group of the old file" in r.stdout


def test_match_two_images_reports_and_stores_the_match_quality(runner, folder, tmp_path, fast_args):
    """The share of matches that fit one homography, and the median score, in the summary
    line and as attributes of the pair group; matching an image with itself fits."""
    a = str(folder / "a.png")
    out = tmp_path / "self.h5"
    r = runner.invoke(app, ["match", a, a, "-o", str(out), *fast_args[:-2], "--max-lines", "40"])
    assert r.exit_code == 0, r.output
    assert "median score 1.00" in r.stdout and "fit one homography" in r.stdout, r.stdout
    with h5py.File(out, "r") as f:
        attrs = dict(f[list_pairs(f)[0]].attrs)
    assert {"homography_inliers", "inlier_ratio", "score_median"} <= set(attrs)
    assert attrs["inlier_ratio"] > 0.5 and "may not show the same scene" not in r.output


def test_match_two_images_warns_when_few_matches_agree(runner, folder, tmp_path, fast_args, monkeypatch):
    import elsd_core.inference.matching as matching

    real = matching.match_quality

    def weak(*args):
        q = real(*args)
        return {**q, "homography_inliers": 1, "inlier_ratio": 1 / max(q["matches"], 1)}

    monkeypatch.setattr(matching, "match_quality", weak)
    a = str(folder / "a.png")
    r = runner.invoke(app, ["match", a, a, *fast_args[:-2]])
    assert r.exit_code == 0, r.output
    assert "may not show the same scene" in r.stderr


def test_info_images_columns_are_aligned(runner, feats):
    r = runner.invoke(app, ["info", str(feats), "--images"])
    assert r.exit_code == 0, r.output
    rows = [
        ln.rstrip() for ln in r.stdout.splitlines() if ln.rstrip().endswith(" 12") and (".png" in ln or ".jpg" in ln)
    ]
    assert len(rows) == 3 and "\t" not in r.stdout
    assert len({len(ln) for ln in rows}) == 1, rows  # the counts end in one column
    assert any(ln.split()[:2] == ["image", "lines"] for ln in r.stdout.splitlines())
