"""`elsd detect` as a user feels it: whole commands in cold processes, against plain LSD.

Each round runs, back to back, in new processes:

- ``elsd detect FOLDER --recursive -o x.h5`` (a new file each time): start-up, model, decoding,
  network, refinement, writing;
- a plain OpenCV LSD script doing the same work: ``cv2.imread``, ``cv2.createLineSegmentDetector``,
  the same hloc-style HDF5 file with h5py (one group per image key, ``lines`` (N, 2, 2)
  float32, ``image_size`` (w, h));
- ``elsd detect ONE`` and the LSD script on that one image.

Rounds are interleaved (elsd, LSD, elsd one, LSD one, then again), so that a change in
the machine's load hits each about equally. Printed: the median, min-max spread and
interquartile range of each, and the ratio of the medians (elsd / LSD).

``--onnx MODEL`` (an ``elsd export`` file) adds, to each round, ``elsd detect --backend
onnxruntime --model MODEL`` on the folder and on the one image (the torch-free path,
docs/deployment.md) and ``python -c "import torch"`` (what that path saves at least).

``--busy`` adds the busy-machine benchmark: ``Detector().detect`` per photo (median ms, in
one process, after a warm-up) on an idle machine and beside a pure-Python busy loop that
keeps one core busy, with elsd's thread settings and with libgomp's spinning
(``OMP_WAIT_POLICY=ACTIVE``), and each one's busy / idle ratio.

    python benchmarks/whole_command.py ../shared/york-train --rounds 5
    python benchmarks/whole_command.py ../shared/york-train --rounds 5 --busy --json > whole.json
    python benchmarks/whole_command.py ../shared/york-train --rounds 5 --onnx /tmp/default.onnx

Run it on a quiet machine: any other load on the cores is measured with it. By default the
``elsd`` of this checkout runs (``python -m elsd_cli`` from the repository root); ``--elsd``
names another command.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")

LSD_SCRIPT = r"""
import sys, time
from pathlib import Path
import cv2, h5py, numpy as np
inputs, output = [Path(p) for p in sys.argv[1:-1]], sys.argv[-1]
suffixes = {suffixes!r}
items = []
for p in inputs:
    if p.is_dir():
        items += [(q.relative_to(p).as_posix(), q) for q in sorted(p.rglob("*"))
                  if q.suffix.lower() in suffixes and not q.name.startswith(".")]
    else:
        items.append((p.name, p))
lsd = cv2.createLineSegmentDetector()
with h5py.File(output, "w") as f:
    for key, path in items:
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION)
        lines = lsd.detect(img)[0]
        lines = np.zeros((0, 2, 2), np.float32) if lines is None else lines.reshape(-1, 2, 2).astype(np.float32)
        g = f.require_group(key)
        g.create_dataset("lines", data=lines)
        g.attrs["image_size"] = np.array([img.shape[1], img.shape[0]])
print(len(items))
""".replace("{suffixes!r}", repr(IMAGE_SUFFIXES))

DETECT_SCRIPT = r"""
import json, statistics, sys, time
from elsd_core import Detector, list_images, load_image
images = [load_image(it.path) for it in list_images([sys.argv[1]], recursive=True)][:int(sys.argv[2])]
det = Detector()
for im in images[:3]:
    det.detect(im)
times = []
for _ in range(int(sys.argv[3])):
    for im in images:
        t = time.perf_counter()
        det.detect(im)
        times.append(1000 * (time.perf_counter() - t))
print(json.dumps({"median_ms": statistics.median(times), "policy": det.thread_policy}))
"""

OMP_VARIABLES = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "OMP_NUM_THREADS")


def _env(extra: dict | None = None) -> dict:
    """The environment without the user's OpenMP settings (elsd then applies its own), plus ``extra``."""
    env = {k: v for k, v in os.environ.items() if k not in OMP_VARIABLES}
    env.update(extra or {})
    return env


def _wall(cmd: list[str], cwd: Path | None = None, env: dict | None = None) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, cwd=cwd, env=env or _env(), check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    return time.perf_counter() - t


def stats(values: list[float]) -> dict:
    """Median, min, max and interquartile range of ``values``."""
    v = sorted(values)
    q = statistics.quantiles(v, n=4) if len(v) >= 2 else [v[0], v[0], v[0]]
    return {"median": statistics.median(v), "min": v[0], "max": v[-1], "iqr": q[2] - q[0], "n": len(v), "values": v}


def first_image(folder: Path) -> Path:
    for p in sorted(folder.rglob("*")):
        if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith("."):
            return p
    raise SystemExit(f"no images in {folder}")


