"""`elsd eval` end to end on a tiny L-CNN-raw dataset written here (drawn rectangles)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from elsd_cli.app import app
from elsd_core.evaluation.detection import SUMMARY_KEYS

runner = CliRunner()


def rect_lines(x0, y0, x1, y1):
    # Edges of a filled rectangle lie on the pixel boundaries around it.
    a, b, c, d = x0 - 0.5, y0 - 0.5, x1 + 0.5, y1 + 0.5
    return [[a, b, c, b], [c, b, c, d], [c, d, a, d], [a, d, a, b]]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("wf")
    (root / "images").mkdir()
    rng = np.random.default_rng(0)
    entries = []
    for i in range(4):
        img = np.full((96, 128, 3), 30, np.uint8)
        lines = []
        for _ in range(2):
            x0, y0 = rng.integers(5, 60), rng.integers(5, 40)
            x1, y1 = x0 + rng.integers(20, 60), y0 + rng.integers(15, 45)
            cv2.rectangle(img, (int(x0), int(y0)), (int(x1), int(y1)), (200, 180, 160), -1)
            lines += rect_lines(x0, y0, x1, y1)
        cv2.imwrite(str(root / "images" / f"{i}.png"), img)
        entries.append({"filename": f"{i}.png", "lines": lines})
    (root / "valid.json").write_text(json.dumps(entries))
    return root


def test_eval_lsd_table_json_plots_cache(dataset, tmp_path):
    out, cache = tmp_path / "r.json", tmp_path / "pred.h5"
    args = [
        "eval",
        "--dataset",
        "synthetic",
        "--data-root",
        str(dataset),
        "--method",
        "lsd",
        "--json",
        str(out),
        "--cache",
        str(cache),
    ]
    res = runner.invoke(app, [*args, "--plot-dir", str(tmp_path / "plots")])
    assert res.exit_code == 0, res.output
    assert "sAP10" in res.output and "FPS" in res.output and "device cpu" in res.output
    rec = json.loads(out.read_text())
    assert tuple(rec) == SUMMARY_KEYS
    assert rec["n_images"] == 4 and rec["method"] == "lsd" and rec["dataset"] == "synthetic"
    assert rec["fps"] > 0
    # LSD finds clean rectangle edges: most GT lines are recovered within sAP^10
    assert 40 < rec["sAP10"] <= 100 and rec["sAP5"] <= rec["sAP10"] <= rec["sAP15"]
    assert rec["msAP"] == pytest.approx((rec["sAP5"] + rec["sAP10"] + rec["sAP15"]) / 3)
    assert 0 < rec["APH"] <= 100 and 0 < rec["FH"] <= 100
    assert {p.name for p in (tmp_path / "plots").iterdir()} == {"sap_pr.png", "heatmap_pr.png"}

    # Re-scoring from the cache gives the same numbers without running LSD.
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    rec2 = json.loads(out.read_text())
    assert rec2["fps"] is None
    assert {k: rec2[k] for k in SUMMARY_KEYS if k != "fps"} == {k: rec[k] for k in SUMMARY_KEYS if k != "fps"}

    # A cache made by another method is refused.
    res = runner.invoke(app, [*args[:6], "fld", *args[7:]])
    assert res.exit_code == 2 and "made by lsd" in res.output


def test_sap_only_skips_the_heatmap_metrics(dataset, tmp_path):
    full, quick = tmp_path / "full.json", tmp_path / "quick.json"
    base = ["eval", "--dataset", "synthetic", "--data-root", str(dataset), "--method", "lsd"]
    assert runner.invoke(app, [*base, "--json", str(full)]).exit_code == 0
    res = runner.invoke(app, [*base, "--json", str(quick), "--sap-only", "--plot-dir", str(tmp_path / "plots")])
    assert res.exit_code == 0, res.output
    a, b = json.loads(full.read_text()), json.loads(quick.read_text())
    assert b["APH"] is None and b["FH"] is None and a["APH"] > 0
    assert [p.name for p in (tmp_path / "plots").iterdir()] == ["sap_pr.png"]
    assert {k: b[k] for k in ("sAP5", "sAP10", "sAP15", "sF10")} == {
        k: a[k] for k in ("sAP5", "sAP10", "sAP15", "sF10")
    }


def test_eval_fld_limit(dataset):
    res = runner.invoke(
        app, ["eval", "--dataset", "synthetic", "--data-root", str(dataset), "--method", "fld", "--limit", "2"]
    )
    assert res.exit_code == 0, res.output
    assert "fld on synthetic" in res.output


def test_missing_data_root_says_where(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, ["eval", "--dataset", "wireframe", "--method", "lsd"])
    assert res.exit_code == 2
    assert "data/wireframe" in res.output and "--data-root" in res.output


def test_wrong_data_root_is_one_line(tmp_path):
    res = runner.invoke(app, ["eval", "--dataset", "york", "--data-root", str(tmp_path), "--method", "lsd"])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "LinesAndVP.mat" in lines[0]
    res = runner.invoke(app, ["eval", "--dataset", "wireframe", "--data-root", str(tmp_path), "--method", "lsd"])
    assert res.exit_code == 2 and "valid.json or test.json" in res.output


def test_eval_elsd_random_network(dataset, tmp_path):
    cache = tmp_path / "elsd.h5"
    args = [
        "eval",
        "--dataset",
        "synthetic",
        "--data-root",
        str(dataset),
        "--method",
        "elsd",
        "--model",
        "random:tiny",
        "--input-size",
        "128",
        "--limit",
        "2",
        "--cache",
        str(cache),
        "--json",
        str(tmp_path / "e.json"),
    ]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    rec = json.loads((tmp_path / "e.json").read_text())
    assert rec["method"] == "elsd" and rec["n_images"] == 2 and rec["fps"] > 0
    assert all(0 <= rec[k] <= 100 for k in SUMMARY_KEYS[:7])
    assert "input 128" in res.output
    # another input size makes other predictions: the cache refuses it
    res = runner.invoke(app, [*args[:10], "160", *args[11:]])
    assert res.exit_code == 2 and "elsd:random:tiny@128" in res.output


def test_output_dir_holds_config_predictions_and_scores_and_refuses_another_config(dataset, tmp_path):
    out = tmp_path / "run"
    base = ["eval", "--dataset", "synthetic", "--data-root", str(dataset), "--sap-only", "--output-dir", str(out)]
    res = runner.invoke(app, [*base, "--method", "lsd"])
    assert res.exit_code == 0, res.output
    assert {p.name for p in out.iterdir()} == {"config.json", "predictions.h5", "summary.json", "sap_pr.png"}
    config = json.loads((out / "config.json").read_text())
    assert config["method"] == "lsd" and config["task"] == "detection" and config["dataset"] == "synthetic"
    first = json.loads((out / "summary.json").read_text())["summary"]
    assert first["n_images"] == 4 and first["fps"] > 0

    # Predictions first, then scoring: a re-run scores the stored predictions (no method call).
    res = runner.invoke(app, [*base, "--method", "lsd"])
    assert res.exit_code == 0, res.output
    again = json.loads((out / "summary.json").read_text())["summary"]
    assert again["fps"] is None and again["sAP10"] == first["sAP10"]

    res = runner.invoke(app, [*base, "--method", "fld"])
    assert res.exit_code == 2 and "another config (method 'lsd' -> 'fld')" in res.output
    res = runner.invoke(app, [*base, "--method", "lsd", "--cache", str(tmp_path / "c.h5")])
    assert res.exit_code == 2 and "leave out --cache" in res.output


def test_predict_then_score_equals_evaluate(dataset):
    from elsd_core.data.registry import load_dataset
    from elsd_core.evaluation.detection import evaluate, make_method, predict, score

    samples = load_dataset("synthetic", dataset)
    method = make_method("lsd")
    metrics, _, _, n = score(list(predict(samples, method, warn=lambda m: None)), heatmap=False)
    full = evaluate(samples, method, heatmap=False, progress=False, warn=lambda m: None)
    assert n == full.n_images == 4
    assert metrics["sAP10"] == full.metrics["sAP10"] and metrics["sAP10"] > 40


def _fake_mlsd(path):
    """An M-LSD .pth with random weights in the public layout."""
    import torch

    from elsd_core.model.mlsd import PREFIXES, MLSDNet

    torch.manual_seed(0)
    state = {}
    for key, value in MLSDNet().state_dict().items():
        old, new = next((o, n) for o, n in PREFIXES if key.startswith(n))
        state[old + key[len(new) :]] = value
    torch.save(state, path)
    return path


def test_eval_mlsd_runs_with_weights_and_refuses_bad_options(dataset, tmp_path):
    weights = _fake_mlsd(tmp_path / "m.pth")
    out = tmp_path / "r.json"
    base = ["eval", "--dataset", "synthetic", "--data-root", str(dataset), "--sap-only"]
    res = runner.invoke(app, [*base, "--method", "mlsd", "--weights", str(weights), "--json", str(out)])
    assert res.exit_code == 0, res.output
    rec = json.loads(out.read_text())
    assert rec["method"] == "mlsd" and rec["n_images"] == 4
    for args, message in [
        (["--method", "mlsd"], "needs its weights file"),
        (["--method", "lsd", "--weights", str(weights)], "--weights is for --method mlsd"),
        (["--method", "mlsd", "--weights", str(weights), "--model", "fast"], "apply to the elsd method"),
        (["--method", "mlsd", "--weights", str(tmp_path / "none.pth")], "no M-LSD weights file"),
    ]:
        res = runner.invoke(app, [*base, *args])
        assert res.exit_code == 2, (args, res.output)
        assert message in res.output, (args, res.output)


def test_eval_scales_a_wide_image_by_width_and_height(tmp_path, monkeypatch):
    """A 64x32 (w x h) image: the 128 frame scales x by 2 and y by 4. Two GT lines, two
    predictions: the surer one 0.5 px off in y (squared distance 2 * (0.5 * 4)^2 = 8), the
    other 0.5 px off in x (2 * (0.5 * 2)^2 = 2). At sAP5 only the second is a hit, ranked
    after a miss: AP = 0.5 * 1/2 = 25; at 10 and 15 both are hits: 100. With w and h
    swapped the first would be the hit (sAP5 = 50)."""
    from elsd_core.evaluation import detection

    root = tmp_path / "wide"
    (root / "images").mkdir(parents=True)
    img = np.full((32, 64, 3), 30, np.uint8)
    cv2.imwrite(str(root / "images" / "0.png"), img)
    gt = [[8.0, 8.0, 56.0, 8.0], [40.0, 4.0, 40.0, 28.0]]
    (root / "valid.json").write_text(json.dumps([{"filename": "0.png", "lines": gt}]))

    def fn(rgb):
        assert rgb.shape[:2] == (32, 64)
        lines = np.array([[[8, 8.5], [56, 8.5]], [[40.5, 4], [40.5, 28]]], np.float32)
        return lines, np.array([0.9, 0.8], np.float32)

    monkeypatch.setitem(detection.METHODS, "lsd", lambda *a: detection.Method("lsd", "fake", fn))
    out, cache = tmp_path / "r.json", tmp_path / "pred.h5"
    args = [
        "eval",
        "--dataset",
        "synthetic",
        "--data-root",
        str(root),
        "--method",
        "lsd",
        "--json",
        str(out),
        "--cache",
        str(cache),
        "--sap-only",
    ]
    for _ in range(2):  # run, then re-scored from the cache
        res = runner.invoke(app, args)
        assert res.exit_code == 0, res.output
        rec = json.loads(out.read_text())
        assert (rec["sAP5"], rec["sAP10"], rec["sAP15"]) == pytest.approx((25.0, 100.0, 100.0))
        assert rec["msAP"] == pytest.approx(75.0)


def test_bad_images_are_reported_skipped_counted_exit_1(dataset, tmp_path):
    """As elsd detect: a truncated JPEG (which OpenCV decodes without a word) and a corrupt
    PNG are each reported on one line and left out of the scores; exit code 1."""
    import shutil

    root = tmp_path / "wf"
    shutil.copytree(dataset, root)
    noise = np.random.default_rng(0).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    data = cv2.imencode(".jpg", noise)[1].tobytes()
    (root / "images" / "cut.jpg").write_bytes(data[: len(data) // 2])
    (root / "images" / "broken.png").write_bytes(b"not an image")
    entries = json.loads((root / "valid.json").read_text())
    entries += [{"filename": name, "lines": rect_lines(1, 1, 9, 9)} for name in ("broken.png", "cut.jpg")]
    (root / "valid.json").write_text(json.dumps(entries))
    out = tmp_path / "r.json"
    res = runner.invoke(
        app,
        [
            "eval",
            "--dataset",
            "synthetic",
            "--data-root",
            str(root),
            "--method",
            "lsd",
            "--sap-only",
            "--json",
            str(out),
        ],
    )
    assert res.exit_code == 1, res.output
    skipped = [ln for ln in res.output.splitlines() if "skipped '" in ln]
    assert len(skipped) == 2 and "truncated JPEG" in skipped[1] and "broken.png" in skipped[0], res.output
    assert "2 unreadable images skipped" in res.output
    assert json.loads(out.read_text())["n_images"] == 4


@pytest.mark.parametrize("task", ["detection", "matching"])
def test_a_file_as_data_root_says_it_is_a_file(tmp_path, task):
    (tmp_path / "notes.txt").write_text("x")
    dataset = "wireframe" if task == "detection" else "homography"
    res = runner.invoke(
        app,
        [
            "eval",
            "--task",
            task,
            "--dataset",
            dataset,
            "--data-root",
            str(tmp_path / "notes.txt"),
            "--method",
            "lsd" if task == "detection" else "lbd-lsd",
        ],
    )
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1, res.output
    assert "is a file, not a folder" in lines[0]


def test_flip_reaches_the_elsd_method_and_is_refused_elsewhere(dataset):
    from elsd_core.evaluation.detection import EvalError, make_method

    kw = dict(model="random:tiny", input_size=64)
    plain, flipped = make_method("elsd", **kw), make_method("elsd", flip=True, **kw)
    assert flipped.tag == plain.tag + "+flip"  # another cache key
    assert make_method("elsd", model="sap").tag.endswith("+flip")
    with pytest.raises(EvalError, match="flip options apply to the elsd method"):
        make_method("lsd", flip=True)
    base = ["eval", "--dataset", "synthetic", "--data-root", str(dataset), "--method", "elsd", "--model"]
    res = runner.invoke(app, [*base, "random:tiny", "--input-size", "64", "--flip", "--sap-only", "--limit", "1"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["eval", "--task", "matching", "--dataset", "homography", "--flip"])
    assert res.exit_code == 2 and "--flip/--no-flip applies to the detection task" in res.output
