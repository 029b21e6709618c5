import cv2
import numpy as np
import pytest
import torch

from elsd_core.model.config import preset
from elsd_core.model.elsd import ELSD
from elsd_core.train.losses import (
    LossConfig,
    angle_l1,
    descriptor_loss,
    detector_loss,
    symmetric_triplet,
    total_loss,
    triplet_loss,
)
from elsd_core.train.targets import batch_targets, make_targets, targets_as_maps, targets_for_image


def perfect_batch(rng, size=64):
    lines = rng.uniform(0, size - 1, (12, 2, 2)).astype(np.float32)
    t = make_targets(lines, size)
    maps = targets_as_maps(t)
    return maps, batch_targets([t])


def test_detector_loss_zero_for_perfect_and_positive_otherwise(rng):
    maps, targets = perfect_batch(rng)
    perfect = detector_loss(maps, targets)
    # The focal loss keeps a small residue on the soft Gaussian neighbours; the rest is 0.
    assert perfect["mid"] < 0.05
    for key in ("cen", "angle", "length", "off"):
        assert abs(float(perfect[key])) < 1e-4, key
    scale = {"mid_logits": 3.0, "cen_logits": 3.0, "angle": 0.1, "length": 0.05, "offset": 0.3}
    noisy = {k: v + scale[k] * torch.randn_like(v) for k, v in maps.items()}
    noisy["angle"] = noisy["angle"].clamp(0, 1)
    worse = detector_loss(noisy, targets)
    for key in ("mid", "cen", "angle", "length", "off"):
        assert worse[key] > perfect[key] + 1e-3, key
    assert worse["total"] > 10 * max(float(perfect["total"]), 1e-3)


def test_detector_loss_gradients_finite(rng):
    maps, targets = perfect_batch(rng)
    maps = {k: (v + 0.1 * torch.randn_like(v)).requires_grad_() for k, v in maps.items()}
    detector_loss(maps, targets)["total"].backward()
    for k, v in maps.items():
        assert torch.isfinite(v.grad).all(), k
    # Saturated logits stay finite too.
    sat = {k: v.detach().clone() for k, v in maps.items()}
    sat["mid_logits"] = torch.full_like(sat["mid_logits"], 80.0).requires_grad_()
    detector_loss(sat, targets)["total"].backward()
    assert torch.isfinite(sat["mid_logits"].grad).all()


def test_angle_wraps_at_pi():
    a = torch.tensor([0.99, 0.01, 0.5])
    b = torch.tensor([0.01, 0.99, 0.25])
    torch.testing.assert_close(angle_l1(a, b), torch.tensor([0.02, 0.02, 0.25]))


def test_triplet_loss():
    torch.manual_seed(0)
    eye = torch.eye(4)
    matches = torch.tensor([[0, 0], [1, 1], [2, 2], [3, 3]])
    assert triplet_loss(eye, eye, matches, margin=0.5) == 0
    swapped = eye[[1, 0, 2, 3]]
    # Two anchors see their negative closer than their positive: (2 * 1.5) / 4.
    torch.testing.assert_close(triplet_loss(eye, swapped, matches, margin=0.5), torch.tensor(0.75))
    assert triplet_loss(eye, eye, torch.zeros(0, 2, dtype=torch.long)) == 0
    a = torch.nn.functional.normalize(torch.randn(6, 8), dim=1).requires_grad_()
    b = torch.nn.functional.normalize(torch.randn(5, 8), dim=1)
    m = torch.tensor([[0, 1], [3, 4]])
    loss = symmetric_triplet(a, b, m)
    loss.backward()
    assert loss > 0 and torch.isfinite(a.grad).all()
    desc = descriptor_loss((eye, swapped, matches), (eye, eye, matches), epoch=4, epochs=16)
    torch.testing.assert_close(desc["total"], 0.5 * desc["dynamic"] + 0.5 * desc["static"])


def line_image(rng, size=128, n=10):
    img = np.full((size, size, 3), 40, np.uint8)
    lines = rng.uniform(8, size - 8, (n, 2, 2)).astype(np.float32)
    for (x1, y1), (x2, y2) in lines:
        cv2.line(img, (int(x1), int(y1)), (int(x2), int(y2)), (230, 230, 230), 2, cv2.LINE_AA)
    return img, lines


def test_model_trains_on_one_image(rng):
    torch.manual_seed(0)
    cfg = preset("tiny", input_size=128)
    model = ELSD(cfg).train()
    img, lines = line_image(rng)
    x = torch.from_numpy(img).permute(2, 0, 1)[None].float() / 255
    targets = batch_targets([targets_for_image(lines, (128, 128), cfg.head_size)])
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(40):
        det = detector_loss(model(x, descriptors=False), targets)
        loss = total_loss(det, None, None)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert np.isfinite(losses).all()
    assert np.mean(losses[-3:]) < 0.5 * np.mean(losses[:3]), losses


def test_line_angle_loss_term(rng):
    lines = rng.uniform(0, 63, (12, 2, 2)).astype(np.float32)
    t = make_targets(lines, 64, reg_radius=1, line_angles=True)
    maps, targets = targets_as_maps(t), batch_targets([t])
    cfg = LossConfig(reg_radius=1, w_angle_line=50.0)
    perfect = detector_loss(maps, targets, cfg)
    assert abs(float(perfect["angle_line"])) < 1e-6
    wrong = dict(
        maps, angle=torch.where(targets["line_mask"] & ~targets["mask"], (maps["angle"] + 0.25) % 1.0, maps["angle"])
    )
    worse = detector_loss(wrong, targets, cfg)
    assert abs(float(worse["angle"])) < 1e-6  # the midpoint blocks are untouched
    assert float(worse["angle_line"]) > 0.1
    assert float(worse["geo"]) > float(perfect["geo"]) + 5.0
    assert "angle_line" not in detector_loss(maps, targets)


