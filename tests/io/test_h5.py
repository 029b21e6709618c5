import h5py
import numpy as np
import pytest

from elsd_core.io.h5 import (
    ResultsFile,
    ResultsFileError,
    check_output,
    colliding_pairs,
    has_image,
    image_keys,
    list_pairs,
    pair_key,
    read_features,
    read_file_attrs,
    read_matches,
    stored_pair,
    write_features,
    write_file_attrs,
    write_matches,
)


def test_features_roundtrip_and_nesting(tmp_path):
    path = tmp_path / "r.h5"
    rf = ResultsFile(path, model="m", config={"a": 1, "b": [1, 2]})
    lines = np.arange(12, dtype=np.float32).reshape(3, 2, 2)
    rf.write_images(
        [
            {
                "key": "sub/ü x.png",
                "lines": lines,
                "scores": np.ones(3),
                "image_size": (40, 30),
                "descriptors": np.ones((3, 8)),
            },
            {"key": "empty.png", "lines": np.zeros((0, 2, 2)), "scores": np.zeros(0), "image_size": (8, 8)},
        ],
        model="m",
    )
    with h5py.File(path, "r") as f:
        assert image_keys(f) == ["empty.png", "sub/ü x.png"]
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
        assert image_keys(f) == [] and not has_image(f, "half.png")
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
        assert stored_pair(f, "a-x.png/b.png") == ("a/x.png", "b.png")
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


def test_read_features_of_another_program(tmp_path):
    """Only ``lines`` is required: a file written with plain h5py is read (issue #17)."""
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f["a.png/lines"] = np.ones((3, 2, 2))  # float64, no scores, no attributes
        f["sub/b.jpg/lines"] = np.zeros((1, 2, 2), np.float32)
        f["sub/b.jpg/scores"] = [0.5]
        f["sub/b.jpg"].attrs["image_size"] = [80, 60]
    with h5py.File(path, "r") as f:
        assert image_keys(f) == ["a.png", "sub/b.jpg"]
        a = read_features(f, "a.png")
        assert a["lines"].shape == (3, 2, 2) and a["scores"] is None and a["image_size"] is None
        assert a["model"] == "" and "descriptors" not in a
        b = read_features(f, "sub/b.jpg")
        assert b["scores"].tolist() == [0.5] and b["image_size"] == (80, 60)
    assert ResultsFile(path).read_images(["a.png"])["a.png"]["lines"].shape == (3, 2, 2)


def test_new_file_drops_what_was_there(tmp_path):
    path = tmp_path / "r.h5"
    rf = ResultsFile(path, model="old")
    rf.write_images([{"key": "a.png", "lines": np.zeros((1, 2, 2)), "scores": [1], "image_size": (8, 8)}])
    rf.write_pairs([("a.png", "b.png", np.array([0]), np.array([1.0]))])
    rf = ResultsFile(path, new=True, model="new")
    assert rf.images == set() and rf.pairs == set() and rf.attrs.get("model") is None
    with h5py.File(path, "r") as f:
        assert image_keys(f) == [] and list_pairs(f) == [] and read_file_attrs(f)["model"] == "new"
    text = tmp_path / "notes.h5"
    text.write_text("x")
    with pytest.raises(ResultsFileError, match="not an HDF5 file"):
        ResultsFile(text, new=True)  # a new file never replaces one that is not HDF5
    assert text.read_text() == "x"


def test_check_output_creates_nothing(tmp_path):
    check_output(tmp_path / "a" / "b" / "out.h5")  # creatable
    assert list(tmp_path.iterdir()) == []
    blocker = tmp_path / "regular_file"
    blocker.write_text("x")
    with pytest.raises(ResultsFileError, match="not a folder"):
        check_output(blocker / "sub" / "out.h5")
    with pytest.raises(ResultsFileError, match="not an HDF5 file"):
        check_output(blocker)
    with pytest.raises(ResultsFileError, match="is a folder"):
        check_output(tmp_path)
    ResultsFile(tmp_path / "ok.h5")
    check_output(tmp_path / "ok.h5")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ok.h5", "regular_file"]


