"""Labelled datasets by name: the loaders that evaluation (``elsd evaluate``) and training
read them with, and where each is looked for by default."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from elsd_core.data.wireframe import DatasetError, Sample, load_wireframe
from elsd_core.data.york import load_york

DATASETS: dict[str, Callable[[str | Path, str], list[Sample]]] = {
    "wireframe": load_wireframe,
    "york": lambda root, split: load_york(root),  # YorkUrban: all images, no split
    "synthetic": load_wireframe,  # the synthetic engine writes the L-CNN raw (Wireframe) form
}
"""Dataset name -> loader ``(root, split) -> samples``."""
DEFAULT_ROOTS = {"wireframe": "data/wireframe", "york": "data/york", "synthetic": "data/synthetic"}


def load_dataset(name: str, root: str | Path, split: str = "test") -> list[Sample]:
    """Samples of a dataset by name (:data:`DATASETS`): ``wireframe`` / ``synthetic``
    (``split`` of the L-CNN raw form) or ``york`` (all images)."""
    try:
        loader = DATASETS[name]
    except KeyError:
        raise DatasetError(f"unknown dataset {name!r}; choose from {', '.join(DATASETS)}") from None
    return loader(root, split)
