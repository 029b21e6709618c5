"""YorkUrban (Denis et al. 2008): 102 images, all used as a test set.

Original release: one folder per image, ``P1020171/P1020171.jpg`` and
``P1020171/P1020171LinesAndVP.mat`` (MATLAB v5) holding ``lines``, a (2N, 2) array whose
rows 2k and 2k+1 are the endpoints (x, y) of segment k, in pixels (kept as stored).
HAWP form: ``test.json`` (``filename, height, width, lines, junc``) beside ``images/``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from elsd_core.data.wireframe import DatasetError, Sample, load_wireframe

MAT_SUFFIX = "LinesAndVP.mat"


def read_york_mat(path: str | Path) -> np.ndarray:
    """GT segments of one ``*LinesAndVP.mat`` file -> (N, 2, 2) float32 xy."""
    from scipy.io import loadmat

    try:
        mat = loadmat(str(path))
    except Exception as e:  # scipy raises several types for bad files
        raise DatasetError(f"cannot read {path}: {e}") from None
    if "lines" not in mat:
        raise DatasetError(f"{path} has no 'lines' variable")
    lines = np.asarray(mat["lines"], np.float32)
    if lines.size == 0:
        return np.zeros((0, 2, 2), np.float32)
    if lines.ndim != 2 or lines.shape[1] != 2 or len(lines) % 2:
        raise DatasetError(f"{path}: 'lines' must be (2N, 2), got {lines.shape}")
    return lines.reshape(-1, 2, 2)


def load_york(root: str | Path) -> list[Sample]:
    """Samples of YorkUrban, original folder layout or HAWP ``test.json`` form.

    Args:
        root: the folder holding the per-image folders (or ``test.json`` + ``images/``).
    Returns:
        list of :class:`Sample`, sorted by image name for the original layout.
    Raises:
        DatasetError: one-line message naming the files that were expected.
    """
    root = Path(root)
    if not root.exists():
        raise DatasetError(f"data root {root} does not exist")
    if (root / "test.json").is_file() or root.is_file():
        return load_wireframe(root, "test")
    samples = []
    for d in sorted(p for p in root.iterdir() if p.is_dir()):
        mat = d / f"{d.name}{MAT_SUFFIX}"
        if not mat.is_file():
            continue
        image = d / f"{d.name}.jpg"
        if not image.is_file():
            image = next((p for p in sorted(d.glob(f"{d.name}.*")) if p.suffix != ".mat"), image)
        samples.append(Sample(image.relative_to(root).as_posix(), image, read_york_mat(mat)))
    if not samples:
        raise DatasetError(
            f"no YorkUrban data in {root}: expected NAME/NAME.jpg with "
            f"NAME/NAME{MAT_SUFFIX} folders (original release) or test.json + images/ (HAWP form)"
        )
    return samples
