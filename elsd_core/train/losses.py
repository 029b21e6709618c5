"""Detector and descriptor losses (paper Sec. 3.5), per sample and averaged over the batch.

Every function returns a dict of named terms plus ``total``; each term is about 0 for a
perfect prediction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F


@dataclass(frozen=True)
class LossConfig:
    """Weights and shapes of the loss terms (paper values as defaults)."""

    w_mid: float = 25.0  # lambda_mid
    w_cen: float = 10.0  # lambda_cen
    w_geo: float = 1.0  # lambda_geo
    w_off: float = 3.0  # lambda_off
    w_angle: float = 300.0  # lambda_ang, on theta / pi
    w_length: float = 10.0  # lambda_len, on rho / head size
    # Denser regression supervision (not in the paper; 0 = paper): targets on the
    # (2r+1)^2 pixels around each midpoint, and an angle target on every line pixel.
    reg_radius: int = 0
    w_angle_line: float = 0.0  # weight of the line-pixel angle L1 (theta / pi units)
    length_beta: float = 0.02  # smooth-L1 transition, in head-size units (~2.5 px at 128)
    focal_alpha: float = 2.0
    focal_beta: float = 4.0
    margin: float = 0.5  # triplet margin m on cosine similarities
    w_detector: float = 0.9  # lambda_p
    w_descriptor: float = 0.1  # lambda_d
    # Cross-view consistency of the midpoint map on homography pairs (not in the paper;
    # 0 = off): the squared difference of the two views' midpoint probabilities, one
    # warped onto the other, where either is above ``consistency_floor``; added to the
    # detector loss (so also weighted by w_detector). Needs pairs; the only detector loss
    # of unlabelled photos (DataConfig.unlabelled_root).
    w_consistency: float = 0.0
    consistency_floor: float = 0.1
    # Views of each pair that get the detector loss: 2 (paper) or 1, the unwarped view
    # only (the warped view's borders are mirrored image content without labels).
    detector_views: int = 2
    # Distillation from a teacher network (TrainConfig.distill_from; 0 = off): the
    # teacher's detector maps on the same images as soft targets (distill_loss), on every
    # item, labelled or not; added to the detector loss.
    w_distill: float = 0.0
    distill_mid: float = 25.0  # weight of the midpoint term inside distill_loss


def _per_sample_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``values`` over ``mask`` per sample, then over the batch. (B,C,H,W) -> ()."""
    mask = mask.to(values.dtype)
    n = mask.flatten(1).sum(1)
    per = (values * mask).flatten(1).sum(1) / n.clamp_min(1)
    return per.mean()


def focal_loss(logits: torch.Tensor, target: torch.Tensor, alpha: float = 2.0, beta: float = 4.0) -> torch.Tensor:
    """CornerNet's focal-loss variant, normalised by each image's number of midpoints.
    logits, target: (B, 1, H, W); target == 1 at midpoints. Returns a scalar."""
    pos = target >= 1.0
    log_p = F.logsigmoid(logits)
    log_not_p = F.logsigmoid(-logits)
    p = log_p.exp()
    pos_term = (1 - p).pow(alpha) * log_p
    neg_term = (1 - target).pow(beta) * p.pow(alpha) * log_not_p
    per = -(torch.where(pos, pos_term, neg_term)).flatten(1).sum(1)
    n = pos.flatten(1).sum(1).clamp_min(1)
    return (per / n).mean()


