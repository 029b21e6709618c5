"""Detector's OpenMP settings (elsd_core.threads): passive waiting for torch's import,
the user's environment unchanged."""

import os
import subprocess
import sys

import pytest

from elsd_core import threads

# Records what the environment said (Python's and the C library's) when torch was imported.
_SPY = """
import ctypes, os, sys
for k in ('OMP_WAIT_POLICY', 'GOMP_SPINCOUNT', 'OMP_NUM_THREADS'):
    os.environ.pop(k, None)
os.environ.update({user})
getenv = ctypes.CDLL(None).getenv
getenv.restype = ctypes.c_char_p
seen = {{}}
class Spy:
    def find_spec(self, name, path=None, target=None):
        if name == 'torch' and 'torch' not in seen:
            seen['torch'] = getenv(b'OMP_WAIT_POLICY')
        return None
sys.meta_path.insert(0, Spy())
import cv2  # noqa: F401 (OpenCV's loader sets LD_LIBRARY_PATH itself)
before = dict(os.environ)
from elsd_core import Detector
det = Detector.random('tiny')
assert dict(os.environ) == before, 'os.environ changed'
assert getenv(b'OMP_WAIT_POLICY') == before.get('OMP_WAIT_POLICY', '').encode() or \\
    (getenv(b'OMP_WAIT_POLICY') is None and 'OMP_WAIT_POLICY' not in before)
print(seen['torch'], det.thread_policy['source'], det.thread_policy['wait_policy'])
"""


def _run(user: dict) -> list[str]:
    r = subprocess.run([sys.executable, "-c", _SPY.format(user=user)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout.split()


def test_detector_loads_torch_with_passive_waiting_and_leaves_the_environment():
    assert _run({}) == ["b'PASSIVE'", "elsd", "PASSIVE"]


def test_a_users_openmp_setting_wins():
    assert _run({"GOMP_SPINCOUNT": "1000"}) == ["None", "user", "None"]
    assert _run({"OMP_WAIT_POLICY": "ACTIVE"}) == ["b'ACTIVE'", "user", "ACTIVE"]


def test_thread_defaults(monkeypatch):
    for k in threads.OMP_VARIABLES:
        monkeypatch.delenv(k, raising=False)
    assert threads.thread_defaults() == {"OMP_WAIT_POLICY": "PASSIVE"}
    assert threads.thread_defaults({"OMP_NUM_THREADS": "1"}) == {}
    with threads.thread_defaults_set() as values:
        import os

        assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE" and values == threads.DEFAULTS
    assert "OMP_WAIT_POLICY" not in os.environ


def test_torch_imported_first_is_reported():
    code = (
        "import torch, elsd_core.threads as t\n"
        "from elsd_core import Detector\n"
        "print(Detector.random('tiny').thread_policy['source'])"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "before elsd"


def test_unknown_attribute():
    with pytest.raises(AttributeError):
        threads.nothing  # noqa: B018


def test_spin_waiting_only_when_asked():
    assert threads.spin_waiting({}) is False
    assert threads.spin_waiting({"OMP_WAIT_POLICY": "PASSIVE"}) is False
    assert threads.spin_waiting({"OMP_WAIT_POLICY": "active"}) is True


def test_default_threads_without_torch():
    code = (
        "import os, sys\nfrom elsd_core import threads\n"
        "print(threads.default_threads(), threads.physical_cores(), 'torch' in sys.modules)\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 0, r.stderr
    n, cores, torch_loaded = r.stdout.split()
    assert int(n) == int(cores) >= 1 and torch_loaded == "False"
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env={**env, "OMP_NUM_THREADS": "3"}
    )
    assert r.stdout.split()[0] == "3"
