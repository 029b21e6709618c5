"""`elsd eval`."""
from __future__ import annotations

from elsd_cli.errors import not_available


def evaluate() -> None:
    """Not available yet."""
    raise not_available("eval", "tracked in the project's issues")
