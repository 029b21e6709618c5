"""Merge several Wireframe-format folders (e.g. `elsd synth wireframe` runs with different
seeds, rendered in parallel) into one, hard-linking the images as ``<folder>-<name>``.

    python scripts/merge_wireframe.py data/cache data/cache-101 data/cache-202
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out")
    ap.add_argument("sources", nargs="+")
    args = ap.parse_args()
    out = Path(args.out)
    (out / "images").mkdir(parents=True, exist_ok=True)
    splits: dict[str, list] = {"train": [], "valid": []}
    for src in map(Path, args.sources):
        for split in splits:
            for entry in json.loads((src / f"{split}.json").read_text()):
                name = f"{src.name}-{entry['filename']}"
                dst = out / "images" / name
                if not dst.exists():
                    os.link(src / "images" / entry["filename"], dst)
                splits[split].append({**entry, "filename": name})
    for split, entries in splits.items():
        (out / f"{split}.json").write_text(json.dumps(entries))
    print(f"{out}: " + ", ".join(f"{len(v)} {k}" for k, v in splits.items()))


if __name__ == "__main__":
    main()
