"""Training samples: a source of (image, lines), resized to the network input (or cropped
at the inference scale), augmented
(flips, rotations, optional curved clutter, photometric jitter), and paired with a random
homography of itself for the descriptor loss.

Sample ``i`` of epoch ``e`` depends only on (seed, e, i), so any number of DataLoader
workers or processes, and a resumed run, see the same data. :func:`build_datasets` and
:func:`validation_samples` turn a ``TrainConfig`` into the training items and the
validation images (synthetic scenes, Wireframe-form or YorkUrban folders, a held-out
subset, a second source mixed in).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch

from elsd_core.data.clutter import add_clutter
from elsd_core.data.transforms import flip_rotate, photometric, random_crop, resize_longer_side, resize_sample
from elsd_core.train.config import DataConfig, TrainConfig

Source = Callable[[int], tuple[np.ndarray, np.ndarray]]  # index -> (RGB image, lines)


def synthetic_source(cfg: DataConfig, size: int, seed_offset: int = 0) -> Source:
    """Fresh synthetic scenes, one per index (the index space is unbounded)."""
    from elsd_core.data.synthetic.dataset import family_of, generate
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
            except Exception as exc:
                logging.getLogger(__name__).warning("synthetic %s scene %d failed (%s); drawing another", fam, i, exc)
        raise RuntimeError(f"synthetic family {fam!r} failed 5 times at index {i}")

    return source


def annotated_source(samples: Sequence) -> Source:
    """Samples of a dataset loader (objects with ``load_image()`` and ``lines``)."""

    def source(i: int):
        s = samples[i % len(samples)]
        return s.load_image(), np.asarray(s.lines, np.float32)

    return source


def photo_source(root: str) -> Source:
    """The images under ``root`` (recursively), without lines: ``source(i)`` reads photo
    ``i % n`` and returns it with (0, 2, 2) lines."""
    from elsd_core.data.images import list_images, load_image

    items = list_images([root], recursive=True)
    if not items:
        raise ValueError(f"no images in {root} (data.unlabelled_root)")
    empty = np.zeros((0, 2, 2), np.float32)

    def source(i: int):
        return load_image(items[i % len(items)].path), empty

    return source


class TrainSamples(torch.utils.data.Dataset):
    """Items: ``image0`` (S, S, 3) uint8, ``lines0`` (N, 2, 2) float32 in input pixels; with
    pairs also ``image1``, ``lines1`` and ``matches`` (M, 2) int64 (index in lines0, in lines1).

    S is ``size``: the whole image squashed to S x S, or, with ``scale_to``, a random S x S
    crop of the image resized so that its longer side is ``scale_to`` (the inference scale
    of a ``keep_aspect`` model). ``mix = (source, n)`` appends ``n`` items per epoch drawn
    from a second source (fresh indices every epoch), e.g. synthetic scenes beside a few
    dozen real photos. ``unlabelled = (source, n)`` appends ``n`` more from photos without
    lines (no clutter; ``labelled`` False), for the consistency loss on their pairs.
    Every item has ``labelled`` (bool), and with pairs ``H`` (3, 3), image 0 -> image 1.

    ``set_epoch`` changes the data of every index (fresh synthetic scenes, new augmentations).
    """

    def __init__(
        self,
        source: Source,
        length: int,
        size: int,
        cfg: DataConfig,
        augment: bool = True,
        pairs: bool = True,
        head_size: int | None = None,
        reg_radius: int = 0,
        line_angles: bool = False,
        scale_to: int = 0,
        mix: tuple[Source, int] | None = None,
        unlabelled: tuple[Source, int] | None = None,
    ) -> None:
        self.source, self.length, self.size, self.cfg = source, length, size, cfg
        self.augment, self.pairs, self.head_size = augment, pairs, head_size
        self.target_kw = dict(reg_radius=reg_radius, line_angles=line_angles)
        self.scale_to, self.mix, self.unlabelled = scale_to, mix, unlabelled
        self.epoch = 0
        self.fresh_per_epoch = True

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def _n_mix(self) -> int:
        return self.mix[1] if self.mix else 0

    def __len__(self) -> int:
        return self.length + self._n_mix() + (self.unlabelled[1] if self.unlabelled else 0)

    def _load(self, i: int) -> tuple[np.ndarray, np.ndarray, bool]:
        """Raw (image, lines, labelled) of item ``i``: the main source, then the mix
        source, then the unlabelled photos."""
        if i >= self.length + self._n_mix():
            source, n = self.unlabelled
            return (*source(self.epoch * n + i - self.length - self._n_mix()), False)
        if i >= self.length:
            source, n = self.mix
            image, lines = source(self.epoch * n + i - self.length)
        else:
            image, lines = self.source(self.epoch * self.length + i if self.fresh_per_epoch else i)
        return image, np.asarray(lines, np.float32).reshape(-1, 2, 2), True

    def __getitem__(self, i: int) -> dict:
        cfg = self.cfg
        rng = np.random.default_rng([cfg.seed, self.epoch, i, 11])
        image, lines, labelled = self._load(i)
        if self.scale_to:
            image, lines = resize_longer_side(image, lines, self.scale_to)
            image, lines = random_crop(image, lines, self.size, rng if self.augment else None)
        else:
            image, lines = resize_sample(image, lines, self.size)
        if self.augment:
            image, lines = flip_rotate(image, lines, rng, cfg.flips, cfg.rotate)
            if labelled and cfg.clutter > 0 and rng.random() < cfg.clutter:
                image, lines = add_clutter(image, lines, rng)
        item = {"image0": image, "lines0": lines, "labelled": labelled}
        if self.pairs:
            from elsd_core.data.synthetic.pairs import homography_pair

            p = homography_pair(image, lines, rng)
            item.update(image1=p["image1"], lines1=p["lines1"], matches=p["matches"], H=p["H"].astype(np.float32))
        if self.augment and cfg.photometric:
            for k in ("image0", "image1"):
                if k in item:
                    item[k] = photometric(item[k], rng)
        if self.head_size:  # targets are built in the workers, off the training process
            from elsd_core.train.targets import targets_for_image

            for k in ("0", "1"):
                if "lines" + k in item:
                    item["targets" + k] = targets_for_image(
                        item["lines" + k], (self.size, self.size), self.head_size, **self.target_kw
                    )
        return item


def collate(items: list[dict]) -> dict:
    """Images stacked to (B, 3, S, S) float in [0, 1]; targets batched with
    ``batch_targets``; ``labelled`` (B,) bool and ``H`` (B, 3, 3) stacked; lines and
    matches kept as lists of tensors."""
    out = {}
    for key in items[0]:
        values = [it[key] for it in items]
        if key in ("labelled", "H"):
            out[key] = torch.from_numpy(np.stack(values))
        elif key.startswith("image"):
            arr = np.stack(values)
            out[key] = torch.from_numpy(arr).permute(0, 3, 1, 2).float().div_(255.0)
        elif key.startswith("targets"):
            from elsd_core.train.targets import batch_targets

            out[key] = batch_targets(values)
        else:
            out[key] = [torch.from_numpy(np.asarray(v)) for v in values]
    return out


DATASETS = ("synthetic", "wireframe", "york")


def _annotated_samples(name: str, root: str, split: str, key: str = "data.root") -> list:
    """Samples of a labelled dataset folder (``split`` for the Wireframe form).

    Raises:
        ValueError: one line that starts with ``key``, the setting that named ``root``.
    """
    from elsd_core.data.registry import load_dataset
    from elsd_core.data.wireframe import DatasetError
    from elsd_core.data.york import load_york

    if name not in DATASETS[1:]:
        raise ValueError(
            f"unknown training dataset {name!r}: use {', '.join(DATASETS)} "
            f"(wireframe: any folder in the Wireframe L-CNN or HAWP json form, "
            f"such as `elsd synth wireframe` output; york: YorkUrban's own layout)"
        )
    if not root:
        raise ValueError(f"{key}: the {name} dataset needs a folder: set {key}")
    try:
        return load_york(root) if name == "york" else load_dataset("wireframe", root, split)
    except DatasetError as e:
        raise ValueError(f"{key}: {e}") from None


def _stem(sample) -> str:
    return Path(sample.key).stem


def _source(
    cfg: TrainConfig, name: str, root: str, seed_offset: int = 0, shuffle: bool = False, key: str = "data.root"
):
    """(source, number of distinct items or None for an unbounded synthetic source).
    ``shuffle``: a fixed random order of the samples (for the mix source, which is read
    in consecutive windows of ``mix_length`` items, so that each window mixes all kinds)."""
    if name == "synthetic":
        return synthetic_source(cfg.data, cfg.model.input_size, seed_offset), None
    samples = [s for s in _annotated_samples(name, root, "train", key) if _stem(s) not in set(cfg.data.holdout)]
    if not samples:
        raise ValueError(f"no training images left in {root} after data.holdout")
    if shuffle:
        order = np.random.default_rng([cfg.data.seed, seed_offset]).permutation(len(samples))
        samples = [samples[i] for i in order]
    return annotated_source(samples), len(samples)


def validation_samples(cfg: TrainConfig) -> tuple[Callable, int]:
    """(source, n): the validation images, ``source(i) -> (RGB image, lines in its
    pixels)``, chosen by ``data.val_dataset`` / ``val_root`` / ``holdout`` (DataConfig)."""
    d = cfg.data
    name, root = d.val_dataset or d.dataset, d.val_root or d.root
    key = "data.val_root" if d.val_root else "data.root"
    if name == "synthetic":
        return synthetic_source(d, cfg.model.input_size, seed_offset=1_000_003), d.val_length
    same = (name, root) == (d.dataset, d.root) or (name, root) == (d.mix_dataset, d.mix_root)
    if same and d.holdout:
        held = set(d.holdout)
        samples = [s for s in _annotated_samples(name, root, "train", key) if _stem(s) in held]
        missing = held - {_stem(s) for s in samples}
        if missing:
            raise ValueError(f"data.holdout names not in {root}: {', '.join(sorted(missing))}")
    elif same and name == "york":
        raise ValueError(
            "YorkUrban has no validation split: name the validation images in "
            "data.holdout, or validate on another set (data.val_dataset)"
        )
    else:
        samples = _annotated_samples(name, root, "test", key)
    samples = samples[: d.val_length]
    if not samples:
        raise ValueError(f"no validation images in {root}")
    return annotated_source(samples), len(samples)


def _unlabelled(cfg: TrainConfig) -> tuple[Source, int] | None:
    """(photo source, items per epoch) of ``data.unlabelled_root``, or None."""
    d = cfg.data
    if not d.unlabelled_root:
        return None
    if d.unlabelled_length <= 0:
        raise ValueError("data.unlabelled_root needs data.unlabelled_length > 0 (items per epoch)")
    consistency = d.pairs and cfg.model.descriptor and cfg.loss.w_consistency > 0
    distill = bool(cfg.distill_from) and cfg.loss.w_distill > 0
    if not (consistency or distill):
        raise ValueError(
            "unlabelled photos are only used by the consistency loss (set "
            "data.pairs=true and loss.w_consistency > 0) or by distillation "
            "(set distill_from and loss.w_distill > 0)"
        )
    return photo_source(d.unlabelled_root), d.unlabelled_length


def build_datasets(cfg: TrainConfig) -> TrainSamples:
    """The training samples for ``cfg.data`` (validation: :func:`validation_samples`)."""
    d, m = cfg.data, cfg.model
    pairs = d.pairs and m.descriptor
    size = d.crop or m.input_size
    head = size * 2 // m.feature_stride
    if d.crop and m.length_norm != head:
        raise ValueError(
            f"data.crop={d.crop} trains lengths in units of the crop's head side: "
            f"set model.length_norm={head} (and model.keep_aspect=true to infer "
            f"at the training scale)"
        )
    source, n = _source(cfg, d.dataset, d.root)
    mix = None
    if d.mix_dataset:
        if d.mix_length <= 0:
            raise ValueError("data.mix_dataset needs data.mix_length > 0 (items per epoch)")
        mix = (
            _source(cfg, d.mix_dataset, d.mix_root, seed_offset=2_000_003, shuffle=True, key="data.mix_root")[0],
            d.mix_length,
        )
    length = d.train_length if n is None else n * max(d.repeat, 1)
    train = TrainSamples(
        source,
        length,
        size,
        d,
        True,
        pairs,
        head,
        reg_radius=cfg.loss.reg_radius,
        line_angles=cfg.loss.w_angle_line > 0,
        scale_to=m.input_size if d.crop else 0,
        mix=mix,
        unlabelled=_unlabelled(cfg),
    )
    train.fresh_per_epoch = n is None
    return train
