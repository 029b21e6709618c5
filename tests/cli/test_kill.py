"""A run killed with SIGKILL keeps every finished image; running it again completes it."""

import os
import signal
import subprocess
import sys
import time

import h5py
import pytest
from image_factory import write_scene

from elsd_core.io.h5 import ResultsFile, image_keys, read_features

N = 40


def count_images(path):
    """Images in the file right now, reading without taking the file lock."""
    try:
        with h5py.File(path, "r", locking=False) as f:
            return len(image_keys(f))
    except (OSError, KeyError, RuntimeError):
        return 0


@pytest.mark.slow
@pytest.mark.parametrize("kill_after", [3, 11])
def test_sigkill_then_resume(tmp_path, kill_after):
    d = tmp_path / "imgs"
    for i in range(N):
        write_scene(d / f"img_{i:03d}.png", 96, 72, seed=i)
    out = tmp_path / "out.h5"
    cmd = [
        sys.executable,
        "-m",
        "elsd_cli",
        "detect",
        str(d),
        "-o",
        str(out),
        "--batch-size",
        "1",
        "--model",
        "random:tiny",
        "--input-size",
        "128",
        "--device",
        "cpu",
        "--threshold",
        "0",
        "--max-lines",
        "20",
        "--workers",
        "1",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    try:
        while count_images(out) < kill_after:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the run made no progress"
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    # A kill between two writes leaves a file any reader opens; one during a write may leave
    # half-written metadata, which ResultsFile (what the re-run opens) recovers.
    done = sorted(ResultsFile(out).images)
    assert 0 < len(done) < N
    with h5py.File(out, "r") as f:  # a normal open: no lock or "file open" flag left behind
        assert image_keys(f) == done
        for k in done:
            assert read_features(f, k)["lines"].shape == (20, 2, 2)
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"{N - len(done)} images processed, {len(done)} already in the file, 0 failed" in r.stdout
    with h5py.File(out, "r") as f:
        assert len(image_keys(f)) == N
