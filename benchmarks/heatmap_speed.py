"""AP^H / F^H: the time of the one-solve-per-image matching (``elsd_core.evaluation.metrics.heatmap``)
beside the old one max flow per threshold (kept below as ``old_*``) and beside the time of
detecting the same images, on labelled photos:

    python benchmarks/heatmap_speed.py ../shared/york-train --method lsd [--limit N]

Images are decoded before the detection clock starts; the detection time covers only the
method calls. Both AP^H computations start from the same capped predictions and the same
threshold list, so their counts, hence AP^H / F^H, must be identical.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from elsd_core.evaluation.metrics.heatmap import HeatmapAccumulator, matched_count, pixel_graph, rasterize


# --- the implementation before issue 17 item 7: one max flow per threshold
# (heatmap.matched_count, which still ships, on each score prefix) ----------------------
def old_image_counts(pred_lines, scores, gt_lines, image_size, thresholds, tolerance):
    w, h = image_size
    tol = tolerance * float(np.hypot(w, h))
    pred_px, act = rasterize(pred_lines, image_size, scores)
    gt_px, _ = rasterize(gt_lines, image_size)
    graph = pixel_graph(pred_px, gt_px, tol)
    thresholds = np.asarray(thresholds, np.float64)
    n_pred = np.searchsorted(-act, -thresholds, side="right")
    tp = np.zeros(len(thresholds), np.int64)
    cache: dict[int, int] = {}
    for i, k in enumerate(n_pred):
        k = int(k)
        if k not in cache:
            cache[k] = matched_count(graph[:k]) if k else 0
        tp[i] = cache[k]
    return tp, n_pred.astype(np.int64), len(gt_px)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("root", help="YorkUrban folder (elsd_core.data.registry.load_dataset('york'))")
    ap.add_argument("--method", default="lsd", choices=["lsd", "fld"])
    ap.add_argument("--limit", type=int, default=None, help="first N images only")
    ap.add_argument("--skip-old", action="store_true", help="do not run the old matching")
    args = ap.parse_args()

    from elsd_core.data.registry import load_dataset
    from elsd_core.peers.classical import make_baseline

    samples = load_dataset("york", args.root)[: args.limit]
    images = [s.load_image() for s in samples]
    fn = make_baseline(args.method)
    fn(images[0])  # warm-up
    acc = HeatmapAccumulator()
    t_det = 0.0
    for s, img in zip(samples, images):
        t = time.perf_counter()
        lines, scores = fn(img)
        t_det += time.perf_counter() - t
        acc.add(lines, scores, s.lines, s.image_size)

    t = time.perf_counter()
    new = acc.compute()
    t_new = time.perf_counter() - t
    rows = [("detection", t_det, None, None)]
    if not args.skip_old:
        t = time.perf_counter()
        old = acc.compute(counts=old_image_counts)
        t_old = time.perf_counter() - t
        rows.append(("AP^H old (max flow per threshold)", t_old, old["APH"], old["FH"]))
    rows.append(("AP^H new (one assignment per image)", t_new, new["APH"], new["FH"]))

    print(f"{args.method} on {len(samples)} images of {args.root}, {len(acc.threshold_list())} thresholds")
    print(f"| {'step':<36} | {'seconds':>8} | {'x detection':>11} | {'APH':>7} | {'FH':>7} |")
    print(f"|{'-' * 38}|{'-' * 10}|{'-' * 13}|{'-' * 9}|{'-' * 9}|")
    for name, sec, aph, fh in rows:
        a = "" if aph is None else f"{aph:7.3f}"
        f = "" if fh is None else f"{fh:7.3f}"
        print(f"| {name:<36} | {sec:8.2f} | {sec / t_det:11.1f} | {a:>7} | {f:>7} |")
    if not args.skip_old:
        same = all(np.array_equal(a, b) for a, b in zip(old["curve"], new["curve"]))
        print(
            f"old - new: APH {old['APH'] - new['APH']:+.2e}, FH {old['FH'] - new['FH']:+.2e}"
            f" (PR curves {'identical' if same else 'DIFFERENT'})"
        )


if __name__ == "__main__":
    main()
