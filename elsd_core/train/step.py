"""One training step's losses as a module, so DistributedDataParallel sees every parameter
use (the dense maps and the line pooling) inside one ``forward``."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from elsd_core.geometry.lines import rescale_segments
from elsd_core.inference.decode import decode
from elsd_core.train.config import TrainConfig
from elsd_core.train.dynamic import dynamic_matches, label_dynamic
from elsd_core.train.losses import consistency_loss, descriptor_loss, detector_loss, distill_loss, total_loss


class TrainStep(nn.Module):
    """``forward(batch, epoch)`` -> dict of loss terms with ``total``:
    lambda_p (L_p(A) + L_p(B)) + lambda_d L_d(A, B) (paper Sec. 3.5), plus
    ``w_consistency`` times the cross-view consistency of the midpoint maps on pairs. The
    detector loss covers the labelled items only (``batch["labelled"]``); with a teacher
    (``cfg.distill_from``), ``w_distill`` times :func:`distill_loss` covers every item."""

    def __init__(self, model: nn.Module, cfg: TrainConfig, device: torch.device) -> None:
        super().__init__()
        if cfg.loss.detector_views not in (1, 2):
            raise ValueError(f"loss.detector_views must be 1 or 2, got {cfg.loss.detector_views}")
        self.model, self.cfg, self.device = model, cfg, device
        self.teacher = _teacher(cfg, device) if cfg.distill_from else None

    def forward(self, batch: dict, epoch: int) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        pairs = "image1" in batch
        use_desc = cfg.model.descriptor and pairs and epoch >= cfg.descriptor_from_epoch
        images = torch.cat([batch["image0"], batch["image1"]]) if pairs else batch["image0"]
        images = images.to(self.device)
        if cfg.channels_last:
            images = images.contiguous(memory_format=torch.channels_last)
        targets = batch["targets0"]
        if pairs:
            targets = {k: torch.cat([batch["targets0"][k], batch["targets1"][k]]) for k in targets}
        targets = {k: v.to(self.device) for k, v in targets.items()}
        maps = self.model(images, descriptors=use_desc)
        both = pairs and cfg.loss.detector_views == 2
        det = self._detector_losses(maps, targets, batch, pairs, both)
        # L_p(A) + L_p(B): the batch mean covers both images of each pair.
        det_total = dict(det, total=det["total"] * (2 if both else 1))
        out = {k: v.detach() for k, v in det.items() if k != "total"}
        if pairs and cfg.loss.w_consistency > 0:
            b, _, h, w = batch["image0"].shape
            logits = maps["mid_logits"]
            cons = consistency_loss(
                logits[:b], logits[b:], batch["H"].to(self.device), (w, h), cfg.loss.consistency_floor
            )
            det_total["total"] = det_total["total"] + cfg.loss.w_consistency * cons
            out["consistency"] = cons.detach()
        if self.teacher is not None and cfg.loss.w_distill > 0:
            with torch.no_grad():
                teacher = self.teacher(images, descriptors=False)
            dist = distill_loss(maps, teacher, cfg.loss.distill_mid)
            det_total["total"] = det_total["total"] + cfg.loss.w_distill * dist["total"]
            out.update(distill_mid=dist["mid"].detach(), distill_reg=dist["reg"].detach())
        desc = None
        if use_desc:
            desc = self._descriptor_losses(batch, maps, epoch)
            out.update(desc_static=desc["static"].detach(), desc_dynamic=desc["dynamic"].detach())
        if cfg.train_parts == "descriptor":  # the detector is frozen: its loss is only logged
            out["total"] = desc["total"] if desc is not None else det_total["total"] * 0
        else:
            out["total"] = total_loss(det_total, None, desc, cfg.loss)
        return out

    def _detector_losses(self, maps: dict, targets: dict, batch: dict, pairs: bool, both: bool) -> dict:
        """``detector_loss`` over the labelled items (of pairs: both views, or with
        ``both`` False the first only); zeros when the batch has none."""
        b = len(batch["image0"])
        labelled = batch.get("labelled", torch.ones(b, dtype=torch.bool))
        if bool(labelled.all()) and (both or not pairs):
            return detector_loss(maps, targets, self.cfg.loss)
        idx = torch.nonzero(labelled).flatten().to(self.device)
        if both:
            idx = torch.cat([idx, idx + b])
        if len(idx) == 0:  # the same terms, all zero
            return {k: v * 0 for k, v in detector_loss(maps, targets, self.cfg.loss).items()}
        return detector_loss(
            {k: v[idx] for k, v in maps.items()}, {k: v[idx] for k, v in targets.items()}, self.cfg.loss
        )

    def _descriptor_losses(self, batch: dict, maps: dict, epoch: int) -> dict:
        """Static (GT) and dynamic (predicted, close to GT) triplet losses, batch mean."""
        cfg = self.cfg
        s, head = batch["image0"].shape[-1], maps["desc_map"].shape[-1]  # square items
        b = len(batch["lines0"])

        def to_head(lines: torch.Tensor) -> torch.Tensor:
            return torch.from_numpy(rescale_segments(lines.numpy().astype(np.float32), (s, s), (head, head))).to(
                self.device
            )

        gt = [to_head(l) for l in batch["lines0"]] + [to_head(l) for l in batch["lines1"]]
        static = self.model.describe(maps["desc_map"], gt)
        with torch.no_grad():
            dec = decode({k: v.detach() for k, v in maps.items()}, cfg.model.decode, cfg.model.length_norm)
        dyn_lines, dyn_gt = [], []
        for i in range(2 * b):
            pred = dec["lines"][i][dec["valid"][i]]
            kept, gt_idx = label_dynamic(pred, gt[i], cfg.dynamic_max_distance, 128.0 / head)
            dyn_lines.append(kept)
            dyn_gt.append(gt_idx)
        dynamic = self.model.describe(maps["desc_map"], dyn_lines)
        losses = []
        for i in range(b):
            m = batch["matches"][i].to(self.device)
            dm = dynamic_matches(dyn_gt[i], dyn_gt[b + i], m)
            losses.append(
                descriptor_loss(
                    (static[i], static[b + i], m), (dynamic[i], dynamic[b + i], dm), epoch, cfg.optim.epochs, cfg.loss
                )
            )
        return {k: torch.stack([l[k] for l in losses]).mean() for k in losses[0]}


def _teacher(cfg: TrainConfig, device: torch.device) -> _Frozen:
    """The frozen teacher network of ``cfg.distill_from``, in eval mode, not a submodule
    (its weights are neither trained nor saved)."""
    from elsd_core.model.checkpoint import load_model, resolve_model

    net, teacher_cfg, _ = load_model(resolve_model(cfg.distill_from), device)
    if teacher_cfg.angle_encoding != cfg.model.angle_encoding:
        raise ValueError(
            f"distill_from {cfg.distill_from}: its angle encoding "
            f"({teacher_cfg.angle_encoding}) differs from this run's "
            f"({cfg.model.angle_encoding})"
        )
    net = net.float().eval().requires_grad_(False)
    if cfg.channels_last:
        net = net.to(memory_format=torch.channels_last)
    return _Frozen(net)


class _Frozen:
    """Holds a network outside the module tree (so DDP and state_dict skip it)."""

    def __init__(self, net: nn.Module) -> None:
        self.net = net

    def __call__(self, *args, **kwargs):
        return self.net(*args, **kwargs)
