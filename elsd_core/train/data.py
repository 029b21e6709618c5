"""Training samples: a source of (image, lines), resized to the network input, augmented
(flips, rotations, optional curved clutter, photometric jitter), and paired with a random
homography of itself for the descriptor loss.

Sample ``i`` of epoch ``e`` depends only on (seed, e, i), so any number of DataLoader
workers or processes, and a resumed run, see the same data.
"""
from __future__ import annotations

import logging
from collections.abc import Callable, Sequence

import numpy as np
import torch

from elsd_core.data.clutter import add_clutter
from elsd_core.data.transforms import flip_rotate, photometric, resize_sample
from elsd_core.train.config import DataConfig

Source = Callable[[int], tuple[np.ndarray, np.ndarray]]  # index -> (RGB image, lines)


def synthetic_source(cfg: DataConfig, size: int, seed_offset: int = 0) -> Source:
    """Fresh synthetic scenes, one per index (the index space is unbounded)."""
    from elsd_core.data.synthetic.dataset import generate, family_of
    from elsd_core.data.synthetic.families import FAMILIES

    families = tuple(cfg.families) or tuple(FAMILIES)

    def source(i: int):
        seed = cfg.seed + seed_offset
        fam = family_of(i, seed, families)
        for attempt in range(5):  # a rare degenerate scene must not stop a long run
            s = int(np.random.default_rng([seed, i, attempt]).integers(2**63))
            try:
                d = generate(fam, size, s, cfg.effects)
                return d["image"], d["lines"]
            except Exception as exc:  # noqa: BLE001 - logged and replaced by another scene
                logging.getLogger(__name__).warning("synthetic %s scene %d failed (%s); "
                                                    "drawing another", fam, i, exc)
        raise RuntimeError(f"synthetic family {fam!r} failed 5 times at index {i}")

    return source


def annotated_source(samples: Sequence) -> Source:
    """Samples of a dataset loader (objects with ``load_image()`` and ``lines``)."""

    def source(i: int):
        s = samples[i % len(samples)]
        return s.load_image(), np.asarray(s.lines, np.float32)

    return source


class TrainSamples(torch.utils.data.Dataset):
    """Items: ``image0`` (S, S, 3) uint8, ``lines0`` (N, 2, 2) float32 in input pixels; with
    pairs also ``image1``, ``lines1`` and ``matches`` (M, 2) int64 (index in lines0, in lines1).

    ``set_epoch`` changes the data of every index (fresh synthetic scenes, new augmentations).
    """

    def __init__(self, source: Source, length: int, size: int, cfg: DataConfig,
                 augment: bool = True, pairs: bool = True, head_size: int | None = None,
                 reg_radius: int = 0, line_angles: bool = False) -> None:
        self.source, self.length, self.size, self.cfg = source, length, size, cfg
        self.augment, self.pairs, self.head_size = augment, pairs, head_size
        self.target_kw = dict(reg_radius=reg_radius, line_angles=line_angles)
        self.epoch = 0
        self.fresh_per_epoch = True

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, i: int) -> dict:
        cfg = self.cfg
        index = self.epoch * self.length + i if self.fresh_per_epoch else i
        rng = np.random.default_rng([cfg.seed, self.epoch, i, 11])
        image, lines = self.source(index)
        image, lines = resize_sample(image, np.asarray(lines, np.float32).reshape(-1, 2, 2),
                                     self.size)
        if self.augment:
            image, lines = flip_rotate(image, lines, rng, cfg.flips, cfg.rotate)
            if cfg.clutter > 0 and rng.random() < cfg.clutter:
                image, lines = add_clutter(image, lines, rng)
        item = {"image0": image, "lines0": lines}
        if self.pairs:
            from elsd_core.data.synthetic.pairs import homography_pair

            p = homography_pair(image, lines, rng)
            item.update(image1=p["image1"], lines1=p["lines1"], matches=p["matches"])
        if self.augment and cfg.photometric:
            for k in ("image0", "image1"):
                if k in item:
                    item[k] = photometric(item[k], rng)
        if self.head_size:  # targets are built in the workers, off the training process
            from elsd_core.targets import targets_for_image

            for k in ("0", "1"):
                if "lines" + k in item:
                    item["targets" + k] = targets_for_image(
                        item["lines" + k], (self.size, self.size), self.head_size,
                        **self.target_kw)
        return item


def collate(items: list[dict]) -> dict:
    """Images stacked to (B, 3, S, S) float in [0, 1]; targets batched with
    ``batch_targets``; lines and matches kept as lists of tensors."""
    out = {}
    for key in items[0]:
        values = [it[key] for it in items]
        if key.startswith("image"):
            arr = np.stack(values)
            out[key] = torch.from_numpy(arr).permute(0, 3, 1, 2).float().div_(255.0)
        elif key.startswith("targets"):
            from elsd_core.targets import batch_targets

            out[key] = batch_targets(values)
        else:
            out[key] = [torch.from_numpy(np.asarray(v)) for v in values]
    return out
