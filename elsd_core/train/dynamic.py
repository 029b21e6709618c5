"""Dynamic lines for the descriptor loss (paper Sec. 3.4): the detector's own predictions
that lie close to a GT line, each labelled with that GT line, one per GT line."""

from __future__ import annotations

import torch


def squared_endpoint_distance(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """sAP's distance: min over endpoint orders of the summed squared endpoint distances.
    pred (P, 2, 2), gt (G, 2, 2) -> (P, G)."""
    d1 = ((pred[:, None] - gt[None]) ** 2).sum((-1, -2))
    d2 = ((pred[:, None] - gt[None].flip(-2)) ** 2).sum((-1, -2))
    return torch.minimum(d1, d2)


def label_dynamic(
    pred: torch.Tensor, gt: torch.Tensor, max_distance: float, scale: float = 1.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Keep, per GT line, the closest prediction within ``max_distance``.

    Args:
        pred: (P, 2, 2) predicted segments; gt: (G, 2, 2) GT, same frame.
        max_distance: threshold on the squared endpoint distance after multiplying
            coordinates by ``scale`` (e.g. 128 / head size to use sAP units).
    Returns:
        (kept predictions (K, 2, 2), their GT indices (K,)).
    """
    if len(pred) == 0 or len(gt) == 0:
        return pred[:0], torch.zeros(0, dtype=torch.long, device=pred.device)
    d = squared_endpoint_distance(pred * scale, gt * scale)  # (P, G)
    best_d, best_p = d.min(0)  # the closest prediction of each GT line
    ok = best_d < max_distance
    gt_idx = torch.nonzero(ok).squeeze(1)
    return pred[best_p[gt_idx]], gt_idx


def dynamic_matches(gt_idx_a: torch.Tensor, gt_idx_b: torch.Tensor, gt_matches: torch.Tensor) -> torch.Tensor:
    """Correspondences between dynamic lines of A and B: a pair matches when their GT lines
    match. gt_idx_a (Ka,), gt_idx_b (Kb,), gt_matches (M, 2) -> (K, 2) indices into the
    dynamic lines."""
    if len(gt_idx_a) == 0 or len(gt_idx_b) == 0 or len(gt_matches) == 0:
        return torch.zeros(0, 2, dtype=torch.long, device=gt_idx_a.device)
    n = int(max(gt_idx_a.max(), gt_idx_b.max(), gt_matches.max())) + 1
    pos_a = torch.full((n,), -1, dtype=torch.long, device=gt_idx_a.device)
    pos_b = pos_a.clone()
    pos_a[gt_idx_a] = torch.arange(len(gt_idx_a), device=gt_idx_a.device)
    pos_b[gt_idx_b] = torch.arange(len(gt_idx_b), device=gt_idx_b.device)
    pairs = torch.stack([pos_a[gt_matches[:, 0]], pos_b[gt_matches[:, 1]]], 1)
    return pairs[(pairs >= 0).all(1)]
