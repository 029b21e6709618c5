"""Label-free repeatability of line detectors on real photos under random homographies
(elsd_core.evaluation.metrics.repeatability): the measure of whether pseudo-label training
(`elsd pseudo-label`) helps on real images, which have no ground truth here.

    python benchmarks/repeatability.py PHOTOS... [--model default --model runs/x/best.pt]
        [--no-refine-too] [--baselines lsd,fld] [--pairs-per-image 5] [--max-side 512] [--seed 0]

Every image (reduced to --max-side) is paired with --pairs-per-image random warps of itself
(the same warps for every method); each method detects lines in both. Reported per method,
pooled over all pairs: Rep-5 and Rep-10 (share of lines found again within 5 / 10 px, both
directions), Loc-5 (mean distance of the lines repeated within 5 px) and lines per image.
Repeatability rewards few, stable lines, so read it together with the line count.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

TOLERANCES = (5.0, 10.0)


def load_photos(inputs: list[str], max_side: int) -> list[tuple[str, np.ndarray]]:
    """(name, (H, W, 3) uint8 RGB) of every readable image under ``inputs``."""
    from elsd_core.data.images import list_images, load_image
    from elsd_core.data.pseudo_labels import reduce_image

    out = []
    for item in list_images(inputs, recursive=True):
        try:
            out.append((item.key, reduce_image(load_image(item.path), max_side)))
        except Exception as e:
            print(f"skipped {item.key}: {e}")
    return out


def make_pairs(photos, n: int, seed: int) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """(photo index, warped image, H) for ``n`` warps of every photo."""
    from elsd_core.data.synthetic.pairs import sample_homography

    rng = np.random.default_rng(seed)
    pairs = []
    for i, (_, img) in enumerate(photos):
        h, w = img.shape[:2]
        for _ in range(n):
            H = sample_homography((w, h), rng)
            pairs.append((i, cv2.warpPerspective(img, H, (w, h), flags=cv2.INTER_LINEAR), H))
    return pairs


def score_method(detect, photos, pairs) -> dict:
    """Pooled repeatability of one detector (image -> (lines, scores)) over ``pairs``."""
    from elsd_core.evaluation.metrics.repeatability import nearest_distances

    base = [detect(img)[0] for _, img in photos]
    dists, n_lines = [], [len(b) for b in base]
    for i, warped, H in pairs:
        lines1 = detect(warped)[0]
        n_lines.append(len(lines1))
        h, w = warped.shape[:2]
        dists.append(nearest_distances(base[i], lines1, H, (w, h)))
        dists.append(nearest_distances(lines1, base[i], np.linalg.inv(H), (w, h)))
    d = np.concatenate(dists) if dists else np.zeros(0)
    out = {"lines_per_image": float(np.mean(n_lines)), "counted": int(len(d))}
    for t in TOLERANCES:
        out[f"rep{t:g}"] = 100.0 * float((d < t).mean()) if len(d) else 0.0
    hit = d < TOLERANCES[0]
    out[f"loc{TOLERANCES[0]:g}"] = float(d[hit].mean()) if hit.any() else float("nan")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("photos", nargs="+", help="image files or folders (searched recursively)")
    ap.add_argument(
        "--model", action="append", default=None, help="ELSD model name or checkpoint (repeatable; default: default)"
    )
    ap.add_argument(
        "--no-refine-too", action="store_true", help="also score each model with its gradient refinement turned off"
    )
    ap.add_argument("--baselines", default="lsd,fld", help="comma-separated; '' for none")
    ap.add_argument("--pairs-per-image", type=int, default=5)
    ap.add_argument("--max-side", type=int, default=512)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args()

    from elsd_core.inference.detector import Detector
    from elsd_core.peers.classical import make_baseline

    photos = load_photos(args.photos, args.max_side)
    pairs = make_pairs(photos, args.pairs_per_image, args.seed)
    print(f"{len(photos)} photos, {len(pairs)} homography pairs, max side {args.max_side}")
    methods = {}
    for m in args.model or ["default"]:
        for refine in (None, False) if args.no_refine_too else (None,):
            det = Detector(m, device="cpu", refine=refine)
            name = f"elsd:{m}" + (" --no-refine" if refine is False else "")
            methods[name] = lambda img, det=det: (det.detect(img)["lines"], None)
    for b in filter(None, args.baselines.split(",")):
        methods[b] = make_baseline(b)
    rows = {name: score_method(fn, photos, pairs) for name, fn in methods.items()}
    width = max(len(n) for n in rows)
    print(f"{'method':{width}s} {'Rep-5':>6s} {'Rep-10':>6s} {'Loc-5':>6s} {'lines/img':>9s}")
    for name, r in rows.items():
        print(f"{name:{width}s} {r['rep5']:6.1f} {r['rep10']:6.1f} {r['loc5']:6.2f} {r['lines_per_image']:9.1f}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
