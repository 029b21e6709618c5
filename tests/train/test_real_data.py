"""Training on real labelled photos: YorkUrban's own layout, held-out validation images,
crops at the inference scale, and a second (synthetic) source mixed into each epoch."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.io import savemat

from elsd_core.train.config import load_train_config
from elsd_core.train.data import build_datasets, validation_samples
from elsd_core.train.loop import Trainer

TINY = [
    "model.input_size=96",
    "data.val_length=8",
    "optim.batch_size=2",
    "optim.epochs=1",
    "data.workers=0",
    "log_every=1",
    "data.pairs=false",
]
NAMES = ["P001", "P002", "P003", "P004"]


@pytest.fixture(scope="module")
def york(tmp_path_factory):
    """Four 160x120 YorkUrban-layout photos, each a bright rectangle with its 4 edges."""
    root = tmp_path_factory.mktemp("york")
    for i, name in enumerate(NAMES):
        img = np.full((120, 160, 3), 20, np.uint8)
        x0, y0, x1, y1 = 20 + 5 * i, 15 + 3 * i, 120, 90
        cv2.rectangle(img, (x0, y0), (x1, y1), (220, 210, 200), -1)
        (root / name).mkdir()
        cv2.imwrite(str(root / name / f"{name}.jpg"), img)
        a, b, c, d = x0 - 0.5, y0 - 0.5, x1 + 0.5, y1 + 0.5
        ends = [[a, b], [c, b], [c, b], [c, d], [c, d], [a, d], [a, d], [a, b]]
        savemat(str(root / name / f"{name}LinesAndVP.mat"), {"lines": np.array(ends, float)})
    return root


def config(york, *extra):
    return load_train_config(
        "synthetic-tiny", TINY + ["data.dataset=york", f"data.root={york}", "data.holdout=[P002]", *extra]
    )


def test_holdout_images_validate_and_stay_out_of_training(york):
    cfg = config(york, "data.repeat=3", "data.flips=false", "data.rotate=false")
    train = build_datasets(cfg)
    assert len(train) == 3 * 3  # the three photos outside the holdout, three times each
    source, n = validation_samples(cfg)
    assert n == 1
    image, lines = source(0)
    assert image.shape == (120, 160, 3) and lines.shape == (4, 2, 2)
    assert lines[:, :, 0].min() == pytest.approx(24.5)  # P002's rectangle starts at x = 25
    # Training sees the left edges of P001, P003 and P004 (x0 = 20, 30, 35 at scale
    # 96 / 160, pixel centres at integers), never P002's (x0 = 25).
    left = {round(float(train[i]["lines0"][..., 0].min()), 1) for i in range(len(train))}
    assert left == {round(x * 96 / 160 - 0.5, 1) for x in (20, 30, 35)}


def test_york_validation_needs_a_holdout_and_known_names(york):
    with pytest.raises(ValueError, match="no validation split"):
        validation_samples(load_train_config("synthetic-tiny", TINY + ["data.dataset=york", f"data.root={york}"]))
    with pytest.raises(ValueError, match="P999"):
        validation_samples(config(york, "data.holdout=[P999]"))
    with pytest.raises(ValueError, match="needs a folder"):
        build_datasets(load_train_config("synthetic-tiny", TINY + ["data.dataset=york"]))


def test_crops_at_the_inference_scale(york):
    cfg = config(york, "data.crop=64", "model.keep_aspect=true", "model.length_norm=32")
    train = build_datasets(cfg)
    item = train[0]
    assert item["image0"].shape == (64, 64, 3)
    assert item["targets0"]["mid"].shape == (32, 32)  # head of the crop, not of input_size
    lines = item["lines0"]
    assert lines.min() >= 0 and lines.max() <= 63  # clipped to the crop
    with pytest.raises(ValueError, match=r"model.length_norm=32"):
        build_datasets(config(york, "data.crop=64"))


def test_mixed_source_adds_items_each_epoch(york):
    cfg = config(york, "data.mix_dataset=synthetic", "data.mix_length=2")
    train = build_datasets(cfg)
    assert len(train) == 3 + 2
    train.set_epoch(0)
    a = train[3]["image0"]
    train.set_epoch(1)
    b = train[3]["image0"]
    assert a.shape == (96, 96, 3) and not np.array_equal(a, b)  # fresh scenes every epoch
    with pytest.raises(ValueError, match="mix_length"):
        build_datasets(config(york, "data.mix_dataset=synthetic"))


def test_train_on_york_validates_on_the_holdout(york, tmp_path):
    cfg = config(
        york,
        "data.crop=64",
        "model.keep_aspect=true",
        "model.length_norm=32",
        "data.mix_dataset=synthetic",
        "data.mix_length=1",
    )
    trainer = Trainer(cfg, tmp_path / "run", progress=False)
    state = trainer.fit()
    assert state.epoch == 1 and state.global_step == 2
    log = (tmp_path / "run" / "metrics.jsonl").read_text()
    assert '"val_sAP10"' in log and (tmp_path / "run" / "best.pt").is_file()
    from elsd_core.inference.detector import Detector

    det = Detector(tmp_path / "run" / "best.pt", device="cpu")
    assert det.config.keep_aspect and det.config.input_shape(160, 120) == (96, 64)


def test_a_missing_data_folder_names_its_setting(york, tmp_path):
    with pytest.raises(ValueError, match=r"^data\.mix_root: .*does not exist"):
        build_datasets(
            config(york, "data.mix_dataset=wireframe", "data.mix_length=4", f"data.mix_root={tmp_path / 'no-mix'}")
        )
    with pytest.raises(ValueError, match=r"^data\.root: .*does not exist"):
        build_datasets(config(york, f"data.root={tmp_path / 'no-york'}"))