def test_marker_dataset_is_written_last(tmp_path, monkeypatch):
    """Crash safety: ``lines`` marks a group complete, so it is the last dataset written;
    a write that fails before it leaves a group that is not listed."""
    order = []
    real = h5py.Group.create_dataset

    def recording(self, name, *args, **kwargs):
        order.append(name)
        return real(self, name, *args, **kwargs)

    monkeypatch.setattr(h5py.Group, "create_dataset", recording)
    with h5py.File(tmp_path / "r.h5", "w") as f:
        write_features(f, "a.png", np.zeros((2, 2, 2)), np.ones(2), (10, 10), descriptors=np.ones((2, 4)))
        assert order == ["scores", "descriptors", "lines"]
        order.clear()
        write_features(f, "b.png", np.zeros((1, 2, 2)), np.ones(1), (10, 10))
        assert order[-1] == "lines" and order.count("lines") == 1

    def failing(self, name, *args, **kwargs):  # the disk fills up after the first dataset
        if order:
            raise OSError("no space left")
        order.append(name)
        return real(self, name, *args, **kwargs)

    order.clear()
    monkeypatch.setattr(h5py.Group, "create_dataset", failing)
    with h5py.File(tmp_path / "r.h5", "a") as f:
        with pytest.raises(OSError):
            write_features(f, "c.png", np.zeros((2, 2, 2)), np.ones(2), (10, 10), descriptors=np.ones((2, 4)))
        assert "c.png" in f and not has_image(f, "c.png")
        assert image_keys(f) == ["a.png", "b.png"]


