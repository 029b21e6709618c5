"""`elsd detect` on a shared machine: wall time idle and beside a one-core busy loop.

Issue 17 item 6: with torch's OpenMP threads spin-waiting, a 2-core machine with one core
busy ran `elsd detect` 4x slower. This runs the same command (the bundled model, a folder
of real photos) under each thread setting, idle and with a busy loop on one core, and
LSD's time for the same images under the same load, one after the other in one run.

    python benchmarks/threads.py ../shared/york-train --repeats 2

Settings compared (environment of the `elsd detect` process): what `elsd` does by itself
(`elsd_cli/app.py::_thread_defaults`), then libgomp's own default (spin 300k iterations
before sleeping), a short spin, passive waiting, and one thread.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SETTINGS = {
    "cli default": {},
    "libgomp default (GOMP_SPINCOUNT=300000)": {"GOMP_SPINCOUNT": "300000"},
    "GOMP_SPINCOUNT=10000": {"GOMP_SPINCOUNT": "10000"},
    "OMP_WAIT_POLICY=PASSIVE": {"OMP_WAIT_POLICY": "PASSIVE"},
    "OMP_NUM_THREADS=1": {"OMP_NUM_THREADS": "1"},
}
"""Environment of each `elsd detect` run (the CLI changes nothing when one of these is set)."""

_LSD = """
import sys, time, cv2
from elsd_core.data.images import list_images, load_image
items = list_images([sys.argv[1]], recursive=True)
images = [load_image(it.path) for it in items]
t = time.perf_counter()
lsd = cv2.createLineSegmentDetector()
for im in images:
    lsd.detect(cv2.cvtColor(im, cv2.COLOR_RGB2GRAY))
print(time.perf_counter() - t)
"""


def _busy() -> subprocess.Popen:
    """A pure-Python busy loop: one core at 100 %."""
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def time_detect(folder: str, env_extra: dict, workdir: Path) -> float:
    """Wall seconds of one `elsd detect FOLDER --recursive` into a new file."""
    out = workdir / "out.h5"
    out.unlink(missing_ok=True)
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "OMP_NUM_THREADS")}
    env.update(env_extra)
    t = time.perf_counter()
    subprocess.run(
        ["elsd", "detect", folder, "--recursive", "-o", str(out)],
        env=env,
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return time.perf_counter() - t


def time_lsd(folder: str) -> float:
    """Seconds of OpenCV LSD over the decoded images (decoding not timed)."""
    out = subprocess.run([sys.executable, "-c", _LSD, folder], check=True, capture_output=True, text=True)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folder", help="folder of images (searched recursively)")
    ap.add_argument("--repeats", type=int, default=2, help="runs per cell; the median is shown")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for load in ("idle", "one core busy"):
            busy = _busy() if load != "idle" else None
            try:
                time.sleep(0.5 if busy else 0.0)
                for name, env in SETTINGS.items():
                    runs = [time_detect(args.folder, env, Path(tmp)) for _ in range(args.repeats)]
                    rows.append((load, f"elsd detect, {name}", statistics.median(runs)))
                lsd = [time_lsd(args.folder) for _ in range(args.repeats)]
                rows.append((load, "OpenCV LSD (method only)", statistics.median(lsd)))
            finally:
                if busy is not None:
                    busy.kill()
                    busy.wait()
    print(f"{args.folder}: median of {args.repeats} runs, wall seconds (elsd: the whole command)\n")
    print("| load | what | s |\n|---|---|---|")
    for load, what, s in rows:
        print(f"| {load} | {what} | {s:.1f} |")


if __name__ == "__main__":
    main()
