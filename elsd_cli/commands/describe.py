"""`elsd describe`."""
from __future__ import annotations

from elsd_cli.errors import not_available


def describe() -> None:
    """Not available yet."""
    raise not_available("describe", "tracked in the project's issues")
