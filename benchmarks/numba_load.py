"""What loading the refinement's compiled (Numba) loops costs a new process.

    python benchmarks/numba_load.py [--rounds 5] [--cold-rounds 1] [--json]

Each round is a new Python process that times, in order: ``import numpy`` (which any run
imports anyway); ``import numba``; ``import
elsd_core.inference.refine_kernels`` (the decorators; nothing compiled); ``import
scipy.linalg`` (which Numba's CPU target imports on its first use, to find a BLAS);
``refresh()`` of Numba's CPU target context (the rest of that first use: Numba's lowering
registries, about 30 modules); then the first call of each loop of
``refine_kernels.KERNELS`` (loading its code from the on-disk cache: the index, the object
code, linking) and a second call (the loop itself, on inputs of a few values). The
refinement calls exactly these loops, each with one signature (the number of signatures
in each loop's cache index is printed too).

Two more kinds of round: ``clip only``, a process that calls ``clip_box`` alone (what a
run with ``--no-refine`` loads), timing its first call with the target set-up included;
and ``cold`` (``--cold-rounds``), with ``NUMBA_CACHE_DIR`` set to an empty folder so that
every loop is compiled (and written there) instead of loaded.

Run it on a quiet machine; medians and min-max over the rounds are printed, in ms.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# The calls of tests/inference/test_refine_kernels.py: the argument types of the refinement's
# own calls, so the signatures in the cache are the ones loaded.
PROBE = r"""
import json, sys, time
t = {}
def mark(name, t0):
    t[name] = 1000 * (time.perf_counter() - t0)
    return time.perf_counter()
mode = sys.argv[1]
t0 = time.perf_counter()
import numpy as np
t0 = mark("import numpy", t0)
import numba
t0 = mark("import numba", t0)
from elsd_core.inference import refine_kernels as k
t0 = mark("import refine_kernels", t0)
g = k.padded_gradients(np.zeros((8, 8), np.int16), np.full((8, 8), 9, np.int16))
lines = np.array([[[1.0, 1.0], [6.0, 5.0]]], np.float32)
calls = {
    "clip_box": lambda: k.clip_box(lines, 8.0, 8.0, 1.0),
    "refine_position": lambda: k.refine_position(lines, g, 4, np.array([-1.0, 0.0, 1.0], np.float32), 0.9),
    "refine_endpoints": lambda: k.refine_endpoints(lines, g, 8, 0.6, 2.0, 0.5, 3, 0.0, 0.0),
    "still_moving": lambda: k.still_moving(lines, lines, 1.0, 0.6, 6.0, 48),
    "duplicate_mask": lambda: k.duplicate_mask(np.zeros((2, 2, 2)), 4.0),
    "support_shares": lambda: k.support_shares(lines, g, 4, np.array([1.0]), np.array([0.0])),
}
t0 = time.perf_counter()
if mode == "clip only":
    calls["clip_box"]()
    mark("first call: clip_box (with the target set-up)", t0)
else:
    if mode == "warm":
        import scipy.linalg
        t0 = mark("import scipy.linalg", t0)
        from numba.core.registry import cpu_target
        cpu_target.target_context.refresh()
        t0 = mark("target refresh", t0)
    for name, call in calls.items():
        t0 = time.perf_counter()
        call()
        t0 = mark(f"first call: {name}", t0)
    for name, call in calls.items():
        t0 = time.perf_counter()
        call()
        mark(f"second call: {name}", t0)
sigs = {}
for name in calls:
    try:
        sigs[name] = len(getattr(k, name)._cache._cache_file._load_index())
    except Exception:
        sigs[name] = None
print(json.dumps({"ms": t, "signatures": sigs}))
"""


def _probe(mode: str, env: dict) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", PROBE, mode], cwd=ROOT, env=env, check=True, capture_output=True, text=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _stats(values: list[float]) -> dict:
    v = sorted(values)
    return {"median": statistics.median(v), "min": v[0], "max": v[-1], "n": len(v)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=5, help="rounds with the on-disk cache (default 5)")
    ap.add_argument("--cold-rounds", type=int, default=1, help="rounds compiling into an empty cache (default 1)")
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = ap.parse_args()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    env.pop("NUMBA_CACHE_DIR", None)
    _probe("warm", env)  # the loops are in the cache beside their module from here on
    cells: dict[str, dict[str, list[float]]] = {"warm": {}, "clip only": {}, "cold": {}}
    signatures = None
    for r in range(max(args.rounds, args.cold_rounds)):
        runs = []
        if r < args.rounds:
            runs += [("warm", env), ("clip only", env)]
        if r < args.cold_rounds:
            with tempfile.TemporaryDirectory() as cache:
                runs_cold = _probe("cold", {**env, "NUMBA_CACHE_DIR": cache})
            for name, ms in runs_cold["ms"].items():
                cells["cold"].setdefault(name, []).append(ms)
        for mode, e in runs:
            res = _probe(mode, e)
            signatures = signatures or res["signatures"]
            for name, ms in res["ms"].items():
                cells[mode].setdefault(name, []).append(ms)
        print(f"round {r + 1} done", file=sys.stderr)
    report = {mode: {name: _stats(v) for name, v in steps.items()} for mode, steps in cells.items() if steps}
    for mode, steps in report.items():
        steps["total"] = _stats([sum(x) for x in zip(*cells[mode].values())])
    report["signatures"] = signatures
    report["load_average_after"] = [round(v, 2) for v in os.getloadavg()]  # 1, 5, 15 min: others' load
    report["rows"] = [  # the docs' table
        {
            "mode": mode,
            "step": name,
            "median_ms": round(st["median"], 1),
            "min_ms": round(st["min"], 1),
            "max_ms": round(st["max"], 1),
            "n": st["n"],
        }
        for mode, steps in report.items()
        if isinstance(steps, dict) and mode != "signatures"
        for name, st in steps.items()
        if not name.startswith("second call")
    ]
    if args.json:
        print(json.dumps(report, indent=2))
        return
    for mode, steps in report.items():
        if mode in ("signatures", "rows", "load_average_after"):
            continue
        print(f"\n{mode} ({'compiled into an empty cache' if mode == 'cold' else 'loaded from the on-disk cache'}):")
        print("| step | median ms | min-max | n |\n|---|---|---|---|")
        for name, s in steps.items():
            print(f"| {name} | {s['median']:.1f} | {s['min']:.1f}-{s['max']:.1f} | {s['n']} |")
    print(f"\nsignatures in each loop's cache: {signatures}")


if __name__ == "__main__":
    main()