ONNX_FOLDER, ONNX_ONE = "elsd detect FOLDER (onnxruntime)", "elsd detect ONE (onnxruntime)"


def whole_commands(folder: Path, one: Path, rounds: int, elsd: list[str], tmp: Path, onnx: Path | None = None) -> dict:
    """Wall seconds of each whole command over ``rounds`` interleaved rounds (module
    docstring); with ``onnx``, also the onnxruntime backend's and ``import torch``."""
    lsd_script = tmp / "lsd_detect.py"
    lsd_script.write_text(LSD_SCRIPT)
    runs = {"elsd detect FOLDER": [], "LSD script FOLDER": [], "elsd detect ONE": [], "LSD script ONE": []}
    backend = [] if onnx is None else ["--backend", "onnxruntime", "--model", str(onnx)]
    if onnx is not None:
        runs.update({ONNX_FOLDER: [], ONNX_ONE: [], "python -c 'import torch'": []})
    for r in range(rounds):
        out = tmp / f"elsd_{r}.h5"
        runs["elsd detect FOLDER"].append(
            _wall([*elsd, "detect", str(folder), "--recursive", "-o", str(out)], cwd=ROOT)
        )
        if onnx is not None:
            onnx_out = tmp / f"onnx_{r}.h5"
            runs[ONNX_FOLDER].append(
                _wall([*elsd, "detect", str(folder), "--recursive", "-o", str(onnx_out), *backend], cwd=ROOT)
            )
        runs["LSD script FOLDER"].append(
            _wall([sys.executable, str(lsd_script), str(folder), str(tmp / f"lsd_{r}.h5")])
        )
        runs["elsd detect ONE"].append(
            _wall([*elsd, "detect", str(one), "-o", str(tmp / f"elsd_one_{r}.h5")], cwd=ROOT)
        )
        if onnx is not None:
            runs[ONNX_ONE].append(
                _wall([*elsd, "detect", str(one), "-o", str(tmp / f"onnx_one_{r}.h5"), *backend], cwd=ROOT)
            )
        runs["LSD script ONE"].append(_wall([sys.executable, str(lsd_script), str(one), str(tmp / f"lsd_one_{r}.h5")]))
        if onnx is not None:
            runs["python -c 'import torch'"].append(_wall([sys.executable, "-c", "import torch"]))
        print(f"round {r + 1}/{rounds}: " + ", ".join(f"{k} {v[-1]:.2f} s" for k, v in runs.items()), file=sys.stderr)
    result = {k: stats(v) for k, v in runs.items()}
    result["ratio FOLDER (elsd / LSD)"] = result["elsd detect FOLDER"]["median"] / result["LSD script FOLDER"]["median"]
    result["ratio ONE (elsd / LSD)"] = result["elsd detect ONE"]["median"] / result["LSD script ONE"]["median"]
    if onnx is not None:
        result["ratio FOLDER (onnxruntime / LSD)"] = (
            result[ONNX_FOLDER]["median"] / result["LSD script FOLDER"]["median"]
        )
        result["ratio ONE (onnxruntime / LSD)"] = result[ONNX_ONE]["median"] / result["LSD script ONE"]["median"]
    return result


def _busy() -> subprocess.Popen:
    """A pure-Python busy loop: one core at 100 %."""
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def busy_machine(folder: Path, rounds: int, photos: int, repeats: int) -> dict:
    """``Detector().detect`` per photo, idle and beside a one-core busy loop, per setting."""
    settings = {"elsd default": {}, "OMP_WAIT_POLICY=ACTIVE (libgomp spinning)": {"OMP_WAIT_POLICY": "ACTIVE"}}
    cells: dict[str, list[float]] = {}
    policies = {}
    for r in range(rounds):
        for load in ("idle", "one core busy"):
            busy = _busy() if load != "idle" else None
            try:
                if busy is not None:
                    time.sleep(0.5)
                for name, extra in settings.items():
                    out = subprocess.run(
                        [sys.executable, "-c", DETECT_SCRIPT, str(folder), str(photos), str(repeats)],
                        cwd=ROOT,
                        env=_env(extra),
                        check=True,
                        capture_output=True,
                        text=True,
                    )
                    res = json.loads(out.stdout.strip().splitlines()[-1])
                    cells.setdefault(f"{name}, {load}", []).append(res["median_ms"])
                    policies[name] = res["policy"]
            finally:
                if busy is not None:
                    busy.kill()
                    busy.wait()
        print(f"busy round {r + 1}/{rounds} done", file=sys.stderr)
    result = {k: stats(v) for k, v in cells.items()}
    for name in settings:
        result[f"ratio {name} (busy / idle)"] = (
            result[f"{name}, one core busy"]["median"] / result[f"{name}, idle"]["median"]
        )
    result["policies"] = policies
    return result


