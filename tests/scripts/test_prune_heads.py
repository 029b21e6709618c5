"""scripts/prune_heads.py: narrower detector heads that keep the channels carrying signal."""

from __future__ import annotations

import dataclasses
import importlib.util
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from scipy.io import savemat

from elsd_core.model.checkpoint import load_model, save_checkpoint
from elsd_core.model.config import preset
from elsd_core.model.elsd import ELSD

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "prune_heads.py"
spec = importlib.util.spec_from_file_location("prune_heads", SCRIPT)
prune_heads = importlib.util.module_from_spec(spec)
spec.loader.exec_module(prune_heads)


def network(seed: int = 0) -> ELSD:
    torch.manual_seed(seed)
    return ELSD(preset("tiny", input_size=64, descriptor=False)).eval()


def outputs(net: ELSD, x: torch.Tensor) -> dict[str, torch.Tensor]:
    with torch.no_grad():
        return net(x, descriptors=False)


def test_keeping_every_channel_keeps_the_network():
    net = network()
    x = torch.rand(1, 3, 64, 64)
    acts = prune_heads.mean_activations(net, [np.zeros((64, 64, 3), np.uint8)], net.config)
    assert set(acts) == {f"{h}.{c}" for h, (cs, _) in prune_heads.CHAINS.items() for c in cs}
    same = ELSD(net.config).eval()
    same.load_state_dict(prune_heads.prune_state(net.state_dict(), acts, 16))
    for k, v in outputs(net, x).items():
        torch.testing.assert_close(outputs(same, x)[k], v)


@pytest.mark.parametrize("dead", ["zero", "constant"])
def test_dropped_channels_are_those_without_signal(dead):
    """Channels 8-15 of every hidden head layer output 0 (zero weights, negative bias) or a
    constant (zero weights, positive bias; not in the last layer, whose transposed
    convolution answers a constant differently at each output phase): the pruned heads
    keep the other 8 and give the same maps (a constant folded into the next bias, exact
    away from the zero padding)."""
    net = network()
    last = {f"{h}.{convs[-1]}" for h, (convs, _) in prune_heads.CHAINS.items()}
    with torch.no_grad():
        for head, (convs, up) in prune_heads.CHAINS.items():
            for name, following in zip(convs, convs[1:] + [up]):
                conv = net.get_submodule(f"{head}.{name}")
                conv.weight[8:] = 0
                conv.bias[8:] = -1.0 if dead == "zero" or f"{head}.{name}" in last else 0.3
                conv.bias[:8] += 0.5  # the others clearly alive
                # the constants weigh little downstream, so they rank last
                nxt = net.get_submodule(f"{head}.{following}").weight
                (nxt[8:] if following == up else nxt[:, 8:]).mul_(0.05)
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (64, 64, 3), dtype=np.uint8) for _ in range(2)]
    acts = prune_heads.mean_activations(net, images, net.config)
    cfg = dataclasses.replace(net.config, head_channels=8)
    small = ELSD(cfg).eval()
    small.load_state_dict(prune_heads.prune_state(net.state_dict(), acts, 8))
    x = torch.rand(1, 3, 128, 128)
    inner = (slice(None), slice(None), slice(24, -24), slice(24, -24))  # the padding's reach
    for k, v in outputs(net, x).items():
        got = outputs(small, x)[k]
        if dead == "zero":
            torch.testing.assert_close(got, v, atol=1e-5, rtol=1e-5)
        else:
            torch.testing.assert_close(got[inner], v[inner], atol=1e-5, rtol=1e-5)
    if dead == "constant":  # without the folding (no mean for the dropped channels) they move
        unfolded = ELSD(cfg).eval()
        no_mean = {k: torch.cat([v[:8], v[8:] * 0]) for k, v in acts.items()}
        unfolded.load_state_dict(prune_heads.prune_state(net.state_dict(), no_mean, 8))
        assert not torch.allclose(
            outputs(unfolded, x)["mid_logits"][inner], outputs(net, x)["mid_logits"][inner], atol=1e-4
        )


def test_script_writes_a_loadable_narrower_checkpoint(tmp_path):
    root = tmp_path / "york"
    for name in ("P001", "P002"):
        img = np.full((120, 160, 3), 20, np.uint8)
        cv2.rectangle(img, (20, 15), (120, 90), (220, 210, 200), -1)
        (root / name).mkdir(parents=True)
        cv2.imwrite(str(root / name / f"{name}.jpg"), img)
        ends = [[19.5, 14.5], [120.5, 14.5], [120.5, 14.5], [120.5, 90.5]]
        savemat(str(root / name / f"{name}LinesAndVP.mat"), {"lines": np.array(ends, float)})
    config = preset("tiny", input_size=64)
    src = save_checkpoint(tmp_path / "last.pt", ELSD(config), config)
    dst = tmp_path / "pruned.pt"
    r = subprocess.run(
        [sys.executable, str(SCRIPT), str(src), str(dst), "--channels", "8", "--images", str(root)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    net, cfg, blob = load_model(dst)
    assert cfg.head_channels == 8 and net.midpoint.first.out_channels == 8
    assert blob["provenance"]["head_channels"] == 8
    r = subprocess.run(
        [sys.executable, str(SCRIPT), str(src), str(dst), "--channels", "16", "--images", str(root)],
        capture_output=True,
        text=True,
    )
    assert r.returncode != 0 and "below" in r.stderr
