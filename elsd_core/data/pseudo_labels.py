"""Write a Wireframe-format training set (L-CNN raw layout) of unlabeled images, labelled by
homographic adaptation (:mod:`elsd_core.data.adaptation`).

    out/images/<image>        the image as PNG, reduced so its longer side is at most max_side:
                              <name> for a .png source (a.png), else <name>.png (a.jpg.png)
    out/labels/<name>.json    {"filename", "lines", "support", "source"}, one per image
    out/train.json            every label, as [{"filename", "lines": [[x1, y1, x2, y2]]}]
    out/valid.json            [] (keep held-out images out of this folder altogether)

``<name>`` is the image key with ``/`` as ``__`` (``sub/a.jpg`` -> ``sub__a.jpg``). Names stay
unique: if two sources would get the same image file (``a.jpg`` and ``a.jpg.png``), the
one that is not a .png (or the later one) gets ``<name>~<crc32 of its key>.png``; each
label's ``filename`` names its image. Images already labelled in ``out/labels`` are
skipped, so an interrupted run resumes where it stopped; ``train.json`` is rewritten
from all labels at the end. Train on the result
with ``data.dataset=wireframe data.root=out`` (mix it with synthetic data using
``scripts/merge_wireframe.py``).
"""

from __future__ import annotations

import json
import os
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from elsd_core.data.adaptation import AdaptationConfig, homographic_adaptation
from elsd_core.data.images import ImageItem, iter_images


@dataclass
class LabelSummary:
    """What :func:`write_pseudo_labels` did."""

    labelled: int = 0
    skipped: int = 0
    lines: int = 0
    failed: list[tuple[str, str]] = field(default_factory=list)


def label_name(key: str) -> str:
    """File stem of an image key: ``"a/b.jpg"`` -> ``"a__b.jpg"``."""
    return key.replace("/", "__")


def image_filename(key: str, labels: str | Path, planned: set[str] = frozenset()) -> str:
    """File name in ``out/images`` of the image of ``key``: its label name, plus ``.png``
    unless it already ends in ``.png``; ``<name>~<crc32>.png`` when that file belongs to
    another source.

    Only one other source can want the same file: ``n[:-4]`` for ``n = "x.png"`` (whose
    name is ``n``), ``n + ".png"`` for any other ``n``. The file is taken if that source's
    label (in the folder ``labels``) already names it, or, when that source is among the
    ``planned`` label names of this run, if ``key`` is the one that is not a .png.
    """
    name = label_name(key)
    is_png = name.endswith(".png")
    preferred = name if is_png else name + ".png"
    partner = name[:-4] if is_png else preferred
    partner_label = Path(labels) / f"{partner}.json"
    taken = False
    if partner and partner != name and partner_label.is_file():
        try:
            taken = json.loads(partner_label.read_text()).get("filename") == preferred
        except (OSError, ValueError, AttributeError):
            taken = True  # unreadable: do not risk overwriting its image
    elif partner in planned and not is_png:
        taken = True
    if taken:
        return f"{name}~{zlib.crc32(key.encode()):08x}.png"
    return preferred


def _write_json(path: Path, data) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data))
    os.replace(tmp, path)  # a killed run never leaves half a label


def reduce_image(image: np.ndarray, max_side: int | None) -> np.ndarray:
    """(H, W, 3) -> the same image with its longer side at most ``max_side`` (area filter)."""
    h, w = image.shape[:2]
    if not max_side or max(h, w) <= max_side:
        return image
    s = max_side / max(h, w)
    size = (max(1, round(w * s)), max(1, round(h * s)))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)


def collect_labels(out: str | Path) -> list[dict]:
    """Every ``out/labels/*.json`` as a Wireframe raw entry, sorted by file name."""
    entries = []
    for p in sorted((Path(out) / "labels").glob("*.json")):
        d = json.loads(p.read_text())
        entries.append({"filename": d["filename"], "lines": d["lines"]})
    return entries


def write_pseudo_labels(
    detector,
    items: Sequence[ImageItem],
    out: str | Path,
    cfg: AdaptationConfig = AdaptationConfig(),
    max_side: int | None = 512,
    seed: int = 0,
    workers: int = 2,
    on_start: Callable[[int], None] | None = None,
    on_image: Callable[[str, int], None] | None = None,
    on_error: Callable[[str, str], None] | None = None,
) -> LabelSummary:
    """Pseudo-label ``items`` into the folder ``out`` (layout in the module docstring).

    Args:
        detector: a :class:`~elsd_core.inference.detector.Detector` (its threshold filters each view).
        items: images from :func:`elsd_core.data.images.list_images`.
        max_side: reduce larger images to this longer side before labelling (None: keep).
        seed: with the image key, seeds each image's homographies (order does not matter).
        on_start(n_to_label), on_image(key, n_lines), on_error(key, reason): progress hooks.
    Returns:
        a :class:`LabelSummary`; a bad image is reported through ``on_error`` and skipped.
    """
    out = Path(out)
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "labels").mkdir(exist_ok=True)
    summary = LabelSummary()
    todo = []
    planned = {label_name(it.key) for it in items}
    for it in items:
        if (out / "labels" / f"{label_name(it.key)}.json").exists():
            summary.skipped += 1
        else:
            todo.append(it)
    if on_start:
        on_start(len(todo))
    for loaded in iter_images(todo, workers=workers):
        key = loaded.item.key
        if loaded.image is None:
            summary.failed.append((key, loaded.error or "cannot decode"))
            if on_error:
                on_error(key, loaded.error or "cannot decode")
            continue
        image = reduce_image(loaded.image, max_side)
        rng = np.random.default_rng([seed, zlib.crc32(key.encode())])
        res = homographic_adaptation(detector, image, cfg, rng)
        name = label_name(key)
        filename = image_filename(key, out / "labels", planned)
        cv2.imwrite(str(out / "images" / filename), image[..., ::-1])
        _write_json(
            out / "labels" / f"{name}.json",
            {
                "filename": filename,
                "source": key,
                "lines": [[round(float(v), 2) for v in seg.reshape(4)] for seg in res["lines"]],
                "support": [round(float(v), 3) for v in res["support"]],
            },
        )
        summary.labelled += 1
        summary.lines += len(res["lines"])
        if on_image:
            on_image(key, len(res["lines"]))
    _write_json(out / "train.json", collect_labels(out))
    if not (out / "valid.json").exists():
        _write_json(out / "valid.json", [])
    return summary
