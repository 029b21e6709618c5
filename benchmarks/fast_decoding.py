"""How the ``fast`` model's decoding was chosen, on selection data only: its time per
photo against LSD's (median over photos and rounds of the ratio, interleaved photo by
photo), sAP^10 on labelled YorkUrban photos (``--york``) and synthetic interiors
(``--wireframe``), and repeatability on photos (``--photos``), for thresholds, refinement
passes and input sizes of the tiny network.

    python benchmarks/fast_decoding.py --york data/york-val --wireframe data/synth-select \\
        --photos data/photos-train --timing ../shared/york-train \\
        --json benchmarks/results/fast-selection.json

Run it on a quiet machine: the ratios are times. ``--model`` (default ``fast``) is the
packaged model whose weights and refinement settings every variant starts from.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

# name -> (input size, threshold, RefineConfig changes)
VARIANTS = {
    "threshold 0.14 (0.2.0)": (448, 0.14, {}),
    "threshold 0.14, 3 passes": (448, 0.14, {"passes": 3}),
    "threshold 0.14, 2 passes": (448, 0.14, {"passes": 2}),
    "threshold 0.14, input 416": (416, 0.14, {}),
    "threshold 0.14, input 416, 3 passes": (416, 0.14, {"passes": 3}),
    "threshold 0.14, input 384": (384, 0.14, {}),
    "threshold 0.16": (448, 0.16, {}),
    "threshold 0.16, 3 passes": (448, 0.16, {"passes": 3}),
    "threshold 0.18": (448, 0.18, {}),
}


def variant_detector(model: str, size: int, threshold: float, refine: dict):
    """``model`` at input ``size`` and ``threshold`` with the refinement changes."""
    from elsd_core.inference.detector import Detector

    det = Detector(model, device="cpu", input_size=size, threshold=threshold)
    decode = det.config.decode
    det.config = dataclasses.replace(
        det.config, decode=dataclasses.replace(decode, refine=dataclasses.replace(decode.refine, **refine))
    )
    return det


def time_ratios(detectors: dict, images: list, rounds: int) -> dict[str, float]:
    """name -> median over images and rounds of (detector's time / LSD's) on each image."""
    from elsd_core.peers.classical import make_baseline

    lsd = make_baseline("lsd")
    for det in detectors.values():
        for img in images[:3]:  # warm-up: traces, compiled loops
            det.detect(img)
    ratios = {name: [] for name in detectors}
    for _ in range(rounds):
        for img in images:
            t = time.perf_counter()
            lsd(img)
            t_lsd = time.perf_counter() - t
            for name, det in detectors.items():
                t = time.perf_counter()
                det.detect(img)
                ratios[name].append((time.perf_counter() - t) / t_lsd)
    return {name: round(float(np.median(r)), 3) for name, r in ratios.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="fast")
    ap.add_argument("--york", required=True)
    ap.add_argument("--wireframe", required=True, help="Wireframe-form folder (its test labels)")
    ap.add_argument("--photos", required=True)
    ap.add_argument("--photo-limit", type=int, default=30)
    ap.add_argument("--timing", required=True, help="YorkUrban-layout folder of photos to time on")
    ap.add_argument("--timing-images", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    from _selection import detector_fn, load_selection_sets, selection_scores

    from elsd_core.data.registry import load_dataset

    sets = load_selection_sets(args.york, args.wireframe, args.photos, args.photo_limit)
    timing = [s.load_image() for s in load_dataset("york", args.timing)[: args.timing_images]]
    detectors = {name: variant_detector(args.model, *v) for name, v in VARIANTS.items()}
    ratios = time_ratios(detectors, timing, args.rounds)
    report = {"date": time.strftime("%Y-%m-%d %H:%M"), "sets": vars(args), "rows": []}
    for name, det in detectors.items():
        scores = selection_scores(name, detector_fn(det), sets)
        row = {"decoding": name, "x_lsd": ratios[name], **scores}
        del row["loc5"]
        print(json.dumps(row), flush=True)
        report["rows"].append(row)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
