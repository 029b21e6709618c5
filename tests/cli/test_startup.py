"""What a start of `elsd` imports: help, version and a command's help load no model code."""

import subprocess
import sys

import pytest

HEAVY = ("torch", "cv2", "h5py", "numba", "ray", "numpy", "onnxruntime")

_RUN = (
    "import sys\nsys.argv = ['elsd'] + sys.argv[1:]\n"
    "from elsd_cli.app import main\n"
    "try:\n    main()\nexcept SystemExit:\n    pass\n"
    "print('LOADED', ' '.join(m for m in {heavy!r} if m in sys.modules))\n"
)


@pytest.mark.parametrize("args", [["--help"], ["--version"], ["detect", "--help"]])
def test_help_and_version_import_no_model_code(args):
    code = _RUN.format(heavy=HEAVY)
    r = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    loaded = r.stdout.strip().splitlines()[-1]
    assert loaded == "LOADED", loaded
