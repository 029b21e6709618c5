"""How the test-time flip and the line budget of the bundled ``sap`` model were chosen, on
selection data only: sAP^10 on labelled YorkUrban photos (``--york``) and synthetic
interiors (``--wireframe``), repeatability on photos (``--photos``) and line-matching F on
homography pairs (``--matching``), for decodings of the default network with and without
the flip (``elsd_core.inference.flip``), beside LSD and the M-LSD teacher (``--mlsd``) in
the same run.

    python benchmarks/flip_decoding.py --york data/york-val \\
        --wireframe data/synth-select --photos data/photos-train \\
        --matching data/york-val --matching ../shared/photos/tum_fr1 \\
        --mlsd ../shared/teachers/mlsd/mlsd_tiny_512_retrained.pth \\
        --json benchmarks/results/flip-selection.json

The sets must be ones the reported figures are not measured on (the model card reports
the held-out sets, ``benchmarks/real_images.py``).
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

# name -> DecodeConfig changes of the default model's decoding.
VARIANTS = {
    "default": {},
    "default --flip": {"flip": True},
    "--no-refine": {"refine": False},
    "--no-refine --max-lines 1000": {"refine": False, "max_lines": 1000},
    "--no-refine --flip": {"refine": False, "flip": True},
    "--no-refine --flip --max-lines 1000": {"refine": False, "flip": True, "max_lines": 1000},
    "--no-refine --flip --max-lines 1000 --flip-distance 2": {
        "refine": False,
        "flip": True,
        "max_lines": 1000,
        "flip_distance": 2.0,
    },
    "--no-refine --flip --max-lines 1000 --flip-distance 6": {
        "refine": False,
        "flip": True,
        "max_lines": 1000,
        "flip_distance": 6.0,
    },
}
MATCHED = ("default", "--no-refine --flip --max-lines 1000")


def variant_models(model: str, folder: Path) -> dict[str, Path]:
    """name -> checkpoint of each of :data:`VARIANTS` of ``model``, written to ``folder``."""
    from elsd_core.model.checkpoint import load_model, resolve_model, save_checkpoint

    net, cfg, _ = load_model(resolve_model(model))
    out = {}
    for k, (name, change) in enumerate(VARIANTS.items()):
        change = dict(change)
        refine = change.pop("refine", cfg.decode.refine.enabled)
        decode = dataclasses.replace(
            cfg.decode, refine=dataclasses.replace(cfg.decode.refine, enabled=refine), **change
        )
        out[name] = folder / f"{k}.pt"
        save_checkpoint(out[name], net, dataclasses.replace(cfg, decode=decode), half=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="default")
    ap.add_argument("--york", required=True)
    ap.add_argument("--wireframe", required=True, help="Wireframe-form folder (its test labels)")
    ap.add_argument("--photos", required=True)
    ap.add_argument("--photo-limit", type=int, default=30)
    ap.add_argument("--matching", action="append", default=[], help="homography pairs of these folders")
    ap.add_argument("--mlsd", action="append", default=[], help="M-LSD weights (.pth / .tflite) run beside")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    from _selection import detector_fn, load_selection_sets, selection_scores
    from real_images import matching_rows, peer_methods

    from elsd_core.inference.detector import Detector

    sets = load_selection_sets(args.york, args.wireframe, args.photos, args.photo_limit)
    report = {"date": time.strftime("%Y-%m-%d %H:%M"), "sets": vars(args), "rows": [], "matching": []}
    with tempfile.TemporaryDirectory() as tmp:
        models = variant_models(args.model, Path(tmp))
        methods = [(label(args.model, n), detector_fn(Detector(p, device="cpu"))) for n, p in models.items()]
        for name, fn in methods + peer_methods(args.mlsd):
            row = {"method": name, **selection_scores(name, fn, sets)}
            print(json.dumps(row), flush=True)
            report["rows"].append(row)
        if args.matching:
            for row in matching_rows(args.matching, [str(models[n]) for n in MATCHED], None):
                for n in MATCHED:
                    row["method"] = row["method"].replace(f"elsd:{models[n]}", f"elsd:{label(args.model, n)}")
                print(json.dumps(row), flush=True)
                report["matching"].append(row)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")


def label(model: str, variant: str) -> str:
    """The row name of a variant: ``default --flip``, or the model's name for its own decoding."""
    return model if variant == "default" else f"{model} {variant.removeprefix('default ')}"


if __name__ == "__main__":
    main()