def _hold_open(path, seconds: float):
    """Another process that holds ``path`` open for writing (and its HDF5 lock)."""
    import subprocess
    import sys

    code = (
        "import h5py, sys, time; f = h5py.File(sys.argv[1], 'a'); print('open', flush=True); "
        "time.sleep(float(sys.argv[2]))"
    )
    p = subprocess.Popen([sys.executable, "-c", code, str(path), str(seconds)], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "open"
    return p


def test_locked_file_says_at_once_that_it_waits_then_gives_up(tmp_path, monkeypatch, caplog):
    import elsd_core.io.h5 as h5

    path = tmp_path / "r.h5"
    ResultsFile(path)
    monkeypatch.setattr(h5, "LOCK_WAIT_SECONDS", 0.5)
    holder = _hold_open(path, 30)
    try:
        with caplog.at_level("WARNING", logger="elsd_core.io.h5"):
            with pytest.raises(ResultsFileError, match=r"open in another program and was not released within 0.5 s"):
                ResultsFile(path)
        waits = [r.getMessage() for r in caplog.records if "waiting up to 0.5 s" in r.getMessage()]
        assert len(waits) == 1 and "open in another program" in waits[0]  # said once, with the reason
    finally:
        holder.kill()
        holder.wait()


def test_locked_file_is_written_once_the_other_program_lets_go(tmp_path, monkeypatch, caplog):
    import elsd_core.io.h5 as h5

    path = tmp_path / "r.h5"
    ResultsFile(path)
    monkeypatch.setattr(h5, "LOCK_WAIT_SECONDS", 20.0)
    holder = _hold_open(path, 1.0)
    try:
        with caplog.at_level("WARNING", logger="elsd_core.io.h5"):
            rf = ResultsFile(path)
        assert any("waiting" in r.getMessage() for r in caplog.records)
        assert rf.images == set()
    finally:
        holder.kill()
        holder.wait()


def test_output_in_a_folder_that_refuses_new_files_says_cannot_create(tmp_path, monkeypatch):
    import elsd_core.io.h5 as h5

    def refuse(path, mode):
        raise FileNotFoundError(2, "No such file or directory")

    monkeypatch.setattr(h5.h5py, "File", refuse)  # what /proc answers
    with pytest.raises(ResultsFileError, match=r"cannot create .*does not accept new files"):
        h5._open_once(tmp_path / "x.h5", "a")
    with pytest.raises(ResultsFileError, match="does not exist"):
        h5._open_once(tmp_path / "x.h5", "r")


def test_colliding_pairs():
    pairs = [
        ("a/x.png", "b.png"),
        ("a-x.png", "b.png"),
        ("a/x.png", "b.png"),
        ("b.png", "a/x.png"),
        ("c.png", "d/e.png"),
        ("c.png", "d-e.png"),
    ]
    assert colliding_pairs(pairs) == [
        (("a/x.png", "b.png"), ("a-x.png", "b.png")),
        (("c.png", "d/e.png"), ("c.png", "d-e.png")),
    ]
    assert colliding_pairs([("a.png", "b.png"), ("b.png", "a.png")]) == []


def _two_image_file(path, other: str, lines_a=None):
    """A file as `elsd match a.png OTHER -o PATH` writes it: both images, then the pair
    (whose group "a.png/OTHER" lies inside the image group "a.png")."""
    lines_a = np.arange(8, dtype=np.float32).reshape(2, 2, 2) if lines_a is None else lines_a
    rf = ResultsFile(path, settings={"model": "m"})
    rf.write_images(
        [
            {"key": "a.png", "lines": lines_a, "scores": np.ones(2), "image_size": (8, 8)},
            {"key": other, "lines": np.ones((1, 2, 2)), "scores": np.ones(1), "image_size": (8, 8)},
        ]
    )
    rf.write_pairs([("a.png", other, np.array([0, -1]), np.array([0.9, 0]))])
    return rf


def test_rewriting_an_image_keeps_the_pairs_nested_in_its_group(tmp_path):
    rf = _two_image_file(tmp_path / "m.h5", "b.png")
    rf.write_images([{"key": "a.png", "lines": np.zeros((3, 2, 2)), "scores": np.ones(3), "image_size": (8, 8)}])
    with h5py.File(tmp_path / "m.h5", "r") as f:
        assert list_pairs(f) == ["a.png/b.png"]
        assert read_matches(f, "a.png", "b.png")[0].tolist() == [0, -1]
        assert read_features(f, "a.png")["lines"].shape == (3, 2, 2)
    with h5py.File(tmp_path / "m.h5", "a") as f:
        write_matches(f, "a.png", "b.png", np.array([-1, -1]), np.zeros(2))
        assert read_matches(f, "a.png", "b.png")[0].tolist() == [-1, -1]
        assert image_keys(f) == ["a.png", "b.png"]


def test_a_truncated_file_is_damaged_not_open_in_another_program(tmp_path, monkeypatch):
    """A truncated file's HDF5 message names the superblock ("sblock->base_addr"): not a
    file lock, so there is nothing to wait for."""
    import time

    import elsd_core.io.h5 as h5

    path = tmp_path / "r.h5"
    _two_image_file(path, "b.png")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    monkeypatch.setattr(h5, "LOCK_WAIT_SECONDS", 0.5)
    for mode in ("r", "a"):
        with pytest.raises(h5.DamagedFileError, match=r"is damaged .truncated file") as e:
            h5._open_once(path, mode)
        assert "another program" not in str(e.value)
    t = time.monotonic()
    with pytest.raises(h5.DamagedFileError):
        h5.open_results(path, "a")
    assert time.monotonic() - t < 0.4  # not waited for
    check_output(path)  # recovered when opened for writing: a usable output


def test_a_new_file_knows_the_groups_it_dropped(tmp_path):
    path = tmp_path / "r.h5"
    rec = {"lines": np.zeros((1, 2, 2), np.float32), "scores": [1.0], "image_size": (8, 8)}
    ResultsFile(path).write_images([{"key": k, **rec} for k in ("a.png", "b.png")])
    assert ResultsFile(path).dropped_images == set()  # adding drops nothing
    assert ResultsFile(path, new=True).dropped_images == {"a.png", "b.png"}
    assert ResultsFile(path, new=True).dropped_images == set()
