"""``elsd_core.read_matches`` finds a pair stored in either order (as hloc's find_pair)."""

import numpy as np
import pytest

from elsd_core import read_matches
from elsd_core.io.h5 import ResultsFile
from elsd_core.io.pairs import invert_matches

M_AB = np.array([2, -1, 0])  # a has 3 lines, b has 4: a0 -> b2, a2 -> b0
S_AB = np.array([0.9, 0.0, 0.7])


def _features(path, n_a=3, n_b=4):
    rf = ResultsFile(path)
    rf.write_images(
        [
            {"key": k, "lines": np.zeros((n, 2, 2)), "scores": np.ones(n), "image_size": (8, 8)}
            for k, n in (("a.png", n_a), ("sub/b.png", n_b))
        ]
    )
    return rf


def test_pair_in_stored_order_and_reversed(tmp_path):
    path = tmp_path / "two.h5"  # an elsd match A B -o file: both images' lines are in it
    _features(path).write_pairs([("a.png", "sub/b.png", M_AB, S_AB)])
    m, s = read_matches(path, "a.png", "sub/b.png")
    assert m.tolist() == [2, -1, 0] and m.dtype == np.int32 and s.dtype == np.float32
    m, s = read_matches(path, "sub/b.png", "a.png")  # KeyError before the fix
    assert m.tolist() == [2, -1, 0, -1] and m.dtype == np.int32
    np.testing.assert_allclose(s, [0.7, 0, 0.9, 0])
    with pytest.raises(KeyError, match="either order"):
        read_matches(path, "a.png", "c.png")


def test_reversed_pair_counts_lines_in_the_features_file(tmp_path):
    feats = tmp_path / "feats.h5"
    _features(feats)
    path = tmp_path / "matches.h5"  # an elsd match --pairs file: pairs only
    ResultsFile(path, features="feats.h5").write_pairs([("a.png", "sub/b.png", M_AB, S_AB)])
    assert read_matches(path, "sub/b.png", "a.png")[0].tolist() == [2, -1, 0, -1]
    moved = tmp_path / "elsewhere" / "matches.h5"
    moved.parent.mkdir()
    moved.write_bytes(path.read_bytes())
    with pytest.raises(ValueError, match="pass features="):
        read_matches(moved, "sub/b.png", "a.png")
    assert read_matches(moved, "sub/b.png", "a.png", features=feats)[0].tolist() == [2, -1, 0, -1]
    _features(feats, n_b=2)  # another features file: b has fewer lines than the matches say
    with pytest.raises(ValueError, match="another features file"):
        read_matches(path, "sub/b.png", "a.png")


def test_invert_matches():
    m1, s1 = invert_matches(M_AB, S_AB, 4)
    m0, s0 = invert_matches(m1, s1, 3)
    assert m0.tolist() == M_AB.tolist() and np.allclose(s0, S_AB)  # one-to-one: an involution
    # Without cross-check two lines can share one: the inverse keeps the best-scoring one.
    m1, s1 = invert_matches(np.array([1, 1, -1]), np.array([0.5, 0.8, 0]), 2)
    assert m1.tolist() == [-1, 1] and np.allclose(s1, [0, 0.8])


def test_parse_pairs(tmp_path):
    from elsd_core.io.pairs import PairsFileError, parse_pairs

    p = tmp_path / "pairs.txt"
    p.write_text("# comment\na.png b.png\n\nmy photo.png b.png\na.png b.png\n")
    assert parse_pairs(p, {"a.png", "b.png", "my photo.png"}) == [("a.png", "b.png"), ("my photo.png", "b.png")]
    with pytest.raises(PairsFileError, match=r"pairs.txt:4: expected 'name0 name1'"):
        parse_pairs(p, {"a.png", "b.png"})
    p.write_bytes(b"\xff\xfe")
    with pytest.raises(PairsFileError, match="cannot read pairs file"):
        parse_pairs(p)


def test_refuse_shared_groups():
    from elsd_core.io.pairs import PairsFileError, refuse_shared_groups

    refuse_shared_groups([("a.png", "b/c.png"), ("a.png", "d.png")], "p.txt", "m.h5")
    with pytest.raises(PairsFileError, match=r"would share the group 'a.png/b-c.png' of 'm.h5'"):
        refuse_shared_groups([("a.png", "b/c.png"), ("a.png", "b-c.png")], "p.txt", "m.h5")
