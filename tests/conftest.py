"""Shared pytest fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

# Python processes the tests start (scripts/, examples/, `python -c`) import the elsd_core
# of this checkout, not that of another one an editable install may point at.
_ROOT = str(Path(__file__).resolve().parents[1])
_PATH = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
os.environ["PYTHONPATH"] = os.pathsep.join([_ROOT] + _PATH)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)
