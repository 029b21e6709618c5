"""Distillation: the loss between a student's and a teacher's detector maps, and training
with a teacher checkpoint (distill_from), unlabelled photos included."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from elsd_core.model.checkpoint import save_checkpoint
from elsd_core.model.elsd import ELSD
from elsd_core.train.config import load_train_config
from elsd_core.train.data import build_datasets, collate
from elsd_core.train.loop import Trainer
from elsd_core.train.losses import distill_loss
from elsd_core.train.step import TrainStep

TINY = [
    "model.input_size=64",
    "data.val_length=2",
    "optim.batch_size=2",
    "optim.epochs=1",
    "data.workers=0",
    "log_every=1",
    "data.train_length=2",
    "descriptor_from_epoch=9",
    "data.pairs=false",
]


def maps(seed: int) -> dict[str, torch.Tensor]:
    torch.manual_seed(seed)
    return ELSD(load_train_config("synthetic-tiny", TINY).model).eval()(torch.rand(2, 3, 64, 64), descriptors=False)


def test_distill_loss_is_zero_for_the_teachers_maps_and_grows_apart():
    teacher = {k: v.detach() for k, v in maps(0).items()}
    same = distill_loss(teacher, teacher)
    assert abs(same["mid"].item()) < 1e-6 and same["reg"].item() == 0.0
    other = maps(1)
    other["mid_logits"] = other["mid_logits"] + 2.0  # untrained maps sit at the prior: move
    apart = distill_loss(other, teacher)
    assert apart["mid"].item() > 1e-2 and apart["reg"].item() > 1e-3
    assert apart["total"].item() == pytest.approx(25 * apart["mid"].item() + apart["reg"].item())
    heavy = distill_loss(other, teacher, w_mid=100.0)["total"].item()
    assert heavy == pytest.approx(100 * apart["mid"].item() + apart["reg"].item(), rel=1e-5)
    apart["total"].backward()  # only the student's maps carry gradients
    moved = {k: v.clone() for k, v in teacher.items()}
    moved["offset"] = moved["offset"] + 0.5  # half a head pixel everywhere
    assert distill_loss(moved, teacher)["reg"].item() == pytest.approx(1.0, rel=1e-4)


@pytest.fixture()
def teacher_ckpt(tmp_path):
    cfg = load_train_config("synthetic-tiny", TINY)
    torch.manual_seed(3)
    return save_checkpoint(tmp_path / "teacher.pt", ELSD(cfg.model), cfg.model)


def test_a_step_with_a_teacher_adds_its_weighted_loss(teacher_ckpt):
    cfg = load_train_config(
        "synthetic-tiny", TINY + [f"distill_from={teacher_ckpt}", "loss.w_distill=2", "loss.distill_mid=40"]
    )
    plain = load_train_config("synthetic-tiny", TINY)
    items = [build_datasets(cfg)[i] for i in range(2)]
    torch.manual_seed(0)
    model = ELSD(cfg.model)
    step = TrainStep(model, cfg, torch.device("cpu"))
    # the teacher is neither trained nor saved with the student
    assert set(dict(step.named_parameters())) == {f"model.{k}" for k, _ in model.named_parameters()}
    out = step(collate(items), 0)
    ref = TrainStep(model, plain, torch.device("cpu"))(collate(items), 0)
    dist = 40 * out["distill_mid"].item() + out["distill_reg"].item()
    assert dist > 0
    assert out["total"].item() == pytest.approx(ref["total"].item() + 0.9 * 2 * dist, rel=1e-4)


def test_teacher_must_share_the_angle_encoding(teacher_ckpt):
    cfg = load_train_config(
        "synthetic-tiny", TINY + [f"distill_from={teacher_ckpt}", "loss.w_distill=1", "model.angle_encoding=direct"]
    )
    with pytest.raises(ValueError, match="angle encoding"):
        TrainStep(ELSD(cfg.model), cfg, torch.device("cpu"))


def test_training_on_unlabelled_photos_with_a_teacher(teacher_ckpt, tmp_path):
    photos = tmp_path / "photos"
    photos.mkdir()
    for i in range(2):
        img = np.full((48, 80, 3), 30, np.uint8)
        cv2.rectangle(img, (10 + 5 * i, 8), (60, 40), (200, 190, 180), -1)
        cv2.imwrite(str(photos / f"p{i}.png"), img)
    extra = [f"data.unlabelled_root={photos}", "data.unlabelled_length=2", "val_every=0"]
    with pytest.raises(ValueError, match="distill_from"):
        build_datasets(load_train_config("synthetic-tiny", TINY + extra))
    cfg = load_train_config("synthetic-tiny", TINY + extra + [f"distill_from={teacher_ckpt}", "loss.w_distill=1"])
    assert len(build_datasets(cfg)) == 4
    Trainer(cfg, tmp_path / "run", progress=False).fit()
    log = (tmp_path / "run" / "metrics.jsonl").read_text()
    assert '"distill_mid"' in log and '"distill_reg"' in log
