"""scripts/merge_wireframe.py: sources merged under prefixed names, SRC:N repeats training
entries only, and the result loads as one Wireframe dataset."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "merge_wireframe.py"


def _source(root: Path, n_train: int, n_valid: int) -> Path:
    (root / "images").mkdir(parents=True)
    splits = {"train": [], "valid": []}
    for i in range(n_train + n_valid):
        cv2.imwrite(str(root / "images" / f"{i}.png"), np.zeros((8, 8, 3), np.uint8))
        splits["train" if i < n_train else "valid"].append({"filename": f"{i}.png", "lines": [[0, 0, 7, float(i)]]})
    for k, v in splits.items():
        (root / f"{k}.json").write_text(json.dumps(v))
    return root


def test_merge_with_repeats(tmp_path):
    from elsd_core.data.wireframe import load_wireframe

    a, b = _source(tmp_path / "synth", 3, 1), _source(tmp_path / "photos", 2, 1)
    r = subprocess.run(
        [sys.executable, str(SCRIPT), str(tmp_path / "out"), str(a), f"{b}:4"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    train = load_wireframe(tmp_path / "out", "train")
    assert len(train) == 3 + 2 * 4
    assert sum(s.key.startswith("images/photos-") for s in train) == 8
    assert len(load_wireframe(tmp_path / "out", "valid")) == 2
    photo1 = [s for s in train if s.key == "images/photos-1.png"]
    assert len(photo1) == 4 and photo1[0].lines[0, 1, 1] == 1.0
