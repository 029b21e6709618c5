"""`elsd detect`."""
from __future__ import annotations

from elsd_cli.errors import not_available


def detect() -> None:
    """Not available yet."""
    raise not_available("detect", "tracked in the project's issues")
