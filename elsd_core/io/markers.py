"""Completeness markers of results-file groups: the dataset written last, so that a group
holding it is complete (docs/conventions.md)."""

from __future__ import annotations

IMAGE_MARKER = "lines"
"""Marker of an image group."""
PAIR_MARKER = "matches0"
"""Marker of a pair group."""
