"""Checkpoints: the weights plus the full model config and package version, so a model is
rebuilt from the file alone. Loaded with ``torch.load(..., weights_only=True)``.

torch is imported where a checkpoint is read or written (:func:`resolve_model` needs none:
a command checks a model's name before it loads torch)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from elsd_core import __version__
from elsd_core.model.config import ModelConfig, from_dict, to_dict

if TYPE_CHECKING:
    import torch

FORMAT = "elsd-checkpoint"
FORMAT_VERSION = 1
WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message is one line meant for users."""


def save_checkpoint(
    path: str | Path, model: torch.nn.Module, config: ModelConfig, half: bool = False, **extra: Any
) -> Path:
    """Write ``model``'s weights with ``config``. ``half`` stores float tensors as fp16
    (for shipping); ``extra`` entries (optimizer state, epoch, metrics, ...) must be
    weights_only-loadable (tensors, numbers, strings, lists, dicts). Written atomically."""
    from elsd_core.threads import import_torch

    torch = import_torch()
    state = {
        k: (v.half() if half and v.is_floating_point() else v).detach().cpu() for k, v in model.state_dict().items()
    }
    blob = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "elsd_version": __version__,
        "model_config": to_dict(config),
        "model": state,
        **extra,
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(blob, tmp)
    tmp.replace(path)
    return path


def read_checkpoint(path: str | Path) -> dict:
    """The raw checkpoint dict, validated. Raises CheckpointError with a one-line reason."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    with open(path, "rb") as fh:
        if fh.read(4) != b"PK\x03\x04":  # torch.save writes a zip archive
            raise CheckpointError(f"{path} is not a readable checkpoint (not a torch file, or corrupt)")
    from elsd_core.threads import import_torch

    torch = import_torch()
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for bad files
        text = str(exc)
        if "Unsupported global" in text or "Unsupported operand" in text:
            raise CheckpointError(
                f"{path} holds Python objects a safe load refuses; it is not an elsd checkpoint"
            ) from None
        first = next((ln.strip() for ln in text.splitlines() if ln.strip()), type(exc).__name__)
        raise CheckpointError(f"{path} is not a readable checkpoint (corrupt or truncated?): {first[:120]}") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not an elsd checkpoint (no '{FORMAT}' marker)")
    if blob.get("format_version", 0) > FORMAT_VERSION:
        raise CheckpointError(
            f"{path} was written by a newer elsd ({blob.get('elsd_version')}); upgrade elsd to read it"
        )
    return blob


def load_model(path: str | Path, device: str | torch.device = "cpu"):
    """Rebuild the network from a checkpoint. Returns ``(model in eval mode, config, blob)``."""
    from elsd_core.model.elsd import ELSD

    blob = read_checkpoint(path)
    try:
        config = from_dict(ModelConfig, blob["model_config"])
    except (TypeError, ValueError, KeyError) as exc:
        raise CheckpointError(f"{path}: its model config does not fit this elsd version: {exc}") from None
    model = ELSD(config)
    state = {k: v.float() if v.is_floating_point() else v for k, v in blob["model"].items()}
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        first = str(exc).splitlines()
        raise CheckpointError(
            f"{path}: weights do not match its config ({first[1].strip() if len(first) > 1 else first[0]})"
        ) from None
    return model.to(device).eval(), config, blob


BUNDLED_ALIASES = {"accurate": "tiny"}
"""Other names of bundled models: ``accurate`` was the name of the tiny network's
decoding at input 512 with the a-contrario test, the default model from 0.1.0
(2026-12-17) until the tri-point model replaced it (0.2.0), and since then ``tiny``."""


def resolve_model(name: str | Path) -> Path:
    """A bundled model name (``default``, ``fast``, another file stem in elsd_core/weights,
    or one of :data:`BUNDLED_ALIASES`) or a path."""
    path = Path(name)
    if path.suffix == ".pt" or path.exists():
        if not path.is_file():
            raise CheckpointError(f"checkpoint not found: {path}")
        return path
    bundled = WEIGHTS_DIR / f"{BUNDLED_ALIASES.get(str(name), name)}.pt"
    if bundled.is_file():
        return bundled
    available = sorted(p.stem for p in WEIGHTS_DIR.glob("*.pt"))
    available += [
        f"{alias} (another name for {target})" for alias, target in BUNDLED_ALIASES.items() if target in available
    ]
    raise CheckpointError(
        f"no model named {str(name)!r}: pass a checkpoint path"
        + (
            f" or one of: {', '.join(available)}"
            if available
            else " (this build bundles no trained model yet; train one with `elsd train`)"
        )
    )
