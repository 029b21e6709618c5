"""Fixtures for the CLI tests: tiny generated images and the fast random model."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
from image_factory import write_scene

FAST = [
    "--model",
    "random:tiny",
    "--input-size",
    "64",
    "--device",
    "cpu",
    "--threshold",
    "0",
    "--max-lines",
    "12",
    "--workers",
    "1",
]


@pytest.fixture
def fast_args():
    return list(FAST)


@pytest.fixture
def lines_args():
    """FAST without the detection options (--threshold, --max-lines): for describe --lines."""
    return [
        a
        for i, a in enumerate(FAST)
        if a not in ("--threshold", "--max-lines") and FAST[i - 1] not in ("--threshold", "--max-lines")
    ]


@pytest.fixture
def runner():
    from typer.testing import CliRunner

    return CliRunner()


@pytest.fixture
def folder(tmp_path):
    """Three good images: a.png, sub/b.jpg, sub/deeper/c.png."""
    d = tmp_path / "imgs"
    write_scene(d / "a.png", 64, 48, seed=0)
    write_scene(d / "sub" / "b.jpg", 80, 60, seed=1)
    write_scene(d / "sub" / "deeper" / "c.png", 50, 70, seed=2)
    return d
