import numpy as np
import pytest
import torch

from elsd_core.inference.matching import match_nn, mutual_matches


def unit(x):
    return x / np.linalg.norm(x, axis=1, keepdims=True)


@pytest.fixture
def descs(rng):
    d1 = unit(rng.normal(size=(30, 16))).astype(np.float32)
    perm = rng.permutation(30)[:20]
    d0 = unit(d1[perm] + 0.05 * rng.normal(size=(20, 16))).astype(np.float32)
    return d0, d1, perm


def test_recovers_permutation(descs):
    d0, d1, perm = descs
    m, s = match_nn(d0, d1)
    assert m.dtype == np.int64 and s.dtype == np.float32 and m.shape == (20,)
    np.testing.assert_array_equal(m, perm)
    assert (s > 0.9).all()


def test_cross_check_is_symmetric(rng):
    d0 = unit(rng.normal(size=(40, 8))).astype(np.float32)
    d1 = unit(rng.normal(size=(50, 8))).astype(np.float32)
    m01, _ = match_nn(d0, d1)
    m10, _ = match_nn(d1, d0)
    pairs01 = {(i, j) for i, j in mutual_matches(m01)}
    pairs10 = {(i, j) for j, i in mutual_matches(m10)}
    assert pairs01 == pairs10 and pairs01
    # Without cross-check every line gets its nearest neighbour.
    m, _ = match_nn(d0, d1, cross_check=False)
    assert (m >= 0).all() and len(pairs01) < len(m)


@pytest.mark.parametrize("n0,n1", [(0, 5), (5, 0), (0, 0)])
def test_empty(n0, n1):
    m, s = match_nn(np.zeros((n0, 8), np.float32), np.zeros((n1, 8), np.float32))
    assert m.shape == (n0,) and s.shape == (n0,) and (m == -1).all()
    if n0 == 0:
        m, s = match_nn(np.zeros((0,)), np.zeros((n1, 8)))  # a bare empty array
        assert m.shape == (0,)
    mt, _st = match_nn(torch.zeros(n0, 8), torch.zeros(n1, 8))
    assert mt.shape == (n0,) and mt.dtype == torch.int64 and (mt == -1).all()


def test_max_distance(descs):
    d0, d1, perm = descs
    m, s = match_nn(d0, d1, max_distance=0.0)
    assert (m == -1).all() and (s == 0).all()
    m, s = match_nn(d0, d1, max_distance=2.0)
    np.testing.assert_array_equal(m, perm)
    dist = np.sqrt(np.clip(2 - 2 * s, 0, None))
    thr = float(np.median(dist))
    m2, _ = match_nn(d0, d1, max_distance=thr)
    assert ((m2 >= 0) == (dist <= thr)).all()


def test_ratio():
    d1 = np.eye(4, dtype=np.float32)
    # Line 0 is ambiguous between columns 0 and 1, line 1 is clearly column 2.
    d0 = unit(np.array([[1, 0.95, 0, 0], [0, 0, 1, 0.05]], np.float32))
    m, _ = match_nn(d0, d1, cross_check=False, ratio=0.8)
    assert m.tolist() == [-1, 2]
    m, _ = match_nn(d0, d1, cross_check=False)
    assert m.tolist() == [0, 2]
    # A single candidate has no second neighbour: the ratio test passes it.
    m, _ = match_nn(d0[:1], d1[:1], ratio=0.5)
    assert m.tolist() == [0]


def test_torch_matches_numpy(descs):
    d0, d1, _ = descs
    m, s = match_nn(d0, d1, ratio=0.9, max_distance=1.0)
    mt, st = match_nn(torch.from_numpy(d0), torch.from_numpy(d1), ratio=0.9, max_distance=1.0)
    np.testing.assert_array_equal(m, mt.numpy())
    np.testing.assert_allclose(s, st.numpy(), atol=1e-6)


def test_dimension_mismatch():
    with pytest.raises(ValueError):
        match_nn(np.ones((2, 3)), np.ones((2, 4)))


def test_torch_cross_check_drops_non_mutual_neighbours(rng):
    """Lines 0 and 1 of image 0 both have column 0 as nearest neighbour, and column 0's
    nearest is line 0: line 1 is not a mutual match (a permutation, where every nearest
    neighbour is mutual, cannot show this)."""
    d1 = np.eye(3, dtype=np.float32)
    d0 = unit(np.array([[1, 0, 0], [0.9, 0.436, 0], [0, 0.1, 1]], np.float32))
    for cross_check, expect in ((True, [0, -1, 2]), (False, [0, 0, 2])):
        m, s = match_nn(d0, d1, cross_check=cross_check)
        mt, st = match_nn(torch.from_numpy(d0), torch.from_numpy(d1), cross_check=cross_check)
        assert m.tolist() == expect and mt.tolist() == expect
        np.testing.assert_allclose(st.numpy(), s, atol=1e-6)
    assert st[1] > 0.8 and match_nn(torch.from_numpy(d0), torch.from_numpy(d1))[1][1] == 0
    # Random sets, where many nearest neighbours are one-sided: torch agrees with numpy.
    a = unit(rng.normal(size=(40, 8))).astype(np.float32)
    b = unit(rng.normal(size=(50, 8))).astype(np.float32)
    m, _ = match_nn(a, b)
    mt, _ = match_nn(torch.from_numpy(a), torch.from_numpy(b))
    assert (m == -1).sum() >= 5
    np.testing.assert_array_equal(mt.numpy(), m)


