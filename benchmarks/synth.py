"""Throughput of the synthetic data engine: images/s on one core per family at 256 and 512.

Run: OMP_NUM_THREADS=1 python benchmarks/synth.py [--n 10]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> None:
    import cv2

    from elsd_core.data.synthetic.dataset import generate
    from elsd_core.data.synthetic.families import FAMILIES

    cv2.setNumThreads(1)
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=10, help="images per family and size")
    ap.add_argument("--sizes", default="256,512")
    args = ap.parse_args()
    generate("shapes2d", 64, 0)  # warm caches (noise tile)
    sizes = [int(s) for s in args.sizes.split(",")]
    print(f"{'family':10s}" + "".join(f"{f'img/s @{s}':>12s}" for s in sizes))
    for fam in FAMILIES:
        row = f"{fam:10s}"
        for s in sizes:
            t = time.process_time()
            for i in range(args.n):
                generate(fam, s, 1000 + i)
            row += f"{args.n / (time.process_time() - t):12.1f}"
        print(row, flush=True)


if __name__ == "__main__":
    main()
