"""Detect, describe and match the lines of two images, and save a match overlay.

    python examples/match_pair.py [IMAGE0 IMAGE1] [--model MODEL] [--out PNG]

Same as `elsd match IMAGE0 IMAGE1 --overlay PNG` (default examples/out/example_matches.png;
examples/out/ is git-ignored).
"""

import argparse
from pathlib import Path

from elsd_core import Detector, draw_matches, load_image, match, save_png

here = Path(__file__).parent
p = argparse.ArgumentParser()
p.add_argument("images", nargs="*", default=[here / "facade_1.png", here / "facade_2.png"])
p.add_argument("--model", default="default", help="random:tiny runs without weights")
p.add_argument("--out", type=Path, default=here / "out" / "example_matches.png", help="the match overlay to write")
args = p.parse_args()

det = Detector(args.model, device="auto")
img0, img1 = (load_image(path) for path in args.images)
res0, res1 = det.detect_batch([img0, img1], descriptors=True)
matches0, scores0 = match(res0["descriptors"], res1["descriptors"])  # mutual NN, cosine >= 0.6
print(f"{len(res0['lines'])} and {len(res1['lines'])} lines, {(matches0 >= 0).sum()} matches")
save_png(args.out, draw_matches(img0, img1, res0["lines"], res1["lines"], matches0, scores0, max_draw=100))
print(f"wrote {args.out}")
