"""The lines of the torch-free onnxruntime backend against the PyTorch backend's, on photos.

    python -m elsd_cli export -o /tmp/default.onnx
    python benchmarks/backend_parity.py ../shared/york-train --onnx /tmp/default.onnx [--json]

Per photo (the folder searched recursively), three comparisons of (N, 2, 2) segments, each
line of one set paired with the nearest of the other (largest endpoint coordinate
difference, either endpoint order):

- ``decode``: the NumPy decoding (``elsd_core.inference.decode_numpy``) against the PyTorch
  decoding (``elsd_core.inference.decode``) of the *same* onnxruntime maps: the valid
  segments in head pixels, before clipping and refinement. What the port alone changes.
- ``onnx pipeline``: ``OnnxDetector.detect`` against the same maps decoded by PyTorch and
  then clipped and refined by the same code (``elsd_core.inference.postprocess``): the
  port's effect on the final lines.
- ``backends``: ``OnnxDetector.detect`` against ``Detector("default").detect`` (PyTorch
  network, oneDNN-fused, regression at the midpoints, its own input resize): the final
  lines of the two backends, whose networks differ by float rounding.

Printed per comparison: lines on each side, lines that differ by more than ``--tol`` px
(or have no partner within it), and the largest endpoint difference among the pairs
within ``--tol``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def pair_stats(a: np.ndarray, b: np.ndarray, tol: float) -> dict:
    """Lines of ``a`` (N, 2, 2) and ``b`` (M, 2, 2): each paired with the nearest line of
    the other set (max endpoint coordinate difference, either endpoint order); the lines
    of either set without a partner within ``tol`` and the largest difference among the
    pairs within it."""
    a = np.asarray(a, np.float64).reshape(-1, 2, 2)
    b = np.asarray(b, np.float64).reshape(-1, 2, 2)
    out = {"n_a": len(a), "n_b": len(b), "max_diff": 0.0}
    if len(a) == 0 or len(b) == 0:
        out.update(unpaired_a=len(a), unpaired_b=len(b))
        return out
    same = np.abs(a[:, None] - b[None]).reshape(len(a), len(b), 4).max(-1)
    swapped = np.abs(a[:, None] - b[None, :, ::-1]).reshape(len(a), len(b), 4).max(-1)
    d = np.minimum(same, swapped)
    da, db = d.min(1), d.min(0)
    out["unpaired_a"] = int((da > tol).sum())
    out["unpaired_b"] = int((db > tol).sum())
    within = da[da <= tol]
    out["max_diff"] = float(within.max()) if len(within) else 0.0
    return out


def merge(rows: list[dict]) -> dict:
    """Totals over photos of :func:`pair_stats` rows."""
    return {
        "photos": len(rows),
        "lines_a": sum(r["n_a"] for r in rows),
        "lines_b": sum(r["n_b"] for r in rows),
        "unpaired_a": sum(r["unpaired_a"] for r in rows),
        "unpaired_b": sum(r["unpaired_b"] for r in rows),
        "photos_with_unpaired": sum(1 for r in rows if r["unpaired_a"] or r["unpaired_b"]),
        "max_diff": max((r["max_diff"] for r in rows), default=0.0),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folder", type=Path, help="folder of photos (searched recursively)")
    ap.add_argument("--onnx", type=Path, required=True, help="the default model exported with `elsd export`")
    ap.add_argument("--model", default="default", help="the PyTorch model it was exported from (default: default)")
    ap.add_argument("--tol", type=float, default=0.01, help="px: lines further apart differ (default 0.01)")
    ap.add_argument("--json", action="store_true", help="print JSON")
    args = ap.parse_args()

    import torch

    from elsd_core import list_images, load_image
    from elsd_core.deploy.backends.onnx import OnnxDetector
    from elsd_core.inference import decode as torch_decode
    from elsd_core.inference.detector import Detector
    from elsd_core.inference.postprocess import image_lines

    tdet = Detector(args.model, device="cpu")
    odet = OnnxDetector(args.onnx)
    cfg = odet.config
    rows: dict[str, list[dict]] = {"decode": [], "onnx pipeline": [], "backends": []}
    for item in list_images([str(args.folder)], recursive=True):
        image = load_image(item.path)
        x, [(w, h)] = odet._prepare([image])
        maps = odet.forward_maps(x)
        head = (maps["mid_logits"].shape[-1], maps["mid_logits"].shape[-2])
        mine = odet.decode_maps(maps)
        ref = torch_decode.decode({k: torch.from_numpy(v) for k, v in maps.items()}, cfg.decode, cfg.length_norm)
        ref_lines = ref["lines"][0][ref["valid"][0]].numpy()
        ref_scores = ref["scores"][0][ref["valid"][0]].numpy()
        rows["decode"].append(pair_stats(mine["lines"][0][mine["valid"][0]], ref_lines, args.tol))
        got = odet.detect(image)["lines"]
        old, _ = image_lines(ref_lines, ref_scores, head, (w, h), image, cfg.decode.refine)
        rows["onnx pipeline"].append(pair_stats(got, old, args.tol))
        rows["backends"].append(pair_stats(got, tdet.detect(image)["lines"], args.tol))
        print(f"{item.key}: " + ", ".join(f"{k} {v[-1]}" for k, v in rows.items()), file=sys.stderr)
    report = {"folder": str(args.folder), "tol_px": args.tol, **{k: merge(v) for k, v in rows.items()}}
    report["rows"] = [{"comparison": k, **report[k]} for k in rows]  # the docs' table
    if args.json:
        print(json.dumps(report, indent=2))
        return
    print(f"{report['folder']}: {len(rows['decode'])} photos, lines differ beyond {args.tol} px\n")
    print("| comparison | lines (onnx / reference) | unpaired (onnx / reference) | photos with any | max diff px |")
    print("|---|---|---|---|---|")
    for k in rows:
        m = report[k]
        print(
            f"| {k} | {m['lines_a']} / {m['lines_b']} | {m['unpaired_a']} / {m['unpaired_b']} "
            f"| {m['photos_with_unpaired']} | {m['max_diff']:.2e} |"
        )


if __name__ == "__main__":
    main()