def balanced_bce(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Weighted BCE for the centerness: on-line (target > 0) and off-line pixels get equal
    total weight per image. The target's own entropy is subtracted, so a prediction equal to
    a soft target scores 0. (B, 1, H, W) -> scalar."""
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    t = target.clamp(1e-6, 1 - 1e-6)
    entropy = -(t * t.log() + (1 - t) * (1 - t).log())
    entropy = torch.where((target <= 0) | (target >= 1), torch.zeros_like(entropy), entropy)
    kl = bce - entropy
    on = target > 0
    return 0.5 * (_per_sample_mean(kl, on) + _per_sample_mean(kl, ~on))


def angle_l1(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L1 distance between angles in units of pi, wrapped at pi: |0.99 - 0.01| = 0.02."""
    d = (pred - target).abs() % 1.0
    return torch.minimum(d, 1 - d)


def angle_error(maps: dict[str, torch.Tensor], target: torch.Tensor) -> torch.Tensor:
    """Per-pixel angle loss in units of pi: the wrapped L1 of ``angle`` (paper), or, for a
    model with ``angle_vec``, the L1 between (cos 2 theta, sin 2 theta) vectors divided by
    2 pi (about the wrapped L1 for small errors, and smooth across theta = 0 = pi).
    target: (B, 1, H, W) theta / pi. Returns (B, 1, H, W)."""
    if "angle_vec" not in maps:
        return angle_l1(maps["angle"], target)
    two_theta = 2 * math.pi * target
    vec = torch.cat([two_theta.cos(), two_theta.sin()], 1)
    return (maps["angle_vec"] - vec).abs().sum(1, keepdim=True) / (2 * math.pi)


def detector_loss(
    maps: dict[str, torch.Tensor], targets: dict[str, torch.Tensor], cfg: LossConfig = LossConfig()
) -> dict[str, torch.Tensor]:
    """L_p (Eq. 4) of a batch. ``maps`` from ``ELSD.forward``; ``targets`` from
    ``elsd_core.train.targets.batch_targets``. Returns ``mid, cen, angle, length, geo, off, total``
    (and ``angle_line`` when ``cfg.w_angle_line`` > 0)."""
    mask = targets["mask"]
    mid = focal_loss(maps["mid_logits"], targets["mid"], cfg.focal_alpha, cfg.focal_beta)
    # A tri-point network (elsd_core.model.tripoints) has no centerness map.
    cen = balanced_bce(maps["cen_logits"], targets["cen"]) if "cen_logits" in maps else mid * 0
    ang = _per_sample_mean(angle_error(maps, targets["angle"]), mask)
    length = _per_sample_mean(
        F.smooth_l1_loss(maps["length"], targets["length"], reduction="none", beta=cfg.length_beta), mask
    )
    geo = cfg.w_angle * ang + cfg.w_length * length
    out = {"mid": mid, "cen": cen, "angle": ang, "length": length}
    if cfg.w_angle_line > 0:
        ang_line = _per_sample_mean(angle_error(maps, targets["angle"]), targets["line_mask"])
        geo = geo + cfg.w_angle_line * ang_line
        out["angle_line"] = ang_line
    off = _per_sample_mean((maps["offset"] - targets["offset"]).abs().sum(1, keepdim=True), mask)
    total = cfg.w_mid * mid + cfg.w_cen * cen + cfg.w_geo * geo + cfg.w_off * off
    return {**out, "geo": geo, "off": off, "total": total}


def distill_loss(
    student: dict[str, torch.Tensor], teacher: dict[str, torch.Tensor], w_mid: float = 25.0
) -> dict[str, torch.Tensor]:
    """How far a student's detector maps are from a teacher's on the same images (both
    from ``ELSD.forward``, (B, *, Hh, Wh)): ``mid``, the binary cross-entropy of the
    student's midpoint logits against the teacher's probabilities p less the teacher's
    own (so 0 for the same maps: a KL divergence per pixel, averaged), and ``reg``, the L1
    distance of the angle (the doubled-angle vector where both have it), the length (in
    units of 0.1 head size) and the offset (head pixels), weighted per image by p / sum(p),
    so at the teacher's lines; ``total`` = ``w_mid`` x mid + reg (by default the
    detector loss's weight of its midpoint term)."""
    p = torch.sigmoid(teacher["mid_logits"])
    mid = F.binary_cross_entropy_with_logits(student["mid_logits"], p) - F.binary_cross_entropy_with_logits(
        teacher["mid_logits"], p
    )
    key = "angle_vec" if "angle_vec" in teacher and "angle_vec" in student else "angle"
    reg_map = (
        (student[key] - teacher[key]).abs().sum(1, keepdim=True)
        + 10.0 * (student["length"] - teacher["length"]).abs()
        + (student["offset"] - teacher["offset"]).abs().sum(1, keepdim=True)
    )
    weight = p / p.sum(dim=(1, 2, 3), keepdim=True).clamp_min(1e-6)
    reg = (weight * reg_map).sum(dim=(1, 2, 3)).mean()
    return {"mid": mid, "reg": reg, "total": w_mid * mid + reg}


def warp_to_view(maps0: torch.Tensor, H: torch.Tensor, size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """Maps of view 0 resampled on view 1's grid (bilinear), for homographies of the images.

    Args:
        maps0: (B, C, h, w) maps of images of ``size`` (W, H) pixels (any head resolution).
        H: (B, 3, 3) homographies from view-0 image pixels to view-1 image pixels (the
            convention of ``cv2.warpPerspective``: pixel centres at integers).
    Returns:
        (B, C, h, w) warped maps, and (B, 1, h, w) bool: the pixels whose source lies in view 0.
    """
    b, _, h, w = maps0.shape
    W, Hh = size
    dev = maps0.device
    ys, xs = torch.meshgrid(
        (torch.arange(h, device=dev) + 0.5) * Hh / h - 0.5,
        (torch.arange(w, device=dev) + 0.5) * W / w - 0.5,
        indexing="ij",
    )
    pts = torch.stack([xs, ys, torch.ones_like(xs)], -1).reshape(1, -1, 3)  # view-1 pixels
    src = pts @ torch.linalg.inv(H.double()).to(maps0.dtype).transpose(1, 2)  # (B, hw, 3)
    xy = src[..., :2] / src[..., 2:].clamp_min(1e-9)
    grid = torch.stack([2 * (xy[..., 0] + 0.5) / W - 1, 2 * (xy[..., 1] + 0.5) / Hh - 1], -1)
    grid = grid.reshape(b, h, w, 2)
    valid = (grid.abs() <= 1).all(-1) & (src[..., 2].reshape(b, h, w) > 0)
    warped = F.grid_sample(maps0, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return warped, valid[:, None]


def consistency_loss(
    logits0: torch.Tensor, logits1: torch.Tensor, H: torch.Tensor, size: tuple[int, int], floor: float = 0.1
) -> torch.Tensor:
    """Cross-view consistency of a detection map on homography pairs.

    The view-0 probabilities are warped onto view 1 (``warp_to_view``); both are
    max-pooled over 3x3 (a one-pixel tolerance for the resampling); the loss is the mean
    squared difference over the pixels inside both views where either is above ``floor``,
    per pair, then over the batch. Gradients reach both views.

    Args:
        logits0, logits1: (B, 1, h, w) logits of the two views; H: (B, 3, 3) view 0 -> 1
            image pixels; size: (W, H) of the images.
    Returns:
        a scalar (0 when the maps agree, or when no pixel is above ``floor``).
    """
    p0, valid = warp_to_view(torch.sigmoid(logits0), H, size)
    p1 = torch.sigmoid(logits1)
    p0, p1 = (F.max_pool2d(p, 3, 1, 1) for p in (p0, p1))
    active = valid & (torch.maximum(p0, p1).detach() > floor)
    return _per_sample_mean((p0 - p1) ** 2, active)


def triplet_loss(
    desc_a: torch.Tensor, desc_b: torch.Tensor, matches: torch.Tensor, margin: float = 0.5
) -> torch.Tensor:
    """Hardest-negative triplet loss from A to B (Eq. 8).

    Args:
        desc_a: (N, D), desc_b: (M, D) unit descriptors.
        matches: (K, 2) int pairs (i in A, j in B) of corresponding lines.
    Returns:
        mean over the K anchors of [m - d_i.d_i+ + max_{j != i+} d_i.d_j]_+ (0 if K = 0).
    """
    if len(matches) == 0 or len(desc_b) < 2:
        return desc_a.sum() * 0 + desc_b.sum() * 0
    sim = desc_a[matches[:, 0]] @ desc_b.T  # (K, M)
    pos = sim.gather(1, matches[:, 1:2]).squeeze(1)
    neg = sim.scatter(1, matches[:, 1:2], -2.0).max(1).values
    return F.relu(margin - pos + neg).mean()


def symmetric_triplet(
    desc_a: torch.Tensor, desc_b: torch.Tensor, matches: torch.Tensor, margin: float = 0.5
) -> torch.Tensor:
    """T(A, B) + T(B, A)."""
    return triplet_loss(desc_a, desc_b, matches, margin) + triplet_loss(desc_b, desc_a, matches.flip(1), margin)


def descriptor_loss(
    static: tuple, dynamic: tuple | None, epoch: float, epochs: float, cfg: LossConfig = LossConfig()
) -> dict[str, torch.Tensor]:
    """L_d (Eq. 9): lambda_D (T^D(A,B) + T^D(B,A)) + lambda_S (T^S(A,B) + T^S(B,A)),
    lambda_D = sqrt(e / E), lambda_S = 1 - lambda_D.

    ``static`` and ``dynamic`` are (desc_a, desc_b, matches) triples (dynamic may be None).
    """
    lam_d = min(max(epoch / max(epochs, 1e-9), 0.0), 1.0) ** 0.5
    t_s = symmetric_triplet(*static, margin=cfg.margin)
    t_d = symmetric_triplet(*dynamic, margin=cfg.margin) if dynamic is not None else t_s * 0
    if dynamic is None:
        lam_d = 0.0
    return {"static": t_s, "dynamic": t_d, "total": lam_d * t_d + (1 - lam_d) * t_s}


def total_loss(det_a: dict, det_b: dict | None, desc: dict | None, cfg: LossConfig = LossConfig()) -> torch.Tensor:
    """L(A, B) = lambda_p (L_p(A) + L_p(B)) + lambda_d L_d(A, B) (Eq. 4, top)."""
    total = cfg.w_detector * (det_a["total"] + (det_b["total"] if det_b is not None else 0))
    if desc is not None:
        total = total + cfg.w_descriptor * desc["total"]
    return total
