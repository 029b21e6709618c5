"""`elsd train`."""
from __future__ import annotations

from elsd_cli.errors import not_available


def train() -> None:
    """Not available yet."""
    raise not_available("train", "tracked in the project's issues")
