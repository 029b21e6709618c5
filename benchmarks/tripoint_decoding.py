"""How the default model's input size and decoding were chosen, on selection data only:
sAP^10 on labelled YorkUrban photos (``--york``) and synthetic interiors
(``--wireframe``), repeatability on photos (``--photos``) and line-matching F on
homography pairs (``--matching``), for each input size with and without the refinement.

    python benchmarks/tripoint_decoding.py --york data/york-val \\
        --wireframe data/synth-select --photos data/photos-train \\
        --matching data/york-val --matching ../shared/photos/tum_fr1 \\
        --json benchmarks/results/tripoint-selection.json

The sets must be ones the reported figures are not measured on (the model card reports
the held-out sets).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def variant_models(model: str, sizes: list[int], folder: Path) -> list[tuple[str, Path]]:
    """(name, checkpoint) of ``model`` at each input size, refined (its own decoding) and
    not (``--no-refine``), written to ``folder``."""
    from elsd_core.model.checkpoint import load_model, resolve_model, save_checkpoint

    net, cfg, _ = load_model(resolve_model(model))
    out = []
    for size in sizes:
        for refine in (True, False):
            refined = dataclasses.replace(cfg.decode.refine, enabled=refine and cfg.decode.refine.enabled)
            decode = dataclasses.replace(
                cfg.decode, min_length=cfg.decode.min_length * size / cfg.input_size, refine=refined
            )
            name = f"{model} --input-size {size}" + ("" if refine else " --no-refine")
            path = folder / f"{size}-{int(refine)}.pt"
            save_checkpoint(path, net, dataclasses.replace(cfg, input_size=size, decode=decode), half=True)
            out.append((name, path))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="default")
    ap.add_argument("--size", type=int, action="append", default=None, help="input sizes (default 384 448 512)")
    ap.add_argument("--york", required=True)
    ap.add_argument("--wireframe", required=True, help="Wireframe-form folder (its test labels)")
    ap.add_argument("--photos", required=True)
    ap.add_argument("--photo-limit", type=int, default=30)
    ap.add_argument(
        "--matching", action="append", default=[], help="homography pairs of these folders, at the largest size"
    )
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    from _selection import detector_fn, load_selection_sets, selection_scores
    from real_images import matching_rows

    from elsd_core.inference.detector import Detector

    sets = load_selection_sets(args.york, args.wireframe, args.photos, args.photo_limit)
    report = {"date": time.strftime("%Y-%m-%d %H:%M"), "sets": vars(args), "rows": [], "matching": []}
    with tempfile.TemporaryDirectory() as tmp:
        models = variant_models(args.model, args.size or [384, 448, 512], Path(tmp))
        for name, path in models:
            row = {"method": name, **selection_scores(name, detector_fn(Detector(path, device="cpu")), sets)}
            print(json.dumps(row), flush=True)
            report["rows"].append(row)
        if args.matching:
            largest = f"--input-size {max(args.size or [512])}"
            best = [str(p) for n, p in models if largest in n]
            for row in matching_rows(args.matching, best, None):
                for n, p in models:
                    row["method"] = row["method"].replace(f"elsd:{p}", f"elsd:{n}")
                print(json.dumps(row), flush=True)
                report["matching"].append(row)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