def _table(result: dict, unit: str, scale: float = 1.0) -> list[str]:
    rows = [f"| what | median {unit} | min-max | IQR | n |", "|---|---|---|---|---|"]
    for k, v in result.items():
        if isinstance(v, dict) and "median" in v:
            rows.append(
                f"| {k} | {v['median'] * scale:.2f} | {v['min'] * scale:.2f}-{v['max'] * scale:.2f} "
                f"| {v['iqr'] * scale:.2f} | {v['n']} |"
            )
    rows += [f"| {k} | {v:.2f} | | | |" for k, v in result.items() if isinstance(v, float)]
    return rows


def rows(result: dict, unit: str) -> list[dict]:
    """``result``'s measurements as table rows (``what``, median, min, max, IQR, n, in
    ``unit``), then its ratios (``what``, ``ratio``): the ``rows`` sections of ``--json``,
    which the docs' tables render (scripts/results_tables.py)."""
    out = [
        {
            "what": k,
            f"median_{unit}": round(v["median"], 3),
            f"min_{unit}": round(v["min"], 3),
            f"max_{unit}": round(v["max"], 3),
            f"iqr_{unit}": round(v["iqr"], 3),
            "n": v["n"],
        }
        for k, v in result.items()
        if isinstance(v, dict) and "median" in v
    ]
    return out + [{"what": k, "ratio": round(v, 3)} for k, v in result.items() if isinstance(v, float)]


def with_rows(report: dict) -> dict:
    """``report`` with its ``whole_command_rows`` and ``detect_per_photo_rows``."""
    report["whole_command_rows"] = rows(report["whole_command_s"], "s")
    if "detect_per_photo_ms" in report:
        report["detect_per_photo_rows"] = rows(report["detect_per_photo_ms"], "ms")
    return report


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folder", type=Path, help="folder of images (searched recursively)")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds (default 5)")
    ap.add_argument(
        "--one", type=Path, default=None, help="the image of the one-image runs (default: the folder's first)"
    )
    ap.add_argument(
        "--elsd",
        default=f"{shlex.quote(sys.executable)} -m elsd_cli",
        help="the elsd command (default: this checkout's, python -m elsd_cli)",
    )
    ap.add_argument(
        "--onnx",
        type=Path,
        default=None,
        metavar="MODEL",
        help="also time elsd detect --backend onnxruntime --model MODEL (an elsd export file) and import torch",
    )
    ap.add_argument("--busy", action="store_true", help="also Detector().detect per photo, idle and one core busy")
    ap.add_argument("--busy-photos", type=int, default=20, help="photos of the busy benchmark (default 20)")
    ap.add_argument("--busy-repeats", type=int, default=2, help="passes over them per process (default 2)")
    ap.add_argument("--json", action="store_true", help="print JSON instead of tables")
    args = ap.parse_args()
    folder = args.folder.resolve()
    one = (args.one or first_image(folder)).resolve()
    report = {"folder": str(folder), "one": str(one), "rounds": args.rounds, "cpus": os.cpu_count()}
    report["load_average_before"] = [round(v, 2) for v in os.getloadavg()]  # 1, 5, 15 min: others' load
    with tempfile.TemporaryDirectory() as tmp:
        onnx = args.onnx.resolve() if args.onnx is not None else None
        report["whole_command_s"] = whole_commands(folder, one, args.rounds, shlex.split(args.elsd), Path(tmp), onnx)
    if args.busy:
        report["detect_per_photo_ms"] = busy_machine(folder, args.rounds, args.busy_photos, args.busy_repeats)
    report["load_average_after"] = [round(v, 2) for v in os.getloadavg()]
    if args.json:
        print(json.dumps(with_rows(report), indent=2))
        return
    print(f"{folder} ({one.name} for ONE), {args.rounds} rounds, wall seconds of whole commands:\n")
    print("\n".join(_table(report["whole_command_s"], "s")))
    if args.busy:
        print("\nDetector().detect per photo, ms (median of each process's per-photo median):\n")
        print("\n".join(_table(report["detect_per_photo_ms"], "ms")))
        print(f"\nthread policies: {report['detect_per_photo_ms']['policies']}")


if __name__ == "__main__":
    main()
