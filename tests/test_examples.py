"""examples/*.py run, and write only where told (default examples/out/, git-ignored), never
into the folder they are run from."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(args, cwd):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run([sys.executable, *map(str, args)], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return r.stdout


def test_examples_write_into_their_output_folder_only(tmp_path):
    cwd, out = tmp_path / "cwd", tmp_path / "out"
    cwd.mkdir()
    _run([ROOT / "examples" / "detect_folder.py", ROOT / "examples", "random:tiny", out], cwd)
    assert (out / "example_lines.h5").is_file() and any((out / "example_overlays").iterdir())
    _run([ROOT / "examples" / "match_pair.py", "--model", "random:tiny", "--out", out / "m.png"], cwd)
    assert (out / "m.png").is_file()
    assert list(cwd.iterdir()) == []  # nothing left where they were run


def test_default_output_folder_is_git_ignored():
    for script in ("detect_folder.py", "match_pair.py"):
        assert (
            'Path(__file__).parent / "out"' in (ROOT / "examples" / script).read_text()
            or 'here / "out"' in (ROOT / "examples" / script).read_text()
        )
    assert "/examples/out/" in (ROOT / ".gitignore").read_text().splitlines()
