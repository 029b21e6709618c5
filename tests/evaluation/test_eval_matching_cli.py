"""`elsd eval --task matching` on a tiny synthetic ScanNet sequence and homography pairs."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from elsd_cli.app import app

KEYS = {"precision", "recall", "f_score", "ap", "n_pairs", "method", "dataset", "pairs"}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """8 frames at 160x120 and a random tiny model that keeps 60 lines (threshold 0)."""
    import dataclasses

    import torch

    from elsd_core.data.synthetic.writers import write_scannet
    from elsd_core.model.checkpoint import save_checkpoint
    from elsd_core.model.config import preset
    from elsd_core.model.elsd import ELSD

    root = tmp_path_factory.mktemp("evalm")
    write_scannet(root / "scans", frames=8, seed=0, color_size=(160, 120), invalid_fraction=0.0)
    cfg = preset("tiny")
    cfg = dataclasses.replace(cfg, decode=dataclasses.replace(cfg.decode, threshold=0.0, max_lines=60))
    torch.manual_seed(0)
    ckpt = save_checkpoint(root / "rand.pt", ELSD(cfg).eval(), cfg)
    return root, ckpt


def _run(*args):
    r = CliRunner().invoke(app, ["eval", "--task", "matching", *map(str, args)])
    return r, r.output


def test_lbd_on_scannet_writes_json_and_plots(data, tmp_path):
    root, ckpt = data
    out, plots, pairs = tmp_path / "m.json", tmp_path / "plots", tmp_path / "pairs.txt"
    r, text = _run(
        "--dataset",
        "scannet",
        "--data-root",
        root / "scans",
        "--method",
        "lbd",
        "--model",
        ckpt,
        "--input-size",
        128,
        "--limit",
        4,
        "--json",
        out,
        "--plot-dir",
        plots,
        "--pairs",
        pairs,
    )
    assert r.exit_code == 0, text
    assert "precision" in text and "lbd" in text
    s = json.loads(out.read_text())
    assert KEYS <= set(s) and s["method"] == "lbd" and s["dataset"] == "scannet"
    assert s["n_pairs"] == 4 == len(s["pairs"])
    assert all(p["n_lines0"] == 60 and p["n_lines1"] == 60 for p in s["pairs"])
    assert s["n_gt"] > 0 and 0 <= s["precision"] <= 100 and 0 <= s["recall"] <= 100
    assert s["n_pred"] == sum(p["n_pred"] for p in s["pairs"])
    # pooled and per-pair values recomputed from the counts: correct / predicted, correct / GT
    n_correct, n_pred, n_gt = (sum(p[k] for p in s["pairs"]) for k in ("n_correct", "n_pred", "n_gt"))
    assert (s["n_correct"], s["n_gt"]) == (n_correct, n_gt)
    assert s["precision"] == pytest.approx(100 * n_correct / n_pred, abs=0.006)
    assert s["recall"] == pytest.approx(100 * n_correct / n_gt, abs=0.006)
    for p in s["pairs"]:
        assert p["precision"] == pytest.approx(100 * p["n_correct"] / max(p["n_pred"], 1), abs=0.006)
        assert p["recall"] == pytest.approx(100 * p["n_correct"] / max(p["n_gt"], 1), abs=0.006)
    assert len(list(plots.glob("*.png"))) == 4
    # the selected pairs were written; a second run reads them and gives the same numbers
    assert len(pairs.read_text().splitlines()) == 4
    out2 = tmp_path / "m2.json"
    r, text = _run(
        "--dataset",
        "scannet",
        "--data-root",
        root / "scans",
        "--method",
        "lbd",
        "--model",
        ckpt,
        "--input-size",
        128,
        "--json",
        out2,
        "--pairs",
        pairs,
    )
    assert r.exit_code == 0, text
    core = ("name0", "name1", "n_gt", "n_pred", "n_correct", "precision", "recall")
    again = json.loads(out2.read_text())["pairs"]
    assert [[p[k] for k in core] for p in again] == [[p[k] for k in core] for p in s["pairs"]]


def test_elsd_random_tiny_on_scannet(data, tmp_path):
    root, _ = data
    out = tmp_path / "e.json"
    r, text = _run(
        "--dataset",
        "scannet",
        "--data-root",
        root / "scans",
        "--method",
        "elsd",
        "--model",
        "random:tiny",
        "--input-size",
        128,
        "--limit",
        2,
        "--json",
        out,
    )
    assert r.exit_code == 0, text
    s = json.loads(out.read_text())
    assert s["method"] == "elsd" and s["n_pairs"] == 2
    assert "random:tiny" in s["description"]


def test_elsd_descriptors_with_lines(data, tmp_path):
    root, ckpt = data
    out = tmp_path / "e.json"
    r, text = _run(
        "--dataset",
        "scannet",
        "--data-root",
        root / "scans",
        "--method",
        "elsd",
        "--model",
        ckpt,
        "--input-size",
        128,
        "--limit",
        2,
        "--json",
        out,
    )
    assert r.exit_code == 0, text
    s = json.loads(out.read_text())
    assert s["n_pred"] > 0 and all(p["n_lines0"] == 60 for p in s["pairs"])


def test_lbd_lsd_on_homography_pairs(data, tmp_path):
    """LBD on its own LSD lines under an exact warp: far better than chance."""
    root, _ = data
    out = tmp_path / "h.json"
    r, text = _run(
        "--dataset", "homography", "--data-root", root / "scans", "--method", "lbd-lsd", "--limit", 4, "--json", out
    )
    assert r.exit_code == 0, text
    s = json.loads(out.read_text())
    assert s["dataset"] == "homography" and s["n_pairs"] == 4
    assert s["n_gt"] >= 40 and s["precision"] > 30, s


@pytest.mark.parametrize(
    "args, message",
    [
        (["--dataset", "scannet", "--data-root", "{tmp}/missing"], "no scannet data"),
        (["--dataset", "scannet", "--data-root", "{tmp}"], "no ScanNet scene"),
        (["--dataset", "homography", "--data-root", "{tmp}"], "no images"),
        (["--dataset", "wireframe", "--data-root", "{tmp}"], "needs --dataset scannet"),
        (["--dataset", "scannet", "--data-root", "{tmp}", "--method", "lsd"], "needs --method"),
        (["--dataset", "scannet", "--data-root", "{root}", "--pairs", "{tmp}/bad.txt"], "bad pair list"),
        (["--dataset", "homography", "--data-root", "{root}", "--pairs", "{tmp}/bad.txt"], "--pairs is for"),
        (["--dataset", "scannet", "--data-root", "{root}", "--method", "lbd-lsd", "--rotation"], "No such option"),
    ],
)
def test_bad_usage_is_one_line_exit_2(data, tmp_path, args, message):
    root, _ = data
    (tmp_path / "bad.txt").write_text("a.jpg b.jpg\n")
    args = [a.format(tmp=tmp_path, root=root / "scans") for a in args]
    r, text = _run(*args)
    assert r.exit_code == 2, text
    assert message in text


def test_matching_options_need_the_task(data):
    root, _ = data
    r = CliRunner().invoke(app, ["eval", "--dataset", "scannet", "--data-root", str(root)])
    assert r.exit_code == 2 and "--task matching" in r.output


def test_output_dir_predictions_first_then_scoring(data, tmp_path, monkeypatch):
    """--output-dir: config.json, predictions.h5 and summary.json; a re-run scores the stored
    predictions without running the method; another method in the folder is refused."""
    root, _ = data
    out = tmp_path / "run"
    base = ["--dataset", "homography", "--data-root", root / "scans", "--limit", 3, "--output-dir", out]
    r, text = _run(*base, "--method", "lbd-lsd")
    assert r.exit_code == 0, text
    assert {p.name for p in out.iterdir()} == {"config.json", "predictions.h5", "summary.json"}
    assert json.loads((out / "config.json").read_text())["task"] == "matching"
    first = json.loads((out / "summary.json").read_text())["summary"]
    assert first["n_pairs"] == 3

    from elsd_core.evaluation import matching

    def never(self, image):
        raise AssertionError("the method ran although its predictions were stored")

    monkeypatch.setattr(matching._LbdMethod, "features", never)
    r, text = _run(*base, "--method", "lbd-lsd")
    assert r.exit_code == 0, text
    again = json.loads((out / "summary.json").read_text())["summary"]
    assert {k: again[k] for k in ("precision", "recall", "f_score", "n_gt")} == {
        k: first[k] for k in ("precision", "recall", "f_score", "n_gt")
    }
    r, text = _run(*base, "--method", "lbd", "--model", data[1])
    assert r.exit_code == 2 and "another config" in text


def test_a_corrupt_image_skips_its_pair_not_the_evaluation(data, tmp_path):
    """As elsd detect: the damaged image is reported on one line, its pair left out and
    counted; the other pairs are scored (with the homographies they have without it)."""
    import shutil

    root, _ = data
    imgs = tmp_path / "imgs"
    frames = sorted((root / "scans").rglob("color/*.jpg"))[:3]
    imgs.mkdir()
    for i, f in enumerate(frames):
        shutil.copy(f, imgs / f"{i}.jpg")
    (imgs / "1b.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 40)  # corrupt PNG
    out = tmp_path / "h.json"
    r, text = _run("--dataset", "homography", "--data-root", imgs, "--method", "lbd-lsd", "--json", out)
    assert r.exit_code == 1, text
    assert "skipped '1b.png'" in text and "1 unreadable image(s) skipped" in text
    s = json.loads(out.read_text())
    assert s["n_pairs"] == 3 and [p["name1"] for p in s["pairs"]] == ["0.jpg#H0", "1.jpg#H1", "2.jpg#H3"]
