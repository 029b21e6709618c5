"""ELSD models on real photographs beside OpenCV LSD and FLD (and LSD + LBD for matching),
all measured in one run on this machine, batch 1, images decoded beforehand:

1. detection on labelled YorkUrban photos the models never trained on (``--york``):
   sAP^5/10/15 and sF^10 by the L-CNN protocol, lines per image, and the median ms per
   image of the method call (ELSD: network + decoding + refinement; timed on ``--timing``
   photos, default the same), each ELSD model with its own decoding and with
   ``--no-refine``;
2. repeatability on unlabelled photos under random homographies (``--photos``; the
   protocol of ``benchmarks/repeatability.py``): Rep-5 / Rep-10, Loc-5, lines per image;
3. line matching on homography pairs of real images (``--matching``, repeatable): F of
   ELSD lines + ELSD descriptors against LSD lines + LBD (``elsd eval --task matching``).

``--mlsd WEIGHTS`` (repeatable) adds M-LSD with public weights (a .pth or .tflite file;
:mod:`elsd_core.peers.mlsd`, its authors' sAP decoding) to detection and repeatability.

    python benchmarks/real_images.py --york data/york-val --photos ../shared/photos \\
        --matching data/york-val --matching ../shared/photos/tum_fr1 \\
        [--model default --model runs/x/best.pt] [--input-size 384 --input-size 448]
        [--threshold 0.1 --threshold 0.15] [--mlsd ../shared/teachers/mlsd/M-LSD_512_tiny_fp32.tflite]
        [--json results.json]

torch runs on ``--threads`` threads (default 2); OpenCV on its default (all cores).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def peer_methods(mlsd: list[str]) -> list[tuple[str, object]]:
    """(name, fn(rgb) -> (lines, scores)) of M-LSD with each weights file, then LSD and FLD."""
    from elsd_core.peers.classical import make_baseline
    from elsd_core.peers.mlsd import MLSD

    peers = [(f"mlsd:{Path(w).name}", MLSD(w).detect) for w in mlsd]
    return peers + [(b, make_baseline(b)) for b in ("lsd", "fld")]


def detection_methods(models: list[str], sizes, thresholds, mlsd: list[str] = ()) -> list[tuple[str, object]]:
    """(name, fn(rgb) -> (lines, scores)): each model at each input size and threshold
    (None: the model's own), with its refinement setting and with ``--no-refine`` (for
    models that refine); then the peers (:func:`peer_methods`)."""
    import itertools

    from elsd_core.inference.detector import Detector

    methods = []
    for m, size, thr in itertools.product(models, sizes, thresholds):
        for refine in (None, False):
            det = Detector(m, device="cpu", refine=refine, input_size=size, threshold=thr)
            if refine is False and not Detector(m, device="cpu").config.decode.refine.enabled:
                continue  # a model that does not refine: --no-refine is the model itself
            name = (
                f"elsd:{m}"
                + (f" --input-size {size}" if size else "")
                + (f" --threshold {thr:g}" if thr is not None else "")
                + (" --no-refine" if refine is False else "")
            )
            methods.append((name, lambda img, det=det: _lines_scores(det.detect(img))))
    return methods + peer_methods(mlsd)


def timing(methods, timing_images, repeats: int = 3) -> dict[str, list[list[float]]]:
    """ms of each method's call on each of ``timing_images``, ``repeats`` times, the
    methods interleaved image by image (so that a slow spell of the machine hits them all
    alike), after one untimed warm-up call each: ``{name: [[ms per round] per image]}``."""
    times = {name: [[] for _ in timing_images] for name, _ in methods}
    for _, fn in methods:
        fn(timing_images[0])  # warm-up: tracing, allocations
    for _ in range(repeats):
        for i, img in enumerate(timing_images):
            for name, fn in methods:
                t0 = time.perf_counter()
                fn(img)
                times[name][i].append(1000.0 * (time.perf_counter() - t0))
    return times


def accuracy_rows(samples, methods, dataset: str = "york", bootstrap: int = 200) -> list[dict]:
    """sAP^5/10/15, sF^10 and lines per image of every method on labelled ``samples``,
    and the spread of sAP^10 over the images: its 5th and 95th percentiles over
    ``bootstrap`` resamples of the images with replacement (the same resamples for every
    method; ``sAP10_p5``, ``sAP10_p95``)."""
    from elsd_core.evaluation.detection import Method, evaluate
    from elsd_core.evaluation.metrics.sap import SAPAccumulator

    draws = np.random.default_rng(0).integers(0, len(samples), (bootstrap, len(samples)))
    rows = []
    for name, fn in methods:
        calls = []

        def recorded(img, fn=fn, calls=calls):
            lines, scores = fn(img)
            calls.append((lines, scores, (img.shape[1], img.shape[0])))
            return lines, scores

        r = evaluate(samples, Method(name, name, recorded), dataset, progress=False, heatmap=False)
        row = {
            "method": name,
            **{k: round(r.metrics[k], 2) for k in ("sAP5", "sAP10", "sAP15", "sF10")},
            # calls[0]: evaluate()'s untimed warm-up call on the first image
            "lines_per_image": round(float(np.mean([len(c[0]) for c in calls[1:]])), 1),
            "images": r.n_images,
        }
        if bootstrap and r.n_skipped == 0 and len(calls) == len(samples) + 1:
            spread = []
            for draw in draws:
                acc = SAPAccumulator()
                for i in draw:
                    lines, scores, size = calls[1 + i]
                    acc.add(lines, scores, np.asarray(samples[i].lines, np.float32), size)
                spread.append(acc.compute()["sAP10"])
            row.update(
                sAP10_p5=round(float(np.percentile(spread, 5)), 2), sAP10_p95=round(float(np.percentile(spread, 95)), 2)
            )
        rows.append(row)
    return rows


def detection_rows(samples, methods, timing_images, repeats: int = 3) -> list[dict]:
    """:func:`accuracy_rows` with the median ms per image over ``timing_images`` x
    ``repeats`` calls (:func:`timing`); ``best_ms``, the median over the images of each
    image's fastest call (what the method costs when the machine is not taken away from
    it: on a shared virtual machine the median moves with the time stolen by its
    neighbours); and ``x_lsd``, the median over the images and rounds of the call's time
    over LSD's call on the same image in the same round (the closest pairs in time this
    script has; when LSD is among the methods)."""
    rows = accuracy_rows(samples, methods)
    if repeats == 0:
        return rows
    times = timing(methods, timing_images, repeats)
    for row in rows:
        t = times[row["method"]]
        row.update(median_ms=round(float(np.median(t)), 1), best_ms=round(float(np.median(np.min(t, 1))), 1))
        if "lsd" in times:
            row["x_lsd"] = round(float(np.median(np.divide(t, times["lsd"]))), 3)
    return rows


def _lines_scores(out: dict) -> tuple[np.ndarray, np.ndarray]:
    return out["lines"], out["scores"]


def repeatability_rows(
    photos: list[str], models: list[str], pairs_per_image: int, max_side: int, limit: int | None, mlsd: list[str] = ()
) -> list[dict]:
    """Rep-5 / Rep-10 / Loc-5 / lines per image of every method on the same warps."""
    from repeatability import load_photos, make_pairs, score_method

    from elsd_core.inference.detector import Detector

    images = load_photos(photos, max_side)[:limit]
    pairs = make_pairs(images, pairs_per_image, seed=0)
    methods = [
        (f"elsd:{m}", lambda img, det=Detector(m, device="cpu"): (det.detect(img)["lines"], None)) for m in models
    ]
    methods += peer_methods(mlsd)
    rows = []
    for name, fn in methods:
        r = score_method(fn, images, pairs)
        rows.append(
            {
                "method": name,
                "rep5": round(r["rep5"], 1),
                "rep10": round(r["rep10"], 1),
                "loc5": round(r["loc5"], 2),
                "lines_per_image": round(r["lines_per_image"], 1),
                "photos": len(images),
                "pairs": len(pairs),
            }
        )
    return rows


def matching_rows(roots: list[str], models: list[str], limit: int | None) -> list[dict]:
    """Matching precision / recall / F of ELSD (lines + descriptors) and LSD + LBD."""
    from elsd_core.evaluation.matching import evaluate_matching, homography_samples, make_matching_method

    rows = []
    for root in roots:
        methods = [(f"elsd:{m}", make_matching_method("elsd", m)) for m in models]
        methods.append(("lsd+lbd", make_matching_method("lbd-lsd")))
        for name, method in methods:
            _, samples = homography_samples(root, limit)
            r = evaluate_matching(samples, method, name, "homography").summary()
            rows.append(
                {
                    "data": root,
                    "method": name,
                    "precision": r["precision"],
                    "recall": r["recall"],
                    "f_score": r["f_score"],
                    "pairs": r["n_pairs"],
                }
            )
    return rows


def print_table(title: str, rows: list[dict]) -> None:
    if not rows:
        return
    keys = list(rows[0])
    width = {k: max(len(k), *(len(str(r[k])) for r in rows)) for k in keys}
    print(f"\n{title}")
    print("  ".join(f"{k:>{width[k]}s}" for k in keys))
    for r in rows:
        print("  ".join(f"{r[k]!s:>{width[k]}s}" for k in keys))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--york", help="YorkUrban-layout folder of labelled photos")
    ap.add_argument(
        "--photos",
        action="append",
        default=[],
        help="unlabelled photos (files or folders) for repeatability; repeatable",
    )
    ap.add_argument(
        "--matching",
        action="append",
        default=[],
        help="folder of real images for homography matching pairs; repeatable",
    )
    ap.add_argument(
        "--model", action="append", default=None, help="ELSD model name or checkpoint (repeatable; default: default)"
    )
    ap.add_argument(
        "--input-size",
        action="append",
        type=int,
        default=None,
        help="detection: ELSD input sizes to try (repeatable; default: the model's)",
    )
    ap.add_argument(
        "--threshold",
        action="append",
        type=float,
        default=None,
        help="detection: score thresholds to try (repeatable; default: the model's)",
    )
    ap.add_argument(
        "--timing", default=None, help="York-layout folder whose images time the detectors (default: --york)"
    )
    ap.add_argument("--timing-images", type=int, default=20)
    ap.add_argument(
        "--timing-rounds",
        type=int,
        default=3,
        help="calls per timing image and method (more steady the medians on a "
        "noisy machine; 0: accuracy only, no timing)",
    )
    ap.add_argument("--limit", type=int, default=None, help="at most this many images each")
    ap.add_argument("--photo-limit", type=int, default=30)
    ap.add_argument("--pairs-per-image", type=int, default=2)
    ap.add_argument("--max-side", type=int, default=512)
    ap.add_argument("--threads", type=int, default=2, help="torch threads")
    ap.add_argument(
        "--wireframe-form",
        action="append",
        default=[],
        metavar="DIR",
        help="also score detection on this Wireframe-form folder's test labels (its "
        "valid.json, e.g. teacher labels of held-out photos; repeatable)",
    )
    ap.add_argument(
        "--mlsd",
        action="append",
        default=[],
        help="M-LSD weights (.pth or .tflite) to measure beside the others (repeatable)",
    )
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args()

    import cv2
    import torch

    torch.set_num_threads(args.threads)
    models = args.model or ["default"]
    out = {
        "machine": {
            "cpus": os.cpu_count(),
            "torch_threads": torch.get_num_threads(),
            "opencv_threads": cv2.getNumThreads(),
            "torch": torch.__version__,
            "opencv": cv2.__version__,
        },
        "date": time.strftime("%Y-%m-%d %H:%M"),
    }
    print(json.dumps(out))
    if args.york:
        from elsd_core.data.registry import load_dataset

        samples = load_dataset("york", args.york)[: args.limit]
        timing = [s.load_image() for s in load_dataset("york", args.timing or args.york)]
        methods = detection_methods(models, args.input_size or [None], args.threshold or [None], args.mlsd)
        out["detection"] = detection_rows(samples, methods, timing[: args.timing_images], args.timing_rounds)
        print_table(
            f"detection on {args.york}; median ms per image of the method call, "
            f"batch 1, over {min(len(timing), args.timing_images)} images of "
            f"{args.timing or args.york} x {args.timing_rounds}",
            out["detection"],
        )
    if args.wireframe_form:
        from elsd_core.data.registry import load_dataset

        methods = detection_methods(models, args.input_size or [None], args.threshold or [None], args.mlsd)
        out["detection_wireframe_form"] = [
            {"data": root, **row}
            for root in args.wireframe_form
            for row in accuracy_rows(load_dataset("wireframe", root, "test")[: args.limit], methods, "wireframe")
        ]
        print_table("detection on the labels of Wireframe-form folders", out["detection_wireframe_form"])
    if args.photos:
        out["repeatability"] = repeatability_rows(
            args.photos, models, args.pairs_per_image, args.max_side, args.photo_limit, args.mlsd
        )
        print_table(f"repeatability (max side {args.max_side})", out["repeatability"])
    if args.matching:
        out["matching"] = matching_rows(args.matching, models, args.limit)
        print_table("matching on homography pairs", out["matching"])
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
