"""The bundled default model against OpenCV LSD and FLD, side by side on the same images:
detection accuracy (sAP^10 and the rest of `elsd eval`'s table) on a synthetic test set the
model never saw, with and without the gradient refinement of the lines, and time per
512x512 image on this CPU (network + decoding + refinement; and end to end,
image decoding and HDF5 writing included, as `elsd detect` runs it), with peak memory.

    elsd synth wireframe data/synth-test-512 --n 200 --size 512 --seed 777 --val-fraction 1
    python benchmarks/default_model.py data/synth-test-512 [--limit 200] [--model default]
        [--photos ../shared/photos]   # also time the three on real photos resized to 512

Matching F against LBD is measured by `elsd eval --task matching` (see docs/matching.md).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _timing import median_ms


def _end_to_end(images: list[Path], args: list[str]) -> tuple[float, float]:
    """Seconds per image and peak RSS (MB) of `elsd detect` over ``images`` in a child
    process; start-up (imports, model loading) is removed by also timing one image."""
    n_sec, rss = _run_detect(images, args)
    one_sec, _ = _run_detect(images[:1], args)
    return (n_sec - one_sec) / max(len(images) - 1, 1), rss


def _run_detect(images: list[Path], args: list[str]) -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "imgs"
        folder.mkdir()
        for p in images:
            (folder / p.name).symlink_to(p.resolve())
        code = (
            "import resource, sys, time; from elsd_cli.app import app; t=time.perf_counter()\n"
            "try:\n    app(sys.argv[1:])\nexcept SystemExit:\n    pass\n"
            "print('ELAPSED', time.perf_counter()-t, 'RSS', "
            "resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)"
        )
        out = subprocess.run(
            [
                sys.executable,
                "-c",
                code,
                "detect",
                str(folder),
                "-o",
                str(Path(tmp) / "out.h5"),
                "--batch-size",
                "1",
                *args,
            ],
            capture_output=True,
            text=True,
        )
        line = next(l for l in out.stdout.splitlines() if l.startswith("ELAPSED"))
        _, elapsed, _, rss = line.split()
        return float(elapsed), float(rss)


def sweep(samples, model: str, sizes: list[int]) -> list[dict]:
    """sAP10, sAP5, lines per image and ms/image (network + decoding + refinement, images
    already decoded) per input size, with the gradient refinement on and off, at the
    model's own score threshold."""
    from elsd_core.evaluation.metrics.sap import SAPAccumulator
    from elsd_core.inference.detector import Detector

    images = [s.load_image() for s in samples]
    rows = []
    for size, refine in itertools.product(sizes, (True, False)):
        det = Detector(model, device="cpu", input_size=size, refine=refine)
        det.detect(images[0])
        acc, t, n = SAPAccumulator(), 0.0, 0
        for s, img in zip(samples, images):
            t0 = time.perf_counter()
            out = det.detect(img)
            t += time.perf_counter() - t0
            n += len(out["lines"])
            acc.add(out["lines"], out["scores"], s.lines, (img.shape[1], img.shape[0]))
        r = acc.compute()
        rows.append(
            {
                "input_size": size,
                "refine": refine,
                "sAP10": r["sAP10"],
                "sAP5": r["sAP5"],
                "lines_per_image": n / len(samples),
                "ms_per_image": 1000 * t / len(samples),
            }
        )
    return rows


METHODS = ("elsd", "elsd-noref", "lsd", "fld")  # elsd-noref: ELSD with --no-refine


def make_benchmark_method(name: str, model: str, input_size: int | None):
    """One of :data:`METHODS` as an ``elsd_core.evaluation.detection.Method``."""
    from elsd_core.evaluation.detection import make_method

    if not name.startswith("elsd"):
        return make_method(name)
    return make_method("elsd", model=model, input_size=input_size, refine=False if name == "elsd-noref" else None)


