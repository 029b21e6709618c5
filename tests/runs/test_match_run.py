"""``run_matching``: the pairs of a list matched into a matches file, from Python."""

from __future__ import annotations

import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from elsd_core.inference.matching import match_nn
from elsd_core.inference.params import ParameterError
from elsd_core.io.errors import MissingDescriptorsError, ResultsFileError
from elsd_core.io.h5 import ResultsFile, list_pairs, read_features, read_matches
from elsd_core.io.pairs import PairsFileError, read_pair
from elsd_core.runs.match_run import MatchSummary, run_matching

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
from image_factory import write_scene


def _unit(rng, n, d=16):
    x = rng.normal(size=(n, d)).astype(np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


@pytest.fixture
def feats(tmp_path):
    """A features file of three images with (N, 16) unit descriptors; b's are a's, shuffled."""
    rng = np.random.default_rng(0)
    a = _unit(rng, 6)
    desc = {"a.png": a, "sub/b.png": a[::-1].copy(), "c.png": _unit(rng, 4)}
    path = tmp_path / "feats.h5"
    ResultsFile(path).write_images(
        [
            {
                "key": k,
                "lines": np.zeros((len(d), 2, 2), np.float32),
                "scores": np.ones(len(d), np.float32),
                "image_size": (32, 32),
                "descriptors": d,
            }
            for k, d in desc.items()
        ]
    )
    return path


def _pairs(tmp_path, text, name="pairs.txt"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_pairs_file_matched_skipped_and_failed(feats, tmp_path):
    pairs = _pairs(tmp_path, "# pairs\na.png sub/b.png\nc.png a.png\na.png sub/b.png\na.png nope.png\n")
    out = tmp_path / "matches.h5"
    seen, errors = [], []
    s = run_matching(
        pairs,
        feats,
        out,
        on_start=seen.append,
        on_pair=lambda a, b, n: seen.append((a, b, n)),
        on_error=lambda p, r: errors.append((p, r)),
    )
    assert isinstance(s, MatchSummary)
    assert (s.total, s.matched, s.skipped, len(s.failed)) == (3, 2, 0, 1)
    assert seen[0] == 3 and seen[-1] == ("a.png", "nope.png", -1)
    assert errors == [(("a.png", "nope.png"), "'nope.png' is not in 'feats.h5'")]
    with h5py.File(out, "r") as f:
        assert list_pairs(f) == ["a.png/sub-b.png", "c.png/a.png"]
        m, sc = read_matches(f, "a.png", "sub/b.png")
        g = h5py.File(feats, "r")
        expected = match_nn(read_features(g, "a.png")["descriptors"], read_features(g, "sub/b.png")["descriptors"])
        g.close()
    assert m.shape == (6,) and m.dtype == np.int32 and sc.dtype == np.float32
    assert m.tolist() == expected[0].tolist() == [5, 4, 3, 2, 1, 0]
    assert s.matches == 6 + int((read_pair(out, "c.png", "a.png")[0] >= 0).sum())
    again = run_matching(pairs, feats, out)
    assert (again.matched, again.skipped) == (0, 2)


def test_pair_sequence_and_settings_refused(feats, tmp_path):
    out = tmp_path / "m.h5"
    s = run_matching([("a.png", "sub/b.png")], feats, out, min_score=None)
    assert s.matched == 1 and s.failed == []
    with pytest.raises(ResultsFileError, match="min_score") as e:
        run_matching([("a.png", "sub/b.png")], feats, out, ratio=0.8)
    assert "overwrite=True" in str(e.value) and "--" not in str(e.value)
    s = run_matching([("c.png", "a.png")], feats, out, ratio=0.8, overwrite=True)
    assert s.matched == 1 and s.dropped == 1


def test_refusals(feats, tmp_path):
    out = tmp_path / "m.h5"
    with pytest.raises(PairsFileError, match="does not exist"):
        run_matching(tmp_path / "none.txt", feats, out)
    with pytest.raises(ResultsFileError, match="does not exist"):
        run_matching([("a.png", "c.png")], tmp_path / "none.h5", out)
    with pytest.raises(ParameterError) as e:
        run_matching([("a.png", "c.png")], feats, feats)
    assert e.value.param == "output"
    with pytest.raises(PairsFileError, match=r"pairs.txt:2: expected 'name0 name1'"):
        run_matching(_pairs(tmp_path, "a.png c.png\na.png b c\n"), feats, out)
    with pytest.raises(PairsFileError, match="no pairs in"):
        run_matching(_pairs(tmp_path, "# nothing\n"), feats, out)
    with pytest.raises(PairsFileError, match="would share the group"):
        run_matching([("a.png", "sub/b.png"), ("a.png", "sub-b.png")], feats, out)
    bare = tmp_path / "bare.h5"
    ResultsFile(bare).write_images(
        [{"key": "a.png", "lines": np.zeros((1, 2, 2)), "scores": [1.0], "image_size": (8, 8)}]
    )
    with pytest.raises(MissingDescriptorsError, match="has no descriptors"):
        run_matching([("a.png", "a.png")], bare, out)
    assert not out.exists()  # every refusal comes before the output is made


def test_interrupt_keeps_finished_pairs(feats, tmp_path):
    out = tmp_path / "m.h5"

    def stop(a, b, n):
        if (a, b) == ("c.png", "a.png"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_matching([("a.png", "sub/b.png"), ("c.png", "a.png")], feats, out, on_pair=stop)
    with h5py.File(out, "r") as f:
        assert set(list_pairs(f)) == {"a.png/sub-b.png", "c.png/a.png"}  # the pending batch is written
    assert run_matching([("a.png", "sub/b.png"), ("c.png", "a.png")], feats, out).skipped == 2


def test_on_detected_tiny_images(tmp_path):
    """Describe tiny images with the random network (run_detection), then match them."""
    from elsd_core.data.images import list_images
    from elsd_core.inference.detector import Detector
    from elsd_core.runs.pipeline import run_detection

    write_scene(tmp_path / "imgs" / "a.png", 64, 48, seed=0)
    write_scene(tmp_path / "imgs" / "b.png", 80, 60, seed=1)
    det = Detector(model="random:tiny", device="cpu", input_size=64, threshold=0.0, max_lines=12)
    feats = tmp_path / "feats.h5"
    run_detection(det, list_images([tmp_path / "imgs"]), feats, descriptors=True, workers=0)
    s = run_matching([("a.png", "b.png")], feats, tmp_path / "m.h5")
    m, _sc = read_pair(tmp_path / "m.h5", "a.png", "b.png")
    with h5py.File(feats, "r") as f:
        n0, n1 = (len(read_features(f, k)["lines"]) for k in ("a.png", "b.png"))
    assert s.matched == 1 and m.shape == (n0,) and ((m >= -1) & (m < n1)).all()
    assert s.matches == int((m >= 0).sum())
