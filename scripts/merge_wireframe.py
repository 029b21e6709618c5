"""Merge several Wireframe-format folders (e.g. `elsd synth wireframe` runs with different
seeds, rendered in parallel, or pseudo-labelled photos from `elsd pseudo-label`) into one,
hard-linking the images as ``<folder>-<name>``. ``SRC:N`` lists the training entries of
SRC N times (over-sampling a small real set among many synthetic scenes; its valid split
is listed once).

    python scripts/merge_wireframe.py data/cache data/cache-101 data/cache-202
    python scripts/merge_wireframe.py data/mixed data/cache data/photos-pl:10
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path


def parse_source(spec: str) -> tuple[Path, int]:
    """``"path"`` -> (path, 1); ``"path:N"`` -> (path, N)."""
    head, sep, tail = spec.rpartition(":")
    return (Path(head), int(tail)) if sep and tail.isdigit() else (Path(spec), 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out")
    ap.add_argument("sources", nargs="+")
    args = ap.parse_args()
    out = Path(args.out)
    (out / "images").mkdir(parents=True, exist_ok=True)
    splits: dict[str, list] = {"train": [], "valid": []}
    for spec in args.sources:
        src, times = parse_source(spec)
        for split in splits:
            for entry in json.loads((src / f"{split}.json").read_text()):
                name = f"{src.name}-{entry['filename']}"
                dst = out / "images" / name
                if not dst.exists():
                    os.link(src / "images" / entry["filename"], dst)
                splits[split] += [{**entry, "filename": name}] * (times if split == "train" else 1)
    for split, entries in splits.items():
        (out / f"{split}.json").write_text(json.dumps(entries))
    print(f"{out}: " + ", ".join(f"{len(v)} {k}" for k, v in splits.items()))


if __name__ == "__main__":
    main()
