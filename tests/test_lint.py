"""The linter and the formatter, as configured in pyproject.toml ([tool.ruff]:
pycodestyle, pyflakes, import sorting, bugbear, pyupgrade, ruff's rules, a line length of
120 and a McCabe complexity of 15), over the whole repository."""

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _ruff() -> str | None:
    """The ruff of this interpreter's environment (found even when the venv is not activated), else PATH's."""
    beside = Path(sys.executable).parent / "ruff"
    if beside.is_file():
        return str(beside)
    return shutil.which("ruff")


def test_ruff_finds_nothing():
    ruff = _ruff()
    assert ruff, "ruff is part of the dev extra: pip install -e '.[dev]'"
    out = subprocess.run([ruff, "check", "--no-cache", "."], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]


def test_ruff_format_finds_nothing():
    ruff = _ruff()
    assert ruff, "ruff is part of the dev extra: pip install -e '.[dev]'"
    out = subprocess.run([ruff, "format", "--check", "--no-cache", "."], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
