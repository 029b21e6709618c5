"""Sweep of the refinement's decoding settings on real photos, without re-running the
network: each image is decoded once at a low threshold with the refinement off, then every
setting thresholds and refines those same detections.

    python benchmarks/refine_sweep.py --york data/york-val --photos data/photos-test \\
        [--model default] [--input-size 480] [--setting 0.15:1 --setting 0.17:3 ...] [--option support=0.6]

A setting is ``THRESHOLD:PASSES``, or ``THRESHOLD:PASSES:TOP`` to refine at most the TOP
best-scored detections; ``--option KEY=VALUE`` (repeatable) changes another
``RefineConfig`` field for every setting. Reported per setting, as
``benchmarks/real_images.py`` measures them: sAP5/10/15 and lines per image on the labelled
YorkUrban photos (``--york``), Rep-5 / Rep-10 and lines per image on ``--photos`` under
``--pairs-per-image`` random warps each (the protocol of ``benchmarks/repeatability.py``).
The result equals packaging the model with ``--threshold T --refine-option passes=P`` and
running ``benchmarks/real_images.py``, except for the network's own top-k: settings below
``--raw-threshold`` are not measurable, and at most ``max_lines`` raw detections are kept.
With ``score_power=1`` a line's refined score is at most its network score, so thresholds
under ``min_score`` give the same rows (lower ``--option min_score=...`` with them).
No timing: the refinement's cost is measured by ``real_images.py --timing``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def parse_setting(text: str) -> tuple[float, int, int | None]:
    """``"0.17:3"`` -> (0.17, 3, None); ``"0.1:4:600"`` -> (0.1, 4, 600), at most the 600
    best detections (the decoding's ``max_lines``)."""
    threshold, passes, *top = text.split(":")
    return float(threshold), int(passes), int(top[0]) if top else None


def parse_option(text: str) -> tuple[str, object]:
    """``"support=0.6"`` -> ("support", 0.6), typed like the RefineConfig field."""
    from elsd_core.model.config import RefineConfig

    key, value = text.split("=", 1)
    kind = type(getattr(RefineConfig(), key))
    return key, kind(value)


def raw_detections(det, images: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
    """(lines (N, 2, 2), scores (N,)) of the unrefined detector on every image."""
    return [(out["lines"], out["scores"]) for out in (det.detect(img) for img in images)]


def refined(image, lines, scores, threshold: float, cfg, top: int | None = None):
    """The detections at ``threshold`` (the ``top`` best of them, if given; ``scores``
    descend), refined as ``Detector`` does with ``cfg``."""
    from elsd_core.inference.refine import refine_detections

    keep = np.flatnonzero(scores >= threshold)[:top]
    return refine_detections(image, lines[keep], scores[keep], cfg)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--york", required=True, help="labelled YorkUrban folder (sAP)")
    ap.add_argument("--photos", required=True, nargs="+", help="photos for repeatability")
    ap.add_argument("--model", default="default")
    ap.add_argument("--input-size", type=int, default=None, help="network input side (default: the model's)")
    ap.add_argument(
        "--setting", action="append", default=None, help="THRESHOLD:PASSES (repeatable; default: the model's own)"
    )
    ap.add_argument("--option", action="append", default=[], help="RefineConfig KEY=VALUE")
    ap.add_argument("--raw-threshold", type=float, default=0.05)
    ap.add_argument("--pairs-per-image", type=int, default=2)
    ap.add_argument("--max-side", type=int, default=512)
    args = ap.parse_args()

    from repeatability import load_photos, make_pairs, score_method

    from elsd_core.data.registry import load_dataset
    from elsd_core.evaluation.detection import score
    from elsd_core.inference.detector import Detector

    det = Detector(args.model, device="cpu", refine=False, threshold=args.raw_threshold, input_size=args.input_size)
    model_cfg = Detector(args.model, device="cpu").config.decode
    base = dataclasses.replace(model_cfg.refine, enabled=True, **dict(parse_option(o) for o in args.option))
    settings = [parse_setting(s) for s in args.setting or [f"{model_cfg.threshold}:{model_cfg.refine.passes}"]]
    samples = load_dataset("york", args.york)
    york = [(s, s.load_image()) for s in samples]
    york_raw = raw_detections(det, [img for _, img in york])
    photos = load_photos(args.photos, args.max_side)
    pairs = make_pairs(photos, args.pairs_per_image, seed=0)
    rep_images = [img for _, img in photos] + [warped for _, warped, _ in pairs]
    rep_raw = raw_detections(det, rep_images)
    print(
        f"{args.model} at input {det.config.input_size}: {len(york)} YorkUrban photos, {len(photos)} photos x "
        f"{args.pairs_per_image} warps; options {dict(parse_option(o) for o in args.option)}"
    )
    print(
        f"{'threshold':>9s} {'passes':>6s} {'sAP5':>5s} {'sAP10':>5s} {'sAP15':>5s} "
        f"{'lines':>5s} {'Rep-5':>5s} {'Rep-10':>6s} {'lines':>5s}"
    )
    for threshold, passes, top in settings:
        if threshold < args.raw_threshold:
            print(f"{threshold:9g}: below --raw-threshold {args.raw_threshold}; skipped")
            continue
        cfg = dataclasses.replace(base, passes=passes)
        preds = []
        for (s, img), (lines, scores) in zip(york, york_raw):
            out_lines, out_scores = refined(img, lines, scores, threshold, cfg, top)
            preds.append((s, out_lines, out_scores, (img.shape[1], img.shape[0])))
        m, *_ = score(preds, heatmap=False)
        by_id = {
            id(img): refined(img, lines, scores, threshold, cfg, top)
            for img, (lines, scores) in zip(rep_images, rep_raw)
        }
        r = score_method(lambda img: by_id[id(img)], photos, pairs)
        york_lines = np.mean([len(p[1]) for p in preds])
        label = f"{threshold:g}" + (f" top {top}" if top else "")
        print(
            f"{label:>9s} {passes:6d} {m['sAP5']:5.1f} {m['sAP10']:5.1f} {m['sAP15']:5.1f} "
            f"{york_lines:5.0f} {r['rep5']:5.1f} {r['rep10']:6.1f} {r['lines_per_image']:5.0f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
