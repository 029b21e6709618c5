"""Write (or check) the result tables of the docs from the committed benchmark files.

A table in a Markdown file sits between two comments that name its source:

    <!-- results benchmarks/results/real-images.json detection -->
    | method | sAP5 | ... |
    <!-- /results -->

The first names a JSON file (relative to the repository root) written by a benchmark
script and a section of it (a list of row dicts: ``detection``, ``repeatability``,
``matching``, ...); an optional third word lists the columns (``method,sAP10,x_lsd``),
and an optional fourth the rows to keep, by their first column's values
(``elsd:default,lsd``; a ``~`` in a value stands for a space, ``elsd:default~--no-refine``;
default: every row, in file order).
``--check`` exits 1 when a table differs from what its file gives, so a figure in a
table is always the one in the file (``tests/test_docs.py`` runs it); without it the
tables are rewritten in place.

    python scripts/results_tables.py [--check] [FILE.md ...]   (default: README.md, docs/*.md)
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"(<!-- results (\S+) (\S+)(?: (\S+))?(?: (\S+))? -->\n)(.*?)(<!-- /results -->)", re.S)
COLUMNS = {
    "detection": ("method", "sAP5", "sAP10", "sAP15", "sF10", "lines_per_image", "median_ms", "x_lsd"),
    "repeatability": ("method", "rep5", "rep10", "loc5", "lines_per_image"),
    "matching": ("data", "method", "precision", "recall", "f_score", "pairs"),
}
"""Default columns of each section."""


def _cell(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value).replace("|", "\\|")


def render(source: str, section: str, columns: str | None = None, keep: str | None = None) -> str:
    """The Markdown table of ``section`` of the JSON file ``source`` (rows in file order;
    with ``keep``, only the rows whose first column is one of its comma-separated values)."""
    data = json.loads((ROOT / source).read_text())
    rows = data[section]
    cols = tuple(columns.split(",")) if columns else COLUMNS.get(section) or tuple(rows[0])
    if keep:
        wanted = [w.replace("~", " ") for w in keep.split(",")]
        rows = [r for r in rows if str(r.get(cols[0])) in wanted]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(_cell(r.get(c)) for c in cols) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def update(text: str) -> str:
    """``text`` with every results block re-rendered."""
    return BLOCK.sub(lambda m: m.group(1) + render(m.group(2), m.group(3), m.group(4), m.group(5)) + m.group(7), text)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", type=Path)
    ap.add_argument("--check", action="store_true", help="exit 1 if a table is not current")
    args = ap.parse_args()
    files = args.files or [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    stale = []
    for path in files:
        text = path.read_text()
        new = update(text)
        if new != text:
            stale.append(path)
            if not args.check:
                path.write_text(new)
    for path in stale:
        print(f"{'stale' if args.check else 'updated'}: {path}", file=sys.stderr)
    return 1 if stale and args.check else 0


if __name__ == "__main__":
    sys.exit(main())
