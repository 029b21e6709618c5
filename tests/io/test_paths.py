"""Output-path checks: they see what os.access does not (root may not write to /proc) and
leave nothing behind."""

from __future__ import annotations

import sys

import pytest

from elsd_core.io.paths import file_reason, folder_reason


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="uses /proc")
def test_a_folder_where_nothing_can_be_created_is_refused():
    assert "not writable" in folder_reason("/proc/elsd-test/ov")
    assert "not writable" in file_reason("/proc/elsd-test.png")


def test_checks_leave_nothing_behind(tmp_path):
    (tmp_path / "f").write_text("x")
    assert folder_reason(tmp_path / "new" / "deeper") is None
    assert folder_reason(tmp_path) is None
    assert file_reason(tmp_path / "f") is None and file_reason(tmp_path / "g.png") is None
    assert "not a folder" in folder_reason(tmp_path / "f" / "sub")
    assert "is a folder" in file_reason(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]
    assert (tmp_path / "f").read_text() == "x"
