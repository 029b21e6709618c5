"""A results file damaged by a kill during a write is recovered by the next ResultsFile."""

import h5py
import numpy as np
import pytest

from elsd_core.io.h5 import ResultsFile, image_keys, read_features
from elsd_core.io.salvage import salvage


def _write(path, n):
    rf = ResultsFile(path, settings={"model": "m"})
    for i in range(n):
        rf.write_images(
            [
                {
                    "key": f"img_{i:02d}.png",
                    "lines": np.full((3, 2, 2), i, np.float32),
                    "scores": np.ones(3),
                    "image_size": (8, 8),
                }
            ]
        )


def _damage(path, key):
    """Overwrite the object header of ``key``'s group with zeros (what a half-finished
    metadata write leaves), keeping the rest of the file."""
    with h5py.File(path, "r") as f:
        addr = h5py.h5o.get_info(f[key].id).addr
    with open(path, "r+b") as fh:
        fh.seek(addr)
        fh.write(b"\0" * 64)


def test_a_damaged_file_is_recovered_on_open_and_the_damaged_copy_kept(tmp_path, caplog):
    path = tmp_path / "out.h5"
    _write(path, 6)
    _damage(path, "img_03.png")
    with pytest.raises((RuntimeError, KeyError, OSError, ValueError)):
        with h5py.File(path, "r") as f:  # what a reader (and the old code) hit
            [read_features(f, k) for k in image_keys(f)]
    with caplog.at_level("WARNING"):
        rf = ResultsFile(path)
    assert rf.images == {f"img_{i:02d}.png" for i in range(6)} - {"img_03.png"}
    assert rf.attrs["settings"] == {"model": "m"}
    assert any("was damaged" in r.getMessage() and "kept 5 of its" in r.getMessage() for r in caplog.records)
    assert (tmp_path / "out.h5.damaged").is_file()
    with h5py.File(path, "r") as f:  # the new file reads whole
        assert read_features(f, "img_05.png")["lines"][0, 0, 0] == 5


def test_salvage_keeps_every_complete_group_of_a_healthy_file(tmp_path):
    path = tmp_path / "out.h5"
    _write(path, 4)
    kept, found, backup = salvage(path)
    assert (kept, found) == (4, 4) and backup.name == "out.h5.damaged"
    assert ResultsFile(path).images == {f"img_{i:02d}.png" for i in range(4)}


def test_a_truncated_file_is_kept_as_damaged_and_a_new_one_started(tmp_path, caplog, monkeypatch):
    """HDF5 refuses a file cut short as a whole ("truncated file: ..."): no group can be
    read, so the next ResultsFile keeps it as .damaged and starts a new file (not a wait
    for a lock that nobody holds)."""
    import elsd_core.io.h5 as h5

    monkeypatch.setattr(h5, "LOCK_WAIT_SECONDS", 0.5)
    path = tmp_path / "out.h5"
    _write(path, 6)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])
    with caplog.at_level("WARNING"):
        rf = ResultsFile(path, settings={"model": "m"})
    assert rf.images == set()
    assert (tmp_path / "out.h5.damaged").read_bytes() == data[: len(data) * 2 // 3]  # kept as it was
    msgs = [r.getMessage() for r in caplog.records]
    assert any("was damaged (truncated file" in m and "out.h5.damaged" in m for m in msgs), msgs
    assert not any("another program" in m for m in msgs)
    rf.write_images([{"key": "x.png", "lines": np.ones((1, 2, 2)), "scores": [1.0], "image_size": (8, 8)}])
    with h5py.File(path, "r") as f:
        assert image_keys(f) == ["x.png"]


def test_salvage_of_a_file_that_cannot_be_opened_for_a_system_error_moves_nothing(tmp_path, monkeypatch):
    from elsd_core.io.h5 import ResultsFileError

    path = tmp_path / "out.h5"
    _write(path, 2)

    def locked(*args, **kwargs):
        raise BlockingIOError(11, "Unable to synchronously open file (unable to lock file, errno = 11)")

    monkeypatch.setattr(h5py, "File", locked)
    with pytest.raises(ResultsFileError, match="cannot open"):
        salvage(path)
    assert path.is_file() and not (tmp_path / "out.h5.damaged").exists()
