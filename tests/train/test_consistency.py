"""Cross-view consistency: warping maps between homographic views, the consistency loss,
unlabelled photos as training items, and the detector loss on one view of each pair."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from elsd_core.model.elsd import ELSD
from elsd_core.train.config import load_train_config
from elsd_core.train.data import build_datasets, collate
from elsd_core.train.loop import Trainer
from elsd_core.train.losses import consistency_loss, detector_loss, warp_to_view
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
]


def shift(dx: float, dy: float) -> torch.Tensor:
    return torch.tensor([[1.0, 0, dx], [0, 1, dy], [0, 0, 1]])[None]


def blob(h: int, w: int, x: int, y: int) -> torch.Tensor:
    m = torch.full((1, 1, h, w), -6.0)
    m[0, 0, y, x] = 4.0
    return m


def test_warp_moves_maps_with_the_homography_and_marks_the_outside():
    maps = torch.zeros(1, 1, 32, 32)
    maps[0, 0, 10, 12] = 1.0
    # image 64x64, head 32x32: 8 image pixels to the right are 4 head pixels
    warped, valid = warp_to_view(maps, shift(8, -4), (64, 64))
    assert warped.shape == (1, 1, 32, 32) and valid.shape == (1, 1, 32, 32)
    assert torch.nonzero(warped[0, 0] > 0.99).tolist() == [[8, 16]]
    # outside view 0: the left 8 image px (4 head px) and the bottom 4 (2 head px)
    inside = torch.zeros(32, 32, dtype=torch.bool)
    inside[:30, 4:] = True
    assert torch.equal(valid[0, 0], inside)


def test_consistency_is_zero_for_agreeing_views_and_grows_when_they_disagree():
    a = blob(32, 32, 12, 10)
    moved = blob(32, 32, 16, 8)  # a's blob seen through shift(8, -4)
    assert consistency_loss(a, a, torch.eye(3)[None], (64, 64)).item() == 0.0
    agree = consistency_loss(a, moved, shift(8, -4), (64, 64))
    wrong = consistency_loss(a, moved, torch.eye(3)[None], (64, 64))
    assert agree.item() < 1e-6 < wrong.item()
    a.requires_grad_(True)
    moved.requires_grad_(True)
    consistency_loss(a, moved, shift(4, -4), (64, 64)).backward()  # half a head pixel off
    assert a.grad.abs().sum() > 0 and moved.grad.abs().sum() > 0  # both views learn
    low = torch.full((1, 1, 32, 32), -9.0)  # nothing above the floor: nothing to agree on
    assert consistency_loss(low, low + 1, shift(2, 2), (64, 64)).item() == 0.0


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    root = tmp_path_factory.mktemp("photos")
    for i in range(2):
        img = np.full((48, 80, 3), 30, np.uint8)
        cv2.rectangle(img, (10 + 5 * i, 8), (60, 40), (200, 190, 180), -1)
        cv2.imwrite(str(root / f"p{i}.png"), img)
    return root


def config(photos, *extra):
    return load_train_config(
        "synthetic-tiny",
        TINY
        + [
            f"data.unlabelled_root={photos}",
            "data.unlabelled_length=3",
            "loss.w_consistency=100",
            "loss.consistency_floor=0",
            *extra,
        ],
    )  # untrained: low maps


def test_unlabelled_photos_become_pairs_without_lines(photos):
    train = build_datasets(config(photos))
    assert len(train) == 2 + 3
    labelled = [train[i]["labelled"] for i in range(len(train))]
    assert labelled == [True, True, False, False, False]
    item = train[3]
    assert item["image0"].shape == item["image1"].shape == (64, 64, 3)
    assert item["lines0"].shape == (0, 2, 2) and item["H"].shape == (3, 3)
    batch = collate([train[i] for i in range(len(train))])
    assert batch["labelled"].tolist() == labelled and batch["H"].shape == (5, 3, 3)


def test_unlabelled_photos_need_the_consistency_loss_and_pairs(photos, tmp_path):
    with pytest.raises(ValueError, match="w_consistency"):
        build_datasets(config(photos, "loss.w_consistency=0"))
    with pytest.raises(ValueError, match=r"data.pairs=true"):
        build_datasets(config(photos, "data.pairs=false"))
    with pytest.raises(ValueError, match="unlabelled_length"):
        build_datasets(config(photos, "data.unlabelled_length=0"))
    with pytest.raises(ValueError, match="no images"):
        build_datasets(config(photos, f"data.unlabelled_root={tmp_path}"))


def _step_losses(cfg, items):
    torch.manual_seed(0)
    model = ELSD(cfg.model)
    step = TrainStep(model, cfg, torch.device("cpu"))
    batch = collate(items)
    return step(batch, 0), model, batch


def test_unlabelled_items_get_only_the_consistency_loss(photos):
    cfg = config(photos)
    train = build_datasets(cfg)
    out, _, _ = _step_losses(cfg, [train[3], train[4]])
    assert out["mid"].item() == 0.0 and out["geo"].item() == 0.0
    assert out["consistency"].item() > 0
    assert out["total"].item() == pytest.approx(0.9 * 100 * out["consistency"].item(), rel=1e-5)


def test_detector_loss_on_the_first_view_only(photos):
    cfg = config(photos, "loss.detector_views=1", "loss.w_consistency=0", "data.unlabelled_root=''")
    train = build_datasets(cfg)
    out, model, batch = _step_losses(cfg, [train[0], train[1]])
    with torch.no_grad():  # the same batch (BatchNorm in training mode), view 0's maps
        maps = model(torch.cat([batch["image0"], batch["image1"]]), descriptors=False)
    ref = detector_loss({k: v[:2] for k, v in maps.items()}, batch["targets0"], cfg.loss)
    assert out["mid"].item() == pytest.approx(ref["mid"].item(), rel=1e-4)
    assert out["total"].item() == pytest.approx(0.9 * ref["total"].item(), rel=1e-4)


def test_training_with_unlabelled_photos_logs_the_consistency(photos, tmp_path):
    trainer = Trainer(config(photos, "val_every=0"), tmp_path / "run", progress=False)
    trainer.fit()
    log = (tmp_path / "run" / "metrics.jsonl").read_text()
    assert '"consistency"' in log


def test_detector_views_must_be_one_or_two(photos):
    with pytest.raises(ValueError, match="detector_views"):
        TrainStep(ELSD(config(photos).model), config(photos, "loss.detector_views=3"), torch.device("cpu"))
