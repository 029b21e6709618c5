"""`elsd synth`."""
from __future__ import annotations

from elsd_cli.errors import not_available


def synth() -> None:
    """Not available yet."""
    raise not_available("synth", "tracked in the project's issues")