def photo_timing(folder: str, model: str, input_size: int | None, n: int) -> dict:
    """Median ms per image of ELSD (network + decoding), LSD and FLD on up to ``n`` real
    photos (searched recursively) resized to 512x512; images already decoded."""
    import cv2

    paths = sorted(p for p in Path(folder).rglob("*") if p.suffix.lower() in (".jpg", ".jpeg", ".png"))[:n]
    images = []
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is not None:
            images.append(cv2.resize(img, (512, 512), interpolation=cv2.INTER_AREA)[..., ::-1].copy())
    out = {"n_images": len(images)}
    for name in METHODS:
        method = make_benchmark_method(name, model, input_size)
        cycle = itertools.cycle(images)
        out[name] = median_ms(lambda: method.fn(next(cycle)), len(images)) if images else None
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("data_root", help="Wireframe-format test set (its valid split is used)")
    ap.add_argument("--limit", type=int, default=200)
    ap.add_argument("--model", default="default")
    ap.add_argument("--input-size", type=int, default=None)
    ap.add_argument("--timing-images", type=int, default=30)
    ap.add_argument(
        "--sweep-sizes", default="192,256,320", help="input sizes of the speed / sAP / threshold sweep ('' to skip)"
    )
    ap.add_argument("--photos", default=None, help="also time ELSD, LSD and FLD on the real photos of this folder")
    ap.add_argument("--photo-limit", type=int, default=40)
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args()

    import torch

    from elsd_core.data.registry import load_dataset
    from elsd_core.evaluation.detection import evaluate

    samples = load_dataset("synthetic", args.data_root, "test")[: args.limit]
    print(
        f"{len(samples)} test images from {args.data_root}; torch {torch.get_num_threads()} "
        f"threads; peak RSS of this process is reported at the end"
    )
    sizes = [int(v) for v in args.sweep_sizes.split(",") if v]
    sweep_rows = sweep(samples, args.model, sizes) if sizes else []
    if sweep_rows:
        print(f"{'input':>6s} {'refine':>6s} {'sAP5':>6s} {'sAP10':>6s} {'lines':>6s} {'ms/img':>7s}")
        for r in sweep_rows:
            print(
                f"{r['input_size']:6d} {'on' if r['refine'] else 'off':>6s} {r['sAP5']:6.1f} "
                f"{r['sAP10']:6.1f} {r['lines_per_image']:6.0f} {r['ms_per_image']:7.1f}"
            )
    rows = {}
    for name in METHODS:
        method = make_benchmark_method(name, args.model, args.input_size)
        t = time.perf_counter()
        res = evaluate(samples, method, dataset="synthetic", progress=False)
        rows[name] = dict(
            res.summary(), wall_s=time.perf_counter() - t, ms_per_image=1000.0 / res.fps if res.fps else None
        )
    timing = [Path(s.image) for s in samples[: args.timing_images]]
    e2e = {
        "elsd": _end_to_end(
            timing,
            ["--model", args.model, "--no-descriptors"]
            + (["--input-size", str(args.input_size)] if args.input_size else []),
        ),
    }
    print(
        f"{'method':10s} {'sAP5':>6s} {'sAP10':>6s} {'sAP15':>6s} {'msAP':>6s} {'sF10':>6s} "
        f"{'APH':>6s} {'FH':>6s} {'ms/img':>7s}"
    )
    for name, r in rows.items():
        ms = f"{r['ms_per_image']:7.1f}" if r["ms_per_image"] else "      -"
        print(
            f"{name:10s} {r['sAP5']:6.1f} {r['sAP10']:6.1f} {r['sAP15']:6.1f} {r['msAP']:6.1f} "
            f"{r['sF10']:6.1f} {r['APH']:6.1f} {r['FH']:6.1f} {ms}"
        )
    ratio = rows["elsd"]["sAP10"] / max(rows["lsd"]["sAP10"], 1e-9)
    print(
        f"sAP10 ELSD / LSD = {ratio:.2f}x (target >= 3x); detection time ELSD / LSD = "
        f"{rows['elsd']['ms_per_image'] / rows['lsd']['ms_per_image']:.2f} (target <= 1); "
        f"without refinement {rows['elsd-noref']['sAP10'] / max(rows['lsd']['sAP10'], 1e-9):.2f}x"
        f" and {rows['elsd-noref']['ms_per_image'] / rows['lsd']['ms_per_image']:.2f}"
    )
    sec, rss = e2e["elsd"]
    print(
        f"end to end `elsd detect` (decode + network + decoding + HDF5), batch 1, "
        f"{len(timing)} images: {1000 * sec:.1f} ms/image, peak RSS {rss:.0f} MB"
    )
    photos = None
    if args.photos:
        photos = photo_timing(args.photos, args.model, args.input_size, args.photo_limit)
        print(
            f"{photos['n_images']} real photos at 512x512, median ms/image: ELSD "
            f"{photos['elsd']:.1f} ({photos['elsd-noref']:.1f} without refinement), "
            f"LSD {photos['lsd']:.1f}, FLD {photos['fld']:.1f}"
        )
    print(f"peak RSS of this benchmark process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "detection": rows,
                    "sweep": sweep_rows,
                    "photos": photos,
                    "end_to_end_ms": 1000 * sec,
                    "end_to_end_peak_rss_mb": rss,
                },
                indent=2,
            )
        )


if __name__ == "__main__":
    main()
