"""Make the selection / held-out splits of the shared real photos under ``data/``
(symbolic links; ``data/`` is not in git).

    data/york-fit      the 41 YorkUrban training-half photos that models train on
    data/york-val      the other 10 (the ``data.holdout`` of the york presets): selection only
    data/photos-train  the COCO photos of shared/photos that models may train or be labelled on
    data/photos-test   the 17 TUM frames and the other 11 COCO photos (every 6th of the sorted
                       names, plus 000000000072 and 000000000089): never trained on

Run from the repository root: ``python scripts/make_splits.py [--shared ../shared]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import yaml

COCO_TEST_EXTRA = ("000000000072.jpg", "000000000089.jpg")


def york_holdout(root: Path) -> list[str]:
    """The held-out YorkUrban names of the ``york-tiny`` training preset."""
    preset = yaml.safe_load((root / "elsd_core/presets/york-tiny.yaml").read_text())
    return list(preset["data"]["holdout"])


def link(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if not dst.exists():
        dst.symlink_to(src.resolve())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", type=Path, default=Path("../shared"))
    ap.add_argument("--out", type=Path, default=Path("data"))
    args = ap.parse_args()
    held = set(york_holdout(Path(".")))
    york = sorted(p for p in (args.shared / "york-train").iterdir() if p.is_dir())
    for d in york:
        link(d, args.out / ("york-val" if d.name in held else "york-fit") / d.name)
    coco = sorted(p.name for p in (args.shared / "photos/coco").iterdir())
    test = set(coco[::6]) | set(COCO_TEST_EXTRA)
    for name in coco:
        link(args.shared / "photos/coco" / name, args.out / ("photos-test" if name in test else "photos-train") / name)
    for p in sorted((args.shared / "photos/tum_fr1").iterdir()):
        link(p, args.out / "photos-test" / p.name)
    for split in ("york-fit", "york-val", "photos-train", "photos-test"):
        print(split, len(list((args.out / split).iterdir())))


if __name__ == "__main__":
    main()
