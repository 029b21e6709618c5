import pytest
import torch

from elsd_core.model.checkpoint import CheckpointError, load_model, read_checkpoint, save_checkpoint
from elsd_core.model.config import ModelConfig, from_dict, preset, to_dict
from elsd_core.model.elsd import ELSD


def test_config_round_trip_and_unknown_keys():
    cfg = preset("tiny", input_size=128)
    assert from_dict(ModelConfig, to_dict(cfg)) == cfg
    bad = to_dict(cfg) | {"nonsense": 1}
    with pytest.raises(ValueError, match="nonsense"):
        from_dict(ModelConfig, bad)
    nested = to_dict(cfg)
    nested["decode"]["nope"] = 2
    with pytest.raises(ValueError, match="nope"):
        from_dict(ModelConfig, nested)


@pytest.mark.parametrize("half", [False, True])
def test_save_load_rebuilds_model(tmp_path, half):
    torch.manual_seed(0)
    cfg = preset("tiny", input_size=64)
    model = ELSD(cfg).eval()
    path = save_checkpoint(tmp_path / "m.pt", model, cfg, half=half, step=7)
    loaded, cfg2, blob = load_model(path)
    assert cfg2 == cfg and blob["step"] == 7 and blob["elsd_version"]
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        a, b = model(x), loaded(x)
    tol = 2e-2 if half else 1e-6
    torch.testing.assert_close(a["mid_logits"], b["mid_logits"], atol=tol, rtol=tol)


def test_bad_checkpoints_give_one_line_errors(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        read_checkpoint(tmp_path / "missing.pt")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"\x00garbage" * 10)
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        read_checkpoint(corrupt)
    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": {}}, foreign)
    with pytest.raises(CheckpointError, match="not an elsd checkpoint"):
        read_checkpoint(foreign)
    # A truncated real checkpoint.
    cfg = preset("tiny", input_size=64)
    good = save_checkpoint(tmp_path / "good.pt", ELSD(cfg), cfg)
    trunc = tmp_path / "trunc.pt"
    trunc.write_bytes(good.read_bytes()[:2000])
    with pytest.raises(CheckpointError):
        read_checkpoint(trunc)
    # Weights that do not fit the stored config.
    other = save_checkpoint(tmp_path / "other.pt", ELSD(preset("tiny")), cfg)
    blob = torch.load(other, weights_only=True)
    blob["model_config"]["feature_channels"] = 48
    torch.save(blob, other)
    with pytest.raises(CheckpointError, match="do not match"):
        load_model(other)
    # Pickled objects are refused by the safe loader.
    evil = tmp_path / "evil.pt"
    torch.save({"format": "elsd-checkpoint", "obj": ModelConfig()}, evil)
    with pytest.raises(CheckpointError):
        read_checkpoint(evil)
