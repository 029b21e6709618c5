"""scripts/package_model.py: fp16 weights, decoding options stored in the config."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import torch

from elsd_core.model.checkpoint import load_model, save_checkpoint
from elsd_core.model.config import preset
from elsd_core.model.elsd import ELSD

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "package_model.py"


def test_package_sets_decoding_and_halves_weights(tmp_path):
    config = preset("tiny", input_size=64)
    src = save_checkpoint(tmp_path / "last.pt", ELSD(config), config)
    dst = tmp_path / "shipped.pt"
    r = subprocess.run(
        [
            sys.executable,
            str(SCRIPT),
            str(src),
            str(dst),
            "--threshold",
            "0.15",
            "--centerness-power",
            "0",
            "--refine",
            "--note",
            "test",
            "--nms-kernel",
            "1",
            "--line-nms",
            "1",
            "--line-nms-angle",
            "7",
            "--duplicate-distance",
            "6",
            "--refine-option",
            "samples=12",
            "--refine-option",
            "radius_step=0.75",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    blob = torch.load(dst, weights_only=True)
    assert all(v.dtype == torch.float16 for v in blob["model"].values() if v.is_floating_point())
    assert blob["provenance"]["note"] == "test"
    _, cfg, _ = load_model(dst)
    assert cfg.decode.threshold == 0.15 and cfg.decode.centerness_power == 0
    assert cfg.decode.refine.enabled and not config.decode.refine.enabled
    assert cfg.decode.nms_kernel == 1 and cfg.decode.line_nms == 1.0
    assert cfg.decode.line_nms_angle == 7.0
    assert cfg.decode.refine.duplicate_distance == 6.0
    assert cfg.decode.refine.samples == 12 and cfg.decode.refine.radius_step == 0.75
    bad = subprocess.run(
        [sys.executable, str(SCRIPT), str(src), str(tmp_path / "x.pt"), "--refine-option", "nosuch=1"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "RefineConfig" in bad.stderr
    r = subprocess.run(
        [sys.executable, str(SCRIPT), str(dst), str(tmp_path / "off.pt"), "--no-refine"], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    assert not load_model(tmp_path / "off.pt")[1].decode.refine.enabled


def test_flip_max_lines_and_a_packaged_source_keep_its_provenance(tmp_path):
    """``--flip`` and ``--max-lines`` reach the decoding; a packaged model as the source
    (re-decoded) keeps its training provenance and names what it was repackaged from."""
    config = preset("tiny", input_size=64)
    src = save_checkpoint(
        tmp_path / "shipped.pt", ELSD(config), config, half=True, provenance={"source": "runs/x/last.pt", "epoch": 3}
    )
    dst = tmp_path / "again.pt"
    args = [sys.executable, str(SCRIPT), str(src), str(dst), "--flip", "--max-lines", "700", "--no-refine"]
    r = subprocess.run(args, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    net, cfg, blob = load_model(dst)
    assert cfg.decode.flip and cfg.decode.max_lines == 700 and not cfg.decode.refine.enabled
    assert blob["provenance"] == {"source": "runs/x/last.pt", "epoch": 3, "note": "", "repackaged_from": str(src)}
    for name, value in load_model(src)[0].state_dict().items():
        assert torch.equal(value, net.state_dict()[name])
