"""Configs as frozen dataclasses, with commented defaults, and the named model presets.

A checkpoint stores ``dataclasses.asdict(config)``; ``from_dict`` rebuilds the config and
rejects unknown keys, so a model is rebuilt from its checkpoint alone.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, TypeVar

T = TypeVar("T")

# ImageNet statistics: images enter the network as RGB in [0, 1] and are standardised
# inside it, ``(rgb - MEAN) / STD`` (here, not in elsd_core.model.elsd, so that the
# torch-free input preparation reads them without importing torch).
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class LinePoolingConfig:
    """Line pooling (paper Sec. 3.4): a rotated RoI along each segment, sampled bilinearly
    from the dense descriptor map into C x H' x W', then a 1 x W' depth-wise convolution,
    a stride-S max pooling along the segment, a fully connected layer and L2 norm."""

    samples_along: int = 16  # H': samples along the segment, from one endpoint to the other
    samples_across: int = 5  # W': samples across the segment
    width: float = 4.0  # RoI width in head-map pixels (the receptive field across the line)
    pool_stride: int = 4  # S: max-pooling stride along the segment (H' / S bins remain)


@dataclass(frozen=True)
class RefineConfig:
    """Refinement of decoded segments against the image gradient (``elsd_core.inference.refine``):
    position and angle, then endpoints, in original image pixels."""

    enabled: bool = False  # off for models packaged before it existed; on in the default
    samples: int = 16  # points along a segment that look for the edge across it
    radius: float = 3.0  # px: how far across the segment they look
    radius_step: float = 0.5  # px between the offsets they try
    radius_later: float = 0.0  # px: the radius in passes after the first, on segments already placed (0: radius)
    max_turn_deg: float = 5.0  # refits that turn a segment more than this are discarded
    extend: float = 0.6  # endpoints search +-extend x length along the line ...
    min_extend: float = 6.0  # ... and at least this many px
    end_samples: int = 96  # samples of that search, spread over its whole range
    support: float = 0.5  # a sample supports the line at >= support x the interior median
    gap: int = 3  # an endpoint stops before this many unsupported samples in a row
    align_deg: float = 0.0  # a sample supports it only if its gradient is within this angle of the normal (0: any)
    band: float = 0.0  # px: endpoint samples take the strongest response within +-band
    passes: int = 1  # position + endpoint rounds
    settle: float = 1.0  # a segment that moved less than this many endpoint-search steps in a round is done
    # Step 4, the score of each refined segment: the network's score x (the share of
    # score_samples points along its inner 90 % whose gradient is within score_align_deg of
    # the normal with a normal component above score_gradient) ** score_power (0: kept).
    score_power: float = 0.0
    score_samples: int = 32
    score_gradient: float = 48.0  # 3x3 Sobel units of 8-bit grey: a sharp step of 12 levels
    score_align_deg: float = 22.5  # LSD's angle tolerance
    min_score: float = 0.0  # refined segments scored below this are dropped
    # Step 5, a-contrario validation (LSD's test, without its number of tests): of n points
    # along a segment of L px (n = 0.9 L, the share measured at score_samples points), the
    # k whose gradient is within nfa_align_deg of the normal with a normal component above
    # nfa_gradient must be unlikely by chance: P[Binomial(n, nfa_align_deg / 180) >= k]
    # < 10 ** -nfa_log_p, else the segment is dropped (0: off).
    nfa_log_p: float = 0.0
    nfa_align_deg: float = 11.25
    nfa_gradient: float = 64.0
    # Contrast-adaptive tests (0: off): steps 4 and 5 use min(score_gradient or
    # nfa_gradient, gradient_contrast x the image's gradient_percentile-th percentile of
    # the gradient magnitude |d/dx| + |d/dy|), so that a dim or low-contrast image keeps
    # its faint structure while a sharp one keeps the fixed thresholds.
    gradient_contrast: float = 0.0
    gradient_percentile: float = 90.0
    max_side: int = 640  # px: larger images are refined reduced to this longer side (0: never)
    duplicate_distance: float = 4.0  # px: drop a refined segment this close to a better one
    merge_gap: float = 0.0  # px: merge collinear pieces this far apart (elsd_core.inference.collinear; 0: off)
    merge_angle_deg: float = 2.0  # ... parallel within this many degrees
    merge_distance: float = 1.5  # px: ... each one's endpoints this close to the other's line
    merge_support: float = 0.7  # ... and this fraction of the gap supported by the gradient


@dataclass(frozen=True)
class DecodeConfig:
    """Dense maps -> segments (paper Sec. 3.3, Eq. 3), then optional refinement."""

    threshold: float = 0.1  # minimum NCS score P = P_mid * P_cen ** centerness_power
    max_lines: int = 1000  # top-K candidates per image (sAP caps at 1000 too)
    nms_kernel: int = 3  # max-pooling window of the midpoint NMS
    centerness_power: float = 0.5  # exponent of the centerness in NCS; 0 disables NCS
    min_length: float = 1.0  # drop segments shorter than this, in head-map pixels
    # Line NMS (before top-K, in head-map pixels): drop a pixel's segment when a
    # better-scored 8-neighbour's segment is parallel to it (within line_nms_angle degrees)
    # and that neighbour's midpoint lies within line_nms of its line; 0 disables it.
    line_nms: float = 0.0
    line_nms_angle: float = 10.0
    # Test-time flip (elsd_core.inference.flip): also decode the image mirrored left-right
    # and fuse both sets, pairing segments whose endpoints lie within flip_distance head-map
    # pixels; twice the network's time.
    flip: bool = False
    flip_distance: float = 4.0
    refine: RefineConfig = field(default_factory=RefineConfig)


def override_decoding(
    cfg: DecodeConfig,
    threshold: float | None = None,
    max_lines: int | None = None,
    refine: bool | None = None,
    flip: bool | None = None,
) -> DecodeConfig:
    """``cfg`` with the given (non-None) settings replaced."""
    if threshold is not None:
        cfg = dataclasses.replace(cfg, threshold=threshold)
    if max_lines is not None:
        cfg = dataclasses.replace(cfg, max_lines=max_lines)
    if refine is not None:
        cfg = dataclasses.replace(cfg, refine=dataclasses.replace(cfg.refine, enabled=refine))
    if flip is not None:
        cfg = dataclasses.replace(cfg, flip=flip)
    return cfg


@dataclass(frozen=True)
class ModelConfig:
    """The ELSD network. ``backbone`` selects the encoder-decoder; every other field
    shapes the heads. Head maps are at ``input_size * 2 / feature_stride``."""

    name: str = "res34"
    backbone: str = "resnet34"  # "resnet34" | "hourglass" | "tiny" | "mbv2"
    # Network input side: images are resized to input_size x input_size, or, with
    # keep_aspect, so that their longer side is input_size (network_input_shape).
    input_size: int = 512
    keep_aspect: bool = False
    # Head pixels per unit of the length map (the length target is rho / length_norm);
    # 0 = the longer side of the head map, which is what models trained on whole images
    # at one square size learnt. Crop training (data.crop) fixes it to the crop's head side.
    length_norm: float = 0.0
    feature_stride: int = 4  # stride of the shared feature (4, or 2 for the lite preset)
    feature_channels: int = 128  # channels of the shared feature
    head_channels: int = 128  # channels inside the detector heads
    deformable: bool = True  # deformable first convolution in the localization heads
    # How the geometry head encodes theta: "direct" = sigmoid(x) = theta / pi (the paper);
    # "doubled" = the vector (cos 2 theta, sin 2 theta), continuous across theta = 0 = pi.
    angle_encoding: str = "direct"
    descriptor: bool = True  # build the descriptor branch
    descriptor_map_channels: int = 128  # channels of the dense descriptor map
    descriptor_dim: int = 64  # d: final descriptor length
    pooling: LinePoolingConfig = field(default_factory=LinePoolingConfig)
    # Backbone widths. resnet34: unused. hourglass: stacks and depth. tiny: stage widths.
    hourglass_stacks: int = 2
    hourglass_depth: int = 4
    tiny_widths: tuple[int, ...] = (16, 32, 64, 96)
    # mbv2: append the M-LSD decoder's 16 output maps (line centres, displacements to the
    # endpoints, ...) to its 64 feature channels (feature_channels 80 keeps them as they are).
    mlsd_maps: bool = False
    # Detector maps: "elsd" (the paper's midpoint, centerness, geometry and offset heads)
    # or "tripoints" (M-LSD's centre and endpoint-displacement maps read as ELSD's maps,
    # elsd_core.model.tripoints; needs mbv2 with mlsd_maps and feature_channels 80, and
    # decoding without centerness).
    detector_heads: str = "elsd"
    decode: DecodeConfig = field(default_factory=DecodeConfig)

    @property
    def head_size(self) -> int:
        """Side of the square head maps."""
        return self.input_size * 2 // self.feature_stride

    def input_shape(self, width: int, height: int) -> tuple[int, int]:
        """Network input (W, H) for an image of ``width`` x ``height``: see
        :func:`network_input_shape`."""
        return network_input_shape(width, height, self.input_size, self.keep_aspect)


ARCHITECTURE_FREE_FIELDS = ("name", "input_size", "keep_aspect", "length_norm", "decode")


def same_architecture(a: ModelConfig, b: ModelConfig) -> bool:
    """True when ``a`` and ``b`` build networks with the same weights (they may differ in
    input size, aspect handling, length normalisation and decoding)."""
    strip = dict.fromkeys(ARCHITECTURE_FREE_FIELDS)
    da, db = to_dict(a), to_dict(b)
    return {k: v for k, v in da.items() if k not in strip} == {k: v for k, v in db.items() if k not in strip}


def network_input_shape(width: int, height: int, size: int, keep_aspect: bool = False) -> tuple[int, int]:
    """(W, H) of the network input for an image of ``width`` x ``height``.

    Square ``size`` x ``size``, or with ``keep_aspect`` the longer side ``size`` and the
    shorter one scaled with it and rounded to a multiple of 32 (at least 32): a 640x480
    photo at 384 becomes 384x288, at 320 becomes 320x256.
    """
    if not keep_aspect:
        return size, size
    short = max(32, int(round(size * min(width, height) / max(width, height) / 32)) * 32)
    return (size, short) if width >= height else (short, size)


PRESETS: dict[str, ModelConfig] = {
    # The paper's main model: ResNet34 U-Net, 512 input, 256x256 heads.
    "res34": ModelConfig(),
    # Stacked Hourglass backbone (as in L-CNN / HAWP), 512 input.
    "hg": ModelConfig(name="hg", backbone="hourglass"),
    # ELSD-Lite: 256 input, one more decoder block so the heads are 256x256.
    "lite": ModelConfig(name="lite", input_size=256, feature_stride=2),
    # Designed for a 2-core CPU: depth-wise separable encoder and decoder, 16-channel
    # heads with a plain first convolution (the grid_sample deformable convolution cost
    # more than the rest of the heads together), 256 input with 128x128 heads (the sAP
    # frame is 128x128 anyway), and the doubled-angle encoding, which trained faster
    # (docs/model-card.md).
    "tiny": ModelConfig(
        name="tiny",
        backbone="tiny",
        input_size=256,
        deformable=False,
        angle_encoding="doubled",
        feature_channels=32,
        head_channels=16,
        descriptor_map_channels=32,
        descriptor_dim=64,
        pooling=LinePoolingConfig(samples_along=16, samples_across=3, width=3.0),
    ),
    # MobileNetV2 with M-LSD's decoder (elsd_core.model.mobilenet), which can start from
    # M-LSD's public weights (TrainConfig.init_backbone); 64-channel feature, tiny's heads
    # twice as wide, aspect-kept input.
    "mbv2": ModelConfig(
        name="mbv2",
        backbone="mbv2",
        input_size=448,
        keep_aspect=True,
        deformable=False,
        angle_encoding="doubled",
        feature_channels=64,
        head_channels=16,
        descriptor_map_channels=32,
        descriptor_dim=64,
        pooling=LinePoolingConfig(samples_along=16, samples_across=3, width=3.0),
    ),
}


def preset(name: str, **overrides: Any) -> ModelConfig:
    """A named preset, optionally with some fields replaced."""
    if name not in PRESETS:
        raise KeyError(f"unknown model preset {name!r}; choose from {', '.join(PRESETS)}")
    return dataclasses.replace(PRESETS[name], **overrides) if overrides else PRESETS[name]


def to_dict(config: Any) -> dict:
    """A config as nested plain dicts/lists (what checkpoints and YAML hold)."""
    return dataclasses.asdict(config)


def from_dict(cls: type[T], data: dict) -> T:
    """Rebuild a (nested) frozen dataclass from plain data; unknown keys are errors."""
    if not isinstance(data, dict):
        raise TypeError(f"{cls.__name__}: expected a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown key(s) {', '.join(unknown)}")
    kwargs = {}
    hints = {f.name: f.type for f in dataclasses.fields(cls)}
    for key, value in data.items():
        sub = _dataclass_of(cls, key)
        if sub is not None:
            kwargs[key] = value if isinstance(value, sub) else from_dict(sub, value)
        elif isinstance(value, list) and "tuple" in str(hints[key]):
            kwargs[key] = tuple(value)
        else:
            hint = hints[key]
            kwargs[key] = _scalar(cls, key, getattr(hint, "__name__", str(hint)), value)
    return cls(**kwargs)


def _scalar(cls: type, key: str, hint: str, value):
    """``value`` checked against a float / int / bool field (other fields: as given).

    YAML reads ``1e-4`` (no dot) as a string; a float field takes it as the number it is.
    Raises TypeError (one line) for a value of the wrong kind.
    """

    def bad(kind: str) -> TypeError:
        return TypeError(f"{cls.__name__}.{key}: expected {kind}, got {value!r}")

    if hint == "bool":
        if not isinstance(value, bool):
            raise bad("true or false")
    elif hint == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad("an integer")
    elif hint == "float":
        if isinstance(value, bool):
            raise bad("a number")
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                raise bad("a number") from None
        if not isinstance(value, (int, float)):
            raise bad("a number")
        return float(value)
    return value


def _dataclass_of(cls: type, key: str) -> type | None:
    """The dataclass type of field ``key`` of ``cls``, if it is one."""
    default = next(f for f in dataclasses.fields(cls) if f.name == key)
    if default.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        value = default.default_factory()  # type: ignore[misc]
        if dataclasses.is_dataclass(value):
            return type(value)
    if dataclasses.is_dataclass(default.default):
        return type(default.default)
    return None
