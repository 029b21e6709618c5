"""The CLI's OpenMP defaults for shared machines (elsd_cli/app.py::_thread_defaults)."""

import subprocess
import sys

import pytest

from elsd_cli import app as cli_app


@pytest.fixture
def clean_env(monkeypatch):
    for k in cli_app.OMP_VARIABLES:
        monkeypatch.delenv(k, raising=False)
    return monkeypatch


def test_cli_waits_passively_unless_the_user_chose(clean_env):
    cli_app._thread_defaults()
    import os

    assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE"
    clean_env.delenv("OMP_WAIT_POLICY")
    clean_env.setenv("GOMP_SPINCOUNT", "5000")
    cli_app._thread_defaults()
    assert "OMP_WAIT_POLICY" not in os.environ  # a user's OpenMP setting wins


def test_the_setting_reaches_torch_in_a_real_cli_process():
    # The variable must be set before torch (and its OpenMP runtime) is imported.
    code = (
        "import os, sys; [os.environ.pop(k, None) for k in ('OMP_WAIT_POLICY', 'GOMP_SPINCOUNT', "
        "'OMP_NUM_THREADS')]; sys.argv = ['elsd', '--help']\n"
        "from elsd_cli.app import main\n"
        "try:\n    main()\nexcept SystemExit:\n    pass\n"
        "assert 'torch' not in sys.modules, 'torch imported before the CLI ran'\n"
        "print(os.environ.get('OMP_WAIT_POLICY'))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "PASSIVE"
