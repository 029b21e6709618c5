"""Choose the contrast-adaptive gradient tests (``RefineConfig.gradient_contrast``) on
selection data, then report the choice on held-out data beside the fixed tests, LSD and
FLD, all in one run.

Selection: sAP^10 of a model's decoding with each ``--factor`` on the ``--select-york``
(YorkUrban layout) and ``--select-wireframe`` (Wireframe layout, ``valid.json``) folders;
the factor with the best mean of the per-set ratios to the fixed tests' sAP^10 is chosen
(0, the fixed tests, competes too). Report: sAP^5/10/15 of the fixed tests, the chosen
factor, LSD and FLD on every ``--report-york`` / ``--report-wireframe`` folder, with the
bootstrap spread of sAP^10 over the images (``real_images.accuracy_rows``).

    python benchmarks/contrast_sweep.py --select-york data/york-val \\
        --select-wireframe data/synth-select --report-wireframe data/synth-interiors \\
        --report-wireframe data/teacher-photos-test --json benchmarks/results/contrast.json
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


def adapted_detector(model: str, factor: float):
    """A ``Detector`` of ``model`` whose refinement uses ``gradient_contrast=factor``."""
    from elsd_core.inference.detector import Detector

    det = Detector(model, device="cpu")
    decode = det.config.decode
    refine = dataclasses.replace(decode.refine, gradient_contrast=float(factor))
    det.config = dataclasses.replace(det.config, decode=dataclasses.replace(decode, refine=refine))
    return det


def method(model: str, factor: float):
    det = adapted_detector(model, factor)

    def fn(img):
        out = det.detect(img)
        return out["lines"], out["scores"]

    return (f"elsd:{model} gradient_contrast={factor:g}", fn)


def sets(york: list[str], wireframe: list[str]):
    """(name, samples, dataset kind) of each folder."""
    from elsd_core.data.registry import load_dataset

    return [(r, load_dataset("york", r), "york") for r in york] + [
        (r, load_dataset("wireframe", r, "test"), "wireframe") for r in wireframe
    ]


def select(model: str, factors: list[float], data) -> tuple[float, list[dict]]:
    """The factor with the best mean ratio of sAP^10 to the fixed tests', and every row."""
    from real_images import accuracy_rows

    rows = []
    for name, samples, kind in data:
        for row in accuracy_rows(samples, [method(model, f) for f in factors], kind, bootstrap=0):
            rows.append({"data": name, **row})
    by = {f: [r["sAP10"] for r in rows if r["method"].endswith(f"={f:g}")] for f in factors}
    base = np.asarray(by[0.0])
    gain = {f: float(np.mean(np.asarray(v) / np.maximum(base, 1e-6))) for f, v in by.items()}
    return max(factors, key=lambda f: (gain[f], -f)), rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="default")
    ap.add_argument(
        "--factor",
        action="append",
        type=float,
        default=None,
        help="gradient_contrast values to try (repeatable; 0, the fixed tests, always competes)",
    )
    ap.add_argument("--select-york", action="append", default=[])
    ap.add_argument("--select-wireframe", action="append", default=[])
    ap.add_argument("--report-york", action="append", default=[])
    ap.add_argument("--report-wireframe", action="append", default=[])
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    import torch
    from real_images import accuracy_rows, print_table

    from elsd_core.peers.classical import make_baseline

    torch.set_num_threads(2)
    factors = sorted({0.0, *(args.factor or [0.5, 0.75, 1.0, 1.5, 2.0])})
    chosen, selection = select(args.model, factors, sets(args.select_york, args.select_wireframe))
    print_table(f"selection (chosen: gradient_contrast={chosen:g})", selection)
    methods = [method(args.model, 0.0), method(args.model, chosen), *[(b, make_baseline(b)) for b in ("lsd", "fld")]]
    report = [
        {"data": name, **row}
        for name, samples, kind in sets(args.report_york, args.report_wireframe)
        for row in accuracy_rows(samples, methods, kind)
    ]
    print_table("held-out report", report)
    if args.json:
        out = {
            "date": time.strftime("%Y-%m-%d %H:%M"),
            "model": args.model,
            "factors": factors,
            "chosen": chosen,
            "selection": selection,
            "report": report,
        }
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
