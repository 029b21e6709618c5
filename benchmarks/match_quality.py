"""The match-quality signal of two-image `elsd match` on pairs whose relation is known:
unrelated photos, consecutive video frames and photos against a warped copy.

Each pair is matched as `elsd match A B` does (the bundled model, cross-check, minimum
score 0.6) and scored by :func:`elsd_core.inference.matching.match_quality`: the share of
the matches that fit one homography (RANSAC on the line midpoints). Printed per kind of
pair: the number of pairs, the median number of matches, and the min / median / max of
the share; ``--json`` writes the rows (and every pair) for the docs' tables.

    python benchmarks/match_quality.py --unrelated ../shared/photos/coco \\
        --consecutive ../shared/photos/tum_fr1 --warped ../shared/york-train \\
        --json benchmarks/results/match-quality.json
"""

from __future__ import annotations

import argparse
import glob
import json
import time
from pathlib import Path

import numpy as np


def images(folder: str) -> list[str]:
    """The images under ``folder``, sorted by path."""
    exts = (".jpg", ".jpeg", ".png")
    return sorted(p for p in glob.glob(f"{folder}/**/*", recursive=True) if p.lower().endswith(exts))


def pairs_of(kind: str, folder: str, n: int, seed: int = 0):
    """``n`` pairs (name, rgb0, rgb1) of ``kind``: ``unrelated`` (photo i with photo
    i + len / 2 of the sorted list), ``consecutive`` (frame i with frame i + 1) or
    ``warped`` (a photo with its warp by a random homography, as `elsd eval --task
    matching --dataset homography` makes them)."""
    import cv2

    from elsd_core.data.images import load_image
    from elsd_core.data.synthetic.pairs import sample_homography

    paths = images(folder)
    out = []
    for k in range(min(n, len(paths) - 1)):
        if kind == "unrelated":
            a, b = paths[k], paths[(k + len(paths) // 2) % len(paths)]
            out.append((f"{Path(a).name} {Path(b).name}", load_image(a), load_image(b)))
        elif kind == "consecutive":
            a, b = paths[k], paths[k + 1]
            out.append((f"{Path(a).name} {Path(b).name}", load_image(a), load_image(b)))
        else:
            img = load_image(paths[k])
            h, w = img.shape[:2]
            H = sample_homography((w, h), np.random.default_rng([seed, k]))
            out.append((Path(paths[k]).name, img, cv2.warpPerspective(img, H, (w, h))))
    return out


def measure(det, pairs) -> list[dict]:
    """One record per pair: matches, homography inliers and their share, median score."""
    from elsd_core.inference.matching import match_nn, match_quality

    records = []
    for name, a, b in pairs:
        r0, r1 = det.detect_batch([a, b], descriptors=True)
        m, s = match_nn(r0["descriptors"], r1["descriptors"], cross_check=True, min_score=0.6)
        q = match_quality(r0["lines"], r1["lines"], m, s, (b.shape[1], b.shape[0]))
        records.append(
            {
                "pair": name,
                "matches": q["matches"],
                "inliers": q["homography_inliers"],
                "inlier_ratio": round(float(q["inlier_ratio"]), 3),
                "score_median": round(float(q["score_median"]), 3),
            }
        )
    return records


def summary_row(kind: str, folder: str, records: list[dict]) -> dict:
    share = [100 * r["inlier_ratio"] for r in records]
    return {
        "pairs_of": kind,
        "data": folder,
        "pairs": len(records),
        "matches_median": float(np.median([r["matches"] for r in records])),
        "fit_pct_min": round(min(share), 1),
        "fit_pct_median": round(float(np.median(share)), 1),
        "fit_pct_max": round(max(share), 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--unrelated", action="append", default=[], help="folder of unrelated photos")
    ap.add_argument("--consecutive", action="append", default=[], help="folder of a video's frames")
    ap.add_argument("--warped", action="append", default=[], help="folder of photos to warp")
    ap.add_argument("--pairs", type=int, default=10, help="pairs of each kind and folder")
    ap.add_argument("--model", default="default")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    from elsd_core.inference.detector import Detector

    det = Detector(args.model, device="cpu")
    rows, every = [], {}
    for kind in ("unrelated", "consecutive", "warped"):
        for folder in getattr(args, kind):
            records = measure(det, pairs_of(kind, folder, args.pairs))
            every[f"{kind} {folder}"] = records
            rows.append(summary_row(kind, folder, records))
            print(json.dumps(rows[-1]))
    if args.json:
        out = {
            "date": time.strftime("%Y-%m-%d %H:%M"),
            "model": args.model,
            "matching": {"cross_check": True, "min_score": 0.6},
            "rows": rows,
            "pairs": every,
        }
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
