"""Training configuration: frozen dataclasses loaded from YAML presets or files, with
``key=value`` overrides (dotted keys for nested fields). Unknown keys are errors."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from elsd_core.model.config import ModelConfig, from_dict, preset, to_dict
from elsd_core.train.losses import LossConfig

PRESET_DIR = Path(__file__).resolve().parent.parent / "presets"


@dataclass(frozen=True)
class DataConfig:
    """Where training images and lines come from, and how they are augmented."""

    # synthetic (on the fly) | wireframe (L-CNN raw or HAWP json, also any `elsd synth
    # wireframe` output) | york (YorkUrban's own NAME/NAME.jpg + NAMELinesAndVP.mat layout)
    dataset: str = "synthetic"
    root: str = ""  # data root for wireframe / york
    train_length: int = 2000  # samples per epoch (synthetic: fresh scenes every epoch)
    val_length: int = 64  # at most this many validation images (synthetic: another seed)
    repeat: int = 1  # wireframe / york: each training image this many times per epoch
    # Image names (file stems, e.g. P1080091) kept out of training; when validation uses
    # the training dataset itself, they are its validation images.
    holdout: tuple[str, ...] = ()
    val_dataset: str = ""  # validate on this dataset (york | wireframe | synthetic); "" = dataset
    val_root: str = ""  # its folder; "" = root
    # A second training source mixed into every epoch (synthetic | wireframe | york): e.g.
    # synthetic scenes beside a few dozen labelled photos, so that they are not overfitted.
    mix_dataset: str = ""
    mix_root: str = ""
    mix_length: int = 0  # items per epoch from it
    # Photos without labels (a folder of images, read recursively) for the cross-view
    # consistency loss (loss.w_consistency): each item is a pair of random homographic
    # views of one photo, cropped and augmented like the labelled items; no detector loss.
    unlabelled_root: str = ""
    unlabelled_length: int = 0  # items per epoch from it
    # > 0: train on random crop x crop windows of each image resized so that its longer
    # side is model.input_size (aspect kept), the scale a keep_aspect model sees at
    # inference. Needs model.length_norm = the crop's head side (crop * 2 / feature_stride).
    crop: int = 0
    families: tuple[str, ...] = ()  # synthetic scene families; () = all
    effects: float = 1.0  # synthetic camera degradations, 0..1
    flips: bool = True  # random horizontal / vertical flips
    rotate: bool = True  # random 90-degree rotations
    photometric: bool = True  # brightness / contrast / noise jitter
    clutter: float = 0.0  # probability of curved clutter per image (elsd_core.data.clutter)
    pairs: bool = True  # make homography pairs (needed for the descriptor loss)
    workers: int = 2  # DataLoader worker processes (0 = in the main process)
    seed: int = 0


@dataclass(frozen=True)
class OptimConfig:
    """Adam with step decay (paper Sec. 4.1)."""

    lr: float = 1e-3
    weight_decay: float = 1e-5
    batch_size: int = 16  # per process; the effective batch is batch_size x world size
    epochs: int = 170
    milestones: tuple[int, ...] = (100, 150)  # epochs where lr is divided by 1 / gamma
    gamma: float = 0.1
    grad_clip: float = 0.0  # 0 = off


@dataclass(frozen=True)
class TrainConfig:
    """Everything one training run needs; stored in the run folder and every checkpoint."""

    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    descriptor_from_epoch: int = 0  # joint training starts here (detector alone before)
    init_from: str = ""  # start from this checkpoint's weights (not its training state)
    init_skip: tuple[str, ...] = ()  # parameter-name prefixes left freshly initialised
    # M-LSD's public PyTorch weights (a .pth) for an mbv2 backbone's encoder and decoder;
    # the heads and the descriptor branch start fresh (ignored with init_from or a resume).
    init_backbone: str = ""
    # A trained checkpoint whose detector maps the network learns too (loss.w_distill;
    # same input and angle encoding): a cheaper network learning a costlier one's lines.
    distill_from: str = ""
    # all | heads (the backbone frozen: heads and descriptor branch train) | descriptor
    # (backbone and detector heads frozen)
    train_parts: str = "all"
    dynamic_max_distance: float = 10.0  # squared endpoint distance (128 frame) to a GT line
    val_every: int = 1  # epochs between validations (0 = never)
    # Validate with the gradient refinement of the lines (elsd_core.inference.refine, the model's
    # RefineConfig), as a shipped model decodes; best.pt is then the best refined sAP^10.
    val_refine: bool = False
    log_every: int = 10  # steps between JSONL log lines
    channels_last: bool = False
    seed: int = 0


def _parse_value(text: str) -> Any:
    return yaml.safe_load(text)


def _set_dotted(data: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    node = data
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ValueError(f"override {key!r}: {p!r} is not a section")
    node[parts[-1]] = value


def list_presets() -> list[str]:
    """Names of the shipped training presets."""
    return sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))


def load_train_config(source: str | Path | None = None, overrides: list[str] = ()) -> TrainConfig:
    """A TrainConfig from a preset name or YAML file, then ``key=value`` overrides.

    A YAML ``model`` section may name ``preset: <model preset>``; its other keys replace
    fields of that preset. Raises ValueError (one line) for unknown keys or bad values.
    """
    data: dict = {}
    if source:
        path = Path(source)
        if not path.is_file():
            path = PRESET_DIR / f"{source}.yaml"
        if not path.is_file():
            raise ValueError(f"no config file or preset {str(source)!r} (presets: {', '.join(list_presets())})")
        data = yaml.safe_load(path.read_text()) or {}
        if not isinstance(data, dict):
            raise ValueError(f"{path}: a config file must hold a mapping")
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r} is not key=value")
        key, value = item.split("=", 1)
        _set_dotted(data, key.strip(), _parse_value(value))
    return config_from_dict(data)


def config_from_dict(data: dict) -> TrainConfig:
    """Plain data (YAML, checkpoint) -> TrainConfig, resolving ``model.preset``."""
    data = dict(data)
    model = dict(data.pop("model", {}) or {})
    name = model.pop("preset", None)
    base = to_dict(preset(name)) if name else to_dict(ModelConfig())
    for k, v in model.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            base[k] = {**base[k], **v}
        else:
            base[k] = v
    data["model"] = base
    try:
        return from_dict(TrainConfig, data)
    except (TypeError, KeyError) as exc:
        raise ValueError(f"bad config: {exc}") from None


def save_train_config(config: TrainConfig, path: str | Path) -> None:
    """Write the resolved config as YAML (loadable by ``load_train_config``)."""
    Path(path).write_text(yaml.safe_dump(_plain(to_dict(config)), sort_keys=False))


def _plain(x):
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x
