"""elsd_core.io.merge: shards merged equal the unsharded file; conflicts and other settings
are refused (writing nothing); a merge cut short is completed by running it again."""

import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
from image_factory import write_scene

from elsd_core.data.images import list_images
from elsd_core.inference.detector import Detector
from elsd_core.io.h5 import image_keys, read_file_attrs
from elsd_core.io.merge import MergeConflict, merge_results
from elsd_core.runs.pipeline import run_detection, shard

FAST = dict(device="cpu", input_size=64, threshold=0.0, max_lines=12)


def assert_same_file(a, b, atol=0.0):
    """Same groups, file and group attributes, and data (within ``atol``)."""
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        assert read_file_attrs(fa) == read_file_attrs(fb)
        keys = image_keys(fa)
        assert keys == image_keys(fb)
        for k in keys:
            ga, gb = fa[k], fb[k]
            assert sorted(ga) == sorted(gb), k
            assert {n: np.asarray(v).tolist() for n, v in ga.attrs.items()} == {
                n: np.asarray(v).tolist() for n, v in gb.attrs.items()
            }, k
            for name in ga:
                x, y = ga[name][()], gb[name][()]
                assert x.shape == y.shape and x.dtype == y.dtype, (k, name)
                np.testing.assert_allclose(x, y, rtol=0, atol=atol, err_msg=f"{k}/{name}")


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """Seven images, the unsharded file, and three shard files."""
    tmp = tmp_path_factory.mktemp("merge")
    for i in range(6):
        write_scene(tmp / "imgs" / f"{'sub/' if i % 2 else ''}img_{i}.png", 64, 48, seed=i)
    write_scene(tmp / "imgs" / "z.jpg", 50, 40, seed=9)
    items = list_images([tmp / "imgs"], recursive=True)
    det = Detector.random("tiny", **FAST)
    run_detection(det, items, tmp / "full.h5", workers=0, created_by="elsd detect")
    parts = []
    for k in (1, 2, 3):
        parts.append(tmp / f"part{k}.h5")
        run_detection(det, shard(items, k, 3), parts[-1], workers=0, created_by="elsd detect")
    return tmp, items, det, parts


def test_shards_are_a_deterministic_split(made):
    _, items, _, _ = made
    shards = [shard(items, k, 3) for k in (1, 2, 3)]
    keys = [it.key for s in shards for it in s]
    assert keys == sorted(it.key for it in items)  # contiguous blocks of the sorted list
    assert sorted(len(s) for s in shards) == [2, 2, 3]
    assert shard(list(reversed(items)), 2, 3) == shards[1]
    with pytest.raises(ValueError):
        shard(items, 4, 3)


def test_three_shards_merged_equal_the_unsharded_file(made, tmp_path):
    tmp, _, _, parts = made
    out = tmp_path / "merged.h5"
    s = merge_results(out, parts)
    assert (s.copied, s.already, s.images, s.parts) == (7, 0, 7, 3)
    assert_same_file(out, tmp / "full.h5")
    again = merge_results(out, parts)  # nothing left to do
    assert (again.copied, again.already) == (0, 7)
    assert_same_file(out, tmp / "full.h5")


def test_merge_cut_short_is_completed_by_running_it_again(made, tmp_path):
    tmp, _, _, parts = made
    out = tmp_path / "merged.h5"
    merge_results(out, parts[:1])
    with h5py.File(parts[1], "r") as f:
        key = image_keys(f)[0]
    with h5py.File(out, "a") as f:  # a group left without its marker by a killed merge
        g = f.create_group(key)
        g.create_dataset("scores", data=np.zeros(3, np.float32))
    with h5py.File(out, "r") as f:
        assert len(image_keys(f)) == 2  # the half-written group is not listed
    s = merge_results(out, parts)
    assert (s.copied, s.already) == (5, 2)
    assert_same_file(out, tmp / "full.h5")


def test_identical_duplicates_are_copied_once(made, tmp_path):
    tmp, _, _, parts = made
    out = tmp_path / "merged.h5"
    s = merge_results(out, [*parts, tmp / "full.h5"])
    assert (s.copied, s.duplicates, s.images) == (7, 7, 7)
    assert_same_file(out, tmp / "full.h5")


def test_conflicting_duplicate_is_refused(made, tmp_path):
    _tmp, _, _, parts = made
    other = tmp_path / "other.h5"
    merge_results(other, [parts[0]])
    with h5py.File(other, "a") as f:
        key = image_keys(f)[0]
        f[key]["lines"][0, 0, 0] += 1.0
    out = tmp_path / "merged.h5"
    with pytest.raises(MergeConflict) as e:
        merge_results(out, [*parts, other])
    msg = str(e.value)
    assert "\n" not in msg and repr(key) in msg and "differs" in msg and "other.h5" in msg
    assert not out.exists()  # refused before writing anything


def test_other_settings_are_refused(made, tmp_path):
    _tmp, items, _, parts = made
    five = tmp_path / "five.h5"
    run_detection(Detector.random("tiny", **{**FAST, "max_lines": 5}), items[:2], five, workers=0)
    out = tmp_path / "merged.h5"
    with pytest.raises(MergeConflict) as e:
        merge_results(out, [parts[0], five])
    msg = str(e.value)
    assert "\n" not in msg and "other settings" in msg and "decode.max_lines 12 -> 5" in msg
    assert not out.exists()
    merge_results(out, [parts[0]])
    with pytest.raises(MergeConflict):  # into an output of other settings
        merge_results(out, [five])