def test_doubled_angle_loss_is_periodic():
    """The vector angle loss is 0 for the exact vector, the same for theta and theta + pi
    targets, and about the wrapped L1 (in units of pi) for a small error."""
    import math

    from elsd_core.train.losses import angle_error

    target = torch.tensor([0.01, 0.3, 0.99]).view(1, 3, 1, 1).permute(0, 2, 1, 3)  # (1,1,3,1)

    def maps_for(theta_over_pi):
        t = 2 * math.pi * theta_over_pi
        return {"angle_vec": torch.cat([t.cos(), t.sin()], 1), "angle": theta_over_pi}

    assert angle_error(maps_for(target), target).abs().max() < 1e-6
    torch.testing.assert_close(
        angle_error(maps_for(target), target), angle_error(maps_for(target), target + 1.0), atol=1e-5, rtol=0
    )
    err = angle_error(maps_for((target + 0.002) % 1.0), target)
    assert torch.all((err > 0.0015) & (err < 0.004))
    # Across the wrap (0.995 vs 0.005) it is as small as anywhere else.
    across = angle_error(maps_for(torch.full_like(target, 0.995)), torch.full_like(target, 0.005))
    assert across.max() < 0.02


def _softplus(x: float) -> float:
    return float(np.log1p(np.exp(x)))


def test_balanced_bce_by_hand():
    """2x2 centerness targets (1, 0.25 | 0, 0): the on-line pixels are those above 0 (two),
    the off-line ones the zeros (two), each half of the loss. BCE less the target's entropy
    is the KL divergence: softplus(-l) for t = 1, softplus(l) for t = 0, and for the soft t
    t log(t / p) + (1 - t) log((1 - t) / (1 - p))."""
    from elsd_core.train.losses import balanced_bce

    logits = torch.tensor([[[[0.5, -1.0], [2.0, -0.3]]]], dtype=torch.float64)
    target = torch.tensor([[[[1.0, 0.25], [0.0, 0.0]]]], dtype=torch.float64)
    p, t = 1 / (1 + np.exp(1.0)), 0.25
    kl_soft = t * np.log(t / p) + (1 - t) * np.log((1 - t) / (1 - p))
    on = (_softplus(-0.5) + kl_soft) / 2
    off = (_softplus(2.0) + _softplus(-0.3)) / 2
    assert float(balanced_bce(logits, target)) == pytest.approx(0.5 * (on + off), rel=1e-6)


def test_descriptor_loss_weights_by_epoch():
    """At epoch 1 of 16 lambda_D = sqrt(1 / 16) = 0.25 and lambda_S = 0.75. The static
    pair (identity against its first two rows swapped) costs 0.75 each way (two of four
    anchors at 0.5 - 0 + 1), the dynamic pair (identity against itself) nothing: the total
    is 0.75 x 1.5."""
    eye = torch.eye(4)
    swapped = eye[[1, 0, 2, 3]]
    matches = torch.tensor([[0, 0], [1, 1], [2, 2], [3, 3]])
    desc = descriptor_loss((eye, swapped, matches), (eye, eye, matches), epoch=1, epochs=16)
    assert float(desc["static"]) == pytest.approx(1.5) and float(desc["dynamic"]) == 0.0
    assert float(desc["total"]) == pytest.approx(0.75 * 1.5)
    late = descriptor_loss((eye, swapped, matches), (eye, eye, matches), epoch=16, epochs=16)
    assert float(late["total"]) == pytest.approx(0.0)
    alone = descriptor_loss((eye, swapped, matches), None, epoch=16, epochs=16)
    assert float(alone["total"]) == pytest.approx(1.5)


def _line_targets(rng):
    lines = rng.uniform(0, 63, (12, 2, 2)).astype(np.float32)
    t = make_targets(lines, 64, line_angles=True)
    return targets_as_maps(t), batch_targets([t])


def test_offset_term_weighted_by_w_off(rng):
    """Offsets 0.1 off in x and y at every midpoint: off = 0.2, and the total grows by
    w_off x 0.2 (w_off = 3, w_geo = 1 by default; with w_geo = 5 still 0.6)."""
    maps, targets = _line_targets(rng)
    for cfg in (LossConfig(), LossConfig(w_geo=5.0)):
        perfect = detector_loss(maps, targets, cfg)
        off = detector_loss(dict(maps, offset=maps["offset"] + 0.1), targets, cfg)
        assert float(off["off"]) == pytest.approx(0.2, rel=1e-5)
        assert float(off["total"] - perfect["total"]) == pytest.approx(3.0 * 0.2, rel=1e-4)


def test_length_loss_only_at_the_midpoints(rng):
    """Lengths wrong on line pixels away from the midpoints cost nothing; 0.1 off at every
    midpoint they cost smooth-L1(0.1, beta 0.02) = 0.1 - 0.01 = 0.09, x w_geo x w_length."""
    maps, targets = _line_targets(rng)
    mask, line = targets["mask"], targets["line_mask"]
    assert (line & ~mask).any()
    perfect = detector_loss(maps, targets)
    off_mid = detector_loss(dict(maps, length=torch.where(line & ~mask, maps["length"] + 0.5, maps["length"])), targets)
    assert abs(float(off_mid["length"])) < 1e-7
    at_mid = detector_loss(dict(maps, length=torch.where(mask, maps["length"] + 0.1, maps["length"])), targets)
    assert float(at_mid["length"]) == pytest.approx(0.09, rel=1e-4)
    assert float(at_mid["total"] - perfect["total"]) == pytest.approx(10.0 * 0.09, rel=1e-3)
