"""`elsd detect` past one process, on this machine: the single-process run, Ray local with
1 and 2 workers, and 2 shards + merge, on the same images in one run.

    python benchmarks/scale.py [--n 200] [--model default] [--batch-size 4] [--repeat 1] [--json out.json]

The images: ``--n`` real photos at 640x480 (JPEG, quality 95) made from
``../shared/york-train/*/*.jpg`` (YorkUrban) and ``../shared/photos/*/*`` (COCO, TUM), each
photo resized to cover 640x480 and cropped; the photos are used again with other crops
(from the left, centre, right) until there are ``--n``. They are written to a temporary
folder and deleted afterwards.

Configurations (each on a fresh output file, one after the other):

- ``single``: :func:`elsd_core.runs.pipeline.run_detection` in this process, 2 torch
  threads, 2 decoding threads;
- ``ray-1``: ``--engine ray`` on a new local Ray instance (2 CPUs), 1 actor with 2 threads;
- ``ray-2``: the same with 2 actors of 1 thread each;
- ``shards``: 2 concurrent ``elsd detect --shard K/2`` processes (1 torch thread each),
  then ``elsd merge``.

Columns: ``wall s`` from the call to the file being complete (Ray: including ``ray.init``,
the actors' start and their model loading; shards: the processes' start, imports, model
loading, and the merge); ``img/s`` = n / wall; ``steady ms/img`` the time per image once
running (from the completion times of the images between the 10th percentile and the last;
shards: 1 / the sum of the two processes' own rates); ``start-up s`` = wall - n x steady;
``overhead`` = steady / single's steady - 1, the per-image cost of the engine against the
single-process path. The Ray and merged files are checked to equal the single-process one
(groups, attributes, lines and scores within 1e-3 px).

A last line measures the one writer alone (``ResultsFile.write_images`` on the driver, with
the single run's mean number of lines per image, without and with descriptors) and
``elsd merge``'s copy rate: where a cluster's throughput stops growing (docs/scale.md).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
W, H = 640, 480


def make_images(folder: Path, n: int) -> list[Path]:
    """``n`` 640x480 JPEGs from the shared photos (resized to cover, then cropped)."""
    import cv2

    sources = sorted(glob.glob(str(SHARED / "york-train" / "*" / "*.jpg")))
    sources += sorted(
        p for p in glob.glob(str(SHARED / "photos" / "*" / "*")) if p.lower().endswith((".jpg", ".jpeg", ".png"))
    )
    if not sources:
        sys.exit(f"no photos under {SHARED}/york-train or {SHARED}/photos")
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for i in range(n):
        img = cv2.imread(sources[i % len(sources)], cv2.IMREAD_COLOR)
        h, w = img.shape[:2]
        s = max(W / w, H / h) * (1.0 + 0.15 * (i // len(sources)))
        img = cv2.resize(img, (max(W, round(w * s)), max(H, round(h * s))), interpolation=cv2.INTER_AREA)
        h, w = img.shape[:2]
        pos = (i // len(sources)) % 3  # left, centre, right crops for the repeats
        x0 = [0, (w - W) // 2, w - W][pos]
        y0 = [0, (h - H) // 2, h - H][pos]
        path = folder / f"img_{i:04d}.jpg"
        cv2.imwrite(str(path), img[y0 : y0 + H, x0 : x0 + W], [cv2.IMWRITE_JPEG_QUALITY, 95])
        out.append(path)
    return out


def steady_seconds(times: list[float]) -> float:
    """Seconds per image once running: from the completion times (sorted) of the images
    between the 10th percentile and the last."""
    times = sorted(times)
    k = max(1, len(times) // 10)
    return (times[-1] - times[k]) / max(1, len(times) - 1 - k)


def timed_run(fn) -> dict:
    """Run ``fn(on_image)``; wall time and per-image completion times."""
    stamps: list[float] = []
    t0 = time.perf_counter()
    summary = fn(lambda key, n: stamps.append(time.perf_counter() - t0))
    wall = time.perf_counter() - t0
    assert not summary.failed, summary.failed[:3]
    return {"wall": wall, "steady": steady_seconds(stamps), "processed": summary.processed, "lines": summary.lines}


def run_shards(folder: Path, out: Path, tmp: Path, model: str, batch_size: int) -> dict:
    """2 concurrent `elsd detect --shard K/2` processes (1 thread each), then `elsd merge`."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    parts = [tmp / f"part{k}.h5" for k in (1, 2)]
    t0 = time.perf_counter()
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "elsd_cli",
                "detect",
                str(folder),
                "-o",
                str(p),
                "--shard",
                f"{k}/2",
                "--model",
                model,
                "--batch-size",
                str(batch_size),
                "--workers",
                "1",
                "--device",
                "cpu",
            ],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for k, p in zip((1, 2), parts)
    ]
    rates = []
    for p in procs:
        stdout, stderr = p.communicate()
        assert p.returncode == 0, stderr
        rates.append(float(re.search(r"\(([\d.]+) images/s\)", stdout).group(1)))
    t_parts = time.perf_counter() - t0
    r = subprocess.run(
        [sys.executable, "-m", "elsd_cli", "merge", str(out), *map(str, parts)], env=env, capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    wall = time.perf_counter() - t0
    return {"wall": wall, "steady": 1.0 / sum(rates), "merge": wall - t_parts}


def same_file(a: Path, b: Path, atol: float = 1e-3) -> bool:
    """Same groups, file attributes and group attributes; lines and scores within ``atol``."""
    import h5py
    import numpy as np

    from elsd_core.io.h5 import image_keys, read_file_attrs

    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        if read_file_attrs(fa) != read_file_attrs(fb) or image_keys(fa) != image_keys(fb):
            return False
        for k in image_keys(fa):
            if dict(fa[k].attrs).keys() != dict(fb[k].attrs).keys():
                return False
            for name in ("lines", "scores"):
                x, y = fa[k][name][()], fb[k][name][()]
                if x.shape != y.shape or not np.allclose(x, y, rtol=0, atol=atol):
                    return False
    return True


def writer_speed(tmp: Path, n_lines: int, dim: int, n: int = 400, batch: int = 4) -> dict:
    """Images/s of the one writer (``ResultsFile.write_images``, ``batch`` images per file
    open) for groups of ``n_lines`` lines, without and with (n_lines, ``dim``) descriptors,
    and groups/s of ``elsd merge`` copying the latter file."""
    import numpy as np

    from elsd_core.io.h5 import ResultsFile
    from elsd_core.io.merge import merge_results

    rng = np.random.default_rng(0)
    out = {}
    for name, d in (("lines", 0), ("descriptors", dim)):
        path = tmp / f"writer-{name}.h5"
        results = ResultsFile(path, new=True)
        recs = [
            {
                "key": f"img_{i:05d}.jpg",
                "lines": rng.random((n_lines, 2, 2), np.float32) * 640,
                "scores": rng.random(n_lines, np.float32),
                "image_size": (W, H),
                **({"descriptors": rng.random((n_lines, d), np.float32)} if d else {}),
            }
            for i in range(n)
        ]
        t = time.perf_counter()
        for i in range(0, n, batch):
            results.write_images(recs[i : i + batch], model="bench")
        out[name] = n / (time.perf_counter() - t)
    t = time.perf_counter()
    merge_results(tmp / "writer-merged.h5", [tmp / "writer-descriptors.h5"])
    out["merge"] = n / (time.perf_counter() - t)
    out["mb_per_image"] = (tmp / "writer-descriptors.h5").stat().st_size / n / 1e6
    return out


def run_round(items, folder: Path, tmp: Path, args, detector, created: str) -> dict[str, dict]:
    """Each configuration once, into fresh files; the Ray and merged files checked against
    the single-process one."""
    from elsd_core.runs.pipeline import run_detection
    from elsd_core.runs.ray_engine import DetectorSpec, run_detection_ray

    for f in tmp.glob("*.h5"):
        f.unlink()
    rows: dict[str, dict] = {}

    def single(on_image):
        det = DetectorSpec(args.model, device="cpu", threads=2)()  # model loading is in the wall time
        return run_detection(
            det, items, tmp / "single.h5", batch_size=args.batch_size, workers=2, created_by=created, on_image=on_image
        )

    rows["single"] = timed_run(single)
    for name, workers, threads in (("ray-1", 1, 2), ("ray-2", 2, 1)):
        rows[name] = timed_run(
            lambda on_image: run_detection_ray(
                DetectorSpec(args.model, device="cpu", threads=threads),
                items,
                tmp / f"{name}.h5",
                detector=detector,
                num_workers=workers,
                threads_per_worker=threads,
                num_cpus=2,
                batch_size=args.batch_size,
                workers=1,
                created_by=created,
                on_image=on_image,
            )
        )
        rows[name]["same"] = same_file(tmp / f"{name}.h5", tmp / "single.h5")
    rows["shards"] = run_shards(folder, tmp / "merged.h5", tmp, args.model, args.batch_size)
    rows["shards"]["same"] = same_file(tmp / "merged.h5", tmp / "single.h5")
    return rows


def print_table(rows: dict[str, dict], n: int) -> None:
    """The table (overheads against the single process's steady time per image)."""
    base = rows["single"]["steady"]
    print(
        f"{'config':8s} {'workers x threads':>17s} {'wall s':>7s} {'img/s':>6s} {'steady ms/img':>13s} "
        f"{'start-up s':>10s} {'overhead':>8s}  same file"
    )
    shapes = {"single": "1 x 2", "ray-1": "1 x 2", "ray-2": "2 x 1", "shards": "2 x 1"}
    for name, r in rows.items():
        r["images_per_s"] = n / r["wall"]
        r["startup"] = r["wall"] - n * r["steady"]
        r["overhead"] = r["steady"] / base - 1.0
        same = "-" if "same" not in r else ("yes" if r["same"] else "NO")
        extra = f" (merge {r['merge']:.1f} s)" if "merge" in r else ""
        print(
            f"{name:8s} {shapes[name]:>17s} {r['wall']:7.1f} {r['images_per_s']:6.2f} "
            f"{1000 * r['steady']:13.0f} {r['startup']:10.1f} {100 * r['overhead']:+7.0f}%  {same}{extra}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--model", default="default")
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument(
        "--repeat",
        type=int,
        default=1,
        help="rounds of all configurations; each row shows its fastest round (a shared machine's "
        "load changes from minute to minute)",
    )
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    import numpy as np
    import torch

    from elsd_core.data.images import list_images
    from elsd_core.runs.ray_engine import DetectorSpec

    torch.set_num_threads(2)
    tmp = Path(tempfile.mkdtemp(prefix="elsd-scale-"))
    try:
        folder = tmp / "imgs"
        make_images(folder, args.n)
        items = list_images([folder])
        detector = DetectorSpec(args.model, device="cpu", threads=2)()  # the Ray runs' driver copy
        rounds = [run_round(items, folder, tmp, args, detector, "elsd detect") for _ in range(max(1, args.repeat))]
        rows = {name: min((r[name] for r in rounds), key=lambda x: x["wall"]) for name in rounds[0]}
        n_lines = round(rows["single"]["lines"] / max(1, rows["single"]["processed"]))
        probe = np.zeros((H, W, 3), np.uint8)
        dim = detector.detect_batch([probe], descriptors=True)[0]["descriptors"].shape[1]
        writer = writer_speed(tmp, max(1, n_lines), dim)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    print(
        f"{args.n} images {W}x{H}, model {args.model!r}, batch {args.batch_size}, "
        f"{os.cpu_count()} CPUs, torch {torch.__version__}, fastest of {len(rounds)} round(s)"
    )
    print_table(rows, args.n)
    if len(rounds) > 1:
        print(
            "steady ms/img by round: "
            + "; ".join(f"{name} " + ", ".join(f"{1000 * r[name]['steady']:.0f}" for r in rounds) for name in rows)
        )
    print(
        f"writer ({n_lines} lines/image, {args.batch_size} images per file open): "
        f"{writer['lines']:.0f} images/s; with {dim}-D descriptors {writer['descriptors']:.0f} images/s "
        f"({writer['mb_per_image']:.3f} MB/image); elsd merge copies {writer['merge']:.0f} groups/s"
    )
    if args.json:
        args.json.write_text(json.dumps({"best": rows, "rounds": rounds, "writer": writer}, indent=2))


if __name__ == "__main__":
    main()