def test_min_score_and_the_default_matcher():
    """A mutual match of cosine 0.5 is kept by plain mutual NN (match_nn's own default) and
    dropped by the default of elsd match / elsd_core.match (cosine >= 0.6, issue 17 item 8)."""
    from elsd_core import match
    from elsd_core.inference.matching import DEFAULT_MATCHING
    from elsd_core.runs.tracking import link_frames

    assert DEFAULT_MATCHING == {"cross_check": True, "max_distance": None, "ratio": None, "min_score": 0.6}
    d1 = np.eye(3, dtype=np.float32)
    d0 = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 0.5]], np.float32)  # row 2: similarity 0.5 with column 2
    m, s = match_nn(d0, d1)
    assert m.tolist() == [0, 1, 2] and abs(s[2] - 0.5) < 1e-6
    for got in (
        match_nn(d0, d1, min_score=0.6),
        match(d0, d1),
        link_frames({"descriptors": d0}, {"descriptors": d1}, min_score=0.6),
    ):
        assert got[0].tolist() == [0, 1, -1] and got[1][2] == 0
    mt, _st = match_nn(torch.from_numpy(d0), torch.from_numpy(d1), min_score=0.6)
    assert mt.tolist() == [0, 1, -1]
    assert match(d0, d1, min_score=None)[0].tolist() == [0, 1, 2]
    # With a displacement gate tracking filters by score too.
    lines = np.zeros((3, 2, 2), np.float32)
    m, _ = link_frames(
        {"descriptors": d0, "lines": lines}, {"descriptors": d1, "lines": lines}, min_score=0.6, max_displacement=5
    )
    assert m.tolist() == [0, 1, -1]


RATIOS = [0.70, 0.79, 0.798, 0.802, 0.81, 0.90]


def ratio_descriptors():
    """Line i of image 0 is e_{2i}; image 1 holds, in the plane of e_{2i} and e_{2i+1}, a
    nearest candidate at angle a_i and a second at 60 degrees (chord 2 sin 30 = 1), so the
    distance ratio is 2 sin(a_i / 2) = RATIOS[i]."""
    n = len(RATIOS)
    d0 = np.zeros((n, 2 * n), np.float32)
    d1 = np.zeros((2 * n, 2 * n), np.float32)
    for i, r in enumerate(RATIOS):
        a, b = 2 * np.arcsin(r / 2), np.pi / 3
        d0[i, 2 * i] = 1
        d1[2 * i, 2 * i : 2 * i + 2] = np.cos(a), np.sin(a)
        d1[2 * i + 1, 2 * i : 2 * i + 2] = np.cos(b), -np.sin(b)
    return d0, d1


@pytest.mark.parametrize("as_torch", [False, True])
@pytest.mark.parametrize("cross_check", [False, True])
def test_ratio_test_at_the_threshold(as_torch, cross_check):
    """Ratios just below 0.8 pass, just above it fail, on numpy and torch alike."""
    d0, d1 = ratio_descriptors()
    if as_torch:
        d0, d1 = torch.from_numpy(d0), torch.from_numpy(d1)
    m, s = match_nn(d0, d1, cross_check=cross_check, ratio=0.8)
    m, s = np.asarray(m), np.asarray(s)
    expected = [2 * i if r < 0.8 else -1 for i, r in enumerate(RATIOS)]
    assert m.tolist() == expected
    cos_a = 1 - np.array(RATIOS) ** 2 / 2  # chord r: cos a = 1 - r^2 / 2
    np.testing.assert_allclose(s, np.where(np.array(expected) >= 0, cos_a, 0), atol=1e-6)
    m, _ = match_nn(d0, d1, cross_check=cross_check)  # no ratio test: all matched
    assert np.asarray(m).tolist() == [2 * i for i in range(len(RATIOS))]


def test_match_quality_separates_a_warp_from_random_matches():
    from elsd_core.inference.matching import match_quality

    rng = np.random.default_rng(0)
    lines0 = rng.uniform(0, 320, (40, 2, 2))
    H = np.array([[0.9, 0.1, 12.0], [-0.05, 1.0, 4.0], [1e-4, 0.0, 1.0]])
    pts = np.concatenate([lines0.reshape(-1, 2), np.ones((80, 1))], 1) @ H.T
    lines1 = (pts[:, :2] / pts[:, 2:]).reshape(-1, 2, 2)[:, ::-1]  # endpoints swapped: no matter
    matches = np.arange(40)
    scores = np.full(40, 0.8, np.float32)
    right = match_quality(lines0, lines1, matches, scores, (320, 320))
    assert right["matches"] == 40 and right["homography_inliers"] == 40 and right["inlier_ratio"] == 1.0
    assert right["score_median"] == pytest.approx(0.8)
    wrong = match_quality(lines0, lines1, rng.permutation(40), scores, (320, 320))
    assert wrong["inlier_ratio"] < 0.3
    few = match_quality(lines0, lines1, np.r_[np.arange(4), np.full(36, -1)], scores, (320, 320))
    assert few["matches"] == 4 and few["homography_inliers"] == 0
    none = match_quality(lines0, lines1, np.full(40, -1), scores, (320, 320))
    assert none["matches"] == 0 and np.isnan(none["score_median"])