def _two_image_file(path, other: str, lines_a):
    """A file as `elsd match a.png OTHER -o PATH` writes it: both images, then the pair
    (whose group "a.png/OTHER" lies inside the image group "a.png")."""
    from elsd_core.io.h5 import ResultsFile

    rf = ResultsFile(path, settings={"model": "m", "cross_check": True}, model="m")
    rf.write_images(
        [
            {"key": "a.png", "lines": lines_a, "scores": np.ones(2), "image_size": (8, 8)},
            {"key": other, "lines": np.ones((1, 2, 2)), "scores": np.ones(1), "image_size": (8, 8)},
        ]
    )
    rf.write_pairs([("a.png", other, np.array([0, -1]), np.array([0.9, 0]))])


def test_two_image_matches_files_sharing_an_image_merge(tmp_path):
    """The image group "a.png" of `elsd match a.png b.png` holds the pair a.png/b.png, that
    of `elsd match a.png c.png` the pair a.png/c.png: the image is the same (its lines
    equal to float32 rounding), the pairs are groups of their own."""
    from elsd_core.io.h5 import list_pairs, read_features, read_matches

    lines = np.arange(8, dtype=np.float32).reshape(2, 2, 2) * 10
    _two_image_file(tmp_path / "ab.h5", "b.png", lines)
    _two_image_file(tmp_path / "ac.h5", "c.png", lines + 1e-6)
    out = tmp_path / "merged.h5"
    s = merge_results(out, [tmp_path / "ab.h5", tmp_path / "ac.h5"])
    assert (s.images, s.pairs, s.duplicates) == (3, 2, 1)
    with h5py.File(out, "r") as f:
        assert image_keys(f) == ["a.png", "b.png", "c.png"]
        assert list_pairs(f) == ["a.png/b.png", "a.png/c.png"]
        assert read_matches(f, "a.png", "c.png")[0].tolist() == [0, -1]
        np.testing.assert_array_equal(read_features(f, "a.png")["lines"], lines)
    _two_image_file(tmp_path / "other.h5", "d.png", lines + 1)  # another a.png
    with pytest.raises(MergeConflict, match=r"'a.png' differs"):
        merge_results(tmp_path / "m2.h5", [tmp_path / "ab.h5", tmp_path / "other.h5"])


def _one_image_file(path, lines, key="a.png"):
    """A results file holding one image ``key`` with ``lines`` (N, 2, 2)."""
    from elsd_core.io.h5 import ResultsFile

    rf = ResultsFile(path, settings={"model": "m"}, model="m")
    rf.write_images(
        [
            {
                "key": key,
                "lines": np.asarray(lines, np.float32),
                "scores": np.ones(len(lines), np.float32),
                "image_size": (8, 8),
            }
        ]
    )


LINES = np.array([[[1.0, 1.0], [2.0, 1.0]], [[1.0, 2.0], [1.0, 1.5]]], np.float32)


@pytest.mark.parametrize("delta, same", [(0.0, True), (4e-6, True), (1e-4, False), (0.05, False)])
def test_duplicates_equal_to_float32_rounding_only(tmp_path, delta, same):
    """Values near 1 agree within 1e-5 + 1e-5 x 1 = 2e-5: 4e-6 apart they are one image,
    1e-4 or 0.05 apart a conflict."""
    from elsd_core.io.merge import same_values

    assert same_values(LINES, LINES + delta) is same
    _one_image_file(tmp_path / "p1.h5", LINES)
    _one_image_file(tmp_path / "p2.h5", LINES + delta)
    out = tmp_path / "out.h5"
    if same:
        assert merge_results(out, [tmp_path / "p1.h5", tmp_path / "p2.h5"]).duplicates == 1
    else:
        with pytest.raises(MergeConflict, match=r"'a.png' differs"):
            merge_results(out, [tmp_path / "p1.h5", tmp_path / "p2.h5"])
        assert not out.exists()


def test_a_part_conflicting_with_the_output_is_refused(tmp_path):
    """The output holds a.png; a part with another a.png is refused and the output kept."""
    from elsd_core.io.h5 import read_features

    out = tmp_path / "out.h5"
    _one_image_file(tmp_path / "p1.h5", LINES)
    _one_image_file(tmp_path / "p2.h5", LINES + 1, key="a.png")
    _one_image_file(tmp_path / "p3.h5", LINES, key="b.png")
    merge_results(out, [tmp_path / "p1.h5"])
    with pytest.raises(MergeConflict, match=r"'a.png' differs"):
        merge_results(out, [tmp_path / "p2.h5", tmp_path / "p3.h5"])
    with h5py.File(out, "r") as f:
        assert image_keys(f) == ["a.png"]
        np.testing.assert_array_equal(read_features(f, "a.png")["lines"], LINES)


def test_groups_are_copied_with_their_marker_last(tmp_path, monkeypatch):
    """Each group's datasets are copied with ``lines`` (image) and ``matches0`` (pair)
    after all the others: a merge killed in between leaves the group unlisted."""
    from elsd_core.io.h5 import list_pairs

    _two_image_file(tmp_path / "ab.h5", "b.png", LINES)
    copied = []
    real_copy = h5py.Group.copy

    def recording_copy(self, source, dest, name=None, **kw):
        copied.append((dest.name.strip("/"), name))
        return real_copy(self, source, dest, name=name, **kw)

    monkeypatch.setattr(h5py.Group, "copy", recording_copy)
    merge_results(tmp_path / "out.h5", [tmp_path / "ab.h5"])
    groups = {}
    for g, name in copied:
        groups.setdefault(g, []).append(name)
    assert set(groups) == {"a.png", "b.png", "a.png/b.png"}
    for g, names in groups.items():
        marker = "matches0" if "/" in g else "lines"
        assert names[-1] == marker and names.count(marker) == 1 and len(names) > 1, (g, names)
    with h5py.File(tmp_path / "out.h5", "r") as f:
        assert image_keys(f) == ["a.png", "b.png"] and list_pairs(f) == ["a.png/b.png"]
