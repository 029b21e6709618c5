"""`elsd match`."""
from __future__ import annotations

from elsd_cli.errors import not_available


def match() -> None:
    """Not available yet."""
    raise not_available("match", "tracked in the project's issues")
