"""Time per image of the PyTorch and onnxruntime backends on this CPU, with the cost of
the post-processing both share (decoding, line pooling).

    OMP_NUM_THREADS=1 python benchmarks/backends.py [--presets tiny,res34] [--n 10] [--threads 1]

For each preset (untrained weights; speed does not depend on them), at its input size,
batch 1, on decoded 512x512 synthetic images, medians over ``--n`` runs:

- ``net``: the network alone (``Detector.forward_maps``: on the CPU a frozen TorchScript
  graph of the network with BatchNorm folded and the detector heads merged, channels-last;
  or ``InferenceSession.run``), with / without the descriptor map;
- ``decode``: ``Detector.decode_maps`` on the maps (NCS, NMS, top-K, endpoints; for the
  PyTorch network on the CPU also the regression at the midpoints, which its ``net`` leaves
  out: ``Detector.regression_at_peaks``);
- ``pool``: line pooling of the decoded lines (``describe``);
- ``detect``: ``detect_batch(descriptors=True)``: resize, network, decode, clip, pool.

Decoding runs with threshold 0 and top-K 1000, the slowest case.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _timing import median_ms


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--presets", default="tiny")
    ap.add_argument("--n", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1, help="threads for both backends")
    args = ap.parse_args()

    import onnxruntime
    import torch

    from elsd_core.data.synthetic.dataset import generate
    from elsd_core.deploy.backends.onnx import OnnxDetector
    from elsd_core.deploy.export import export_onnx
    from elsd_core.inference.detector import Detector

    torch.set_num_threads(args.threads)
    images = [generate(f, 512, s)["image"] for s, f in enumerate(["room", "corridor", "facade"])]
    print(
        f"torch {torch.__version__}, onnxruntime {onnxruntime.__version__}, "
        f"{args.threads} thread(s), batch 1, 512x512 synthetic images, median of {args.n}"
    )
    print(
        f"{'preset':7s} {'input':>5s} {'backend':12s} {'net ms':>7s} {'net-desc':>8s} "
        f"{'decode':>7s} {'pool':>6s} {'detect ms':>9s}"
    )
    tmp = Path(tempfile.mkdtemp())
    for name in args.presets.split(","):
        tdet = Detector.random(name, device="cpu", threshold=0.0, max_lines=1000)
        t0 = time.perf_counter()
        export_onnx(tdet, tmp / f"{name}.onnx")
        t_export = time.perf_counter() - t0
        odet = OnnxDetector(tmp / f"{name}.onnx", threshold=0.0, max_lines=1000, threads=args.threads)
        for label, det in (("torch", tdet), ("onnxruntime", odet)):
            x, _ = det._prepare(images[:1])
            it = iter(range(10**9))

            def pick():
                return images[next(it) % len(images)]

            with torch.inference_mode():
                dense = not det.regression_at_peaks()  # as detect runs the network
                net = median_ms(lambda: det.forward_maps(x, True, dense), args.n)
                net_nodesc = median_ms(lambda: det.forward_maps(x, False, dense), args.n)
                maps = det.forward_maps(x, True, dense)
                dec_ms = median_ms(lambda: det.decode_maps(maps), args.n)
                dec = det.decode_maps(maps)
                lines = [dec["lines"][0][dec["valid"][0]]]
                pool = median_ms(lambda: det.net.describe(maps["desc_map"], lines), args.n)
            detect = median_ms(lambda: det.detect_batch([pick()], descriptors=True), args.n)
            print(
                f"{name:7s} {det.config.input_size:5d} {label:12s} {net:7.1f} {net_nodesc:8.1f} "
                f"{dec_ms:7.2f} {pool:6.2f} {detect:9.1f}   ({len(lines[0])} lines)"
            )
        print(f"{name:7s} export + check: {t_export:.1f} s")


if __name__ == "__main__":
    main()
