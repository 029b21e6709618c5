"""`elsd info`."""
from __future__ import annotations

from elsd_cli.errors import not_available


def info() -> None:
    """Not available yet."""
    raise not_available("info", "tracked in the project's issues")
