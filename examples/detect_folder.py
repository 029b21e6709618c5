"""Detect lines in every image of a folder into an HDF5 file, from Python.

    python examples/detect_folder.py [FOLDER] [MODEL] [OUT]   # defaults: examples/, "default", examples/out/

Same as `elsd detect FOLDER -o OUT/example_lines.h5 --overlay-dir OUT/example_overlays/`
(examples/out/ is git-ignored).
"""

import sys
from pathlib import Path

from elsd_core import Detector, detect_folder, read_features

folder = sys.argv[1] if len(sys.argv) > 1 else str(Path(__file__).parent)
model = sys.argv[2] if len(sys.argv) > 2 else "default"  # random:tiny runs without weights
out = Path(sys.argv[3]) if len(sys.argv) > 3 else Path(__file__).parent / "out"
out.mkdir(parents=True, exist_ok=True)
lines_file = out / "example_lines.h5"

summary = detect_folder(
    folder,
    lines_file,
    detector=Detector(model, device="auto"),
    overlay_dir=out / "example_overlays",
    on_error=lambda k, why: print(k, why),
)
print(
    f"{summary.processed} images, {summary.lines} lines, {len(summary.failed)} failed, "
    f"{summary.images_per_second:.1f} images/s"
)
for key, feat in read_features(lines_file).items():
    print(f"{key}: {len(feat['lines'])} lines, image size {feat['image_size']}")
