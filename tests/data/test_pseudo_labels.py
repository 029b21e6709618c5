"""`elsd pseudo-label` / write_pseudo_labels: a Wireframe-format folder the training loader
reads, resumable, with bad images reported and skipped."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from image_factory import write_scene
from test_adaptation import LsdDetector

from elsd_core.data.adaptation import AdaptationConfig
from elsd_core.data.images import list_images
from elsd_core.data.pseudo_labels import write_pseudo_labels
from elsd_core.data.wireframe import load_wireframe

CFG = AdaptationConfig(homographies=3, tolerance=8.0, min_views=2)


def _folder(tmp_path):
    d = tmp_path / "photos"
    write_scene(d / "a.png", 160, 120, 0)
    write_scene(d / "sub" / "b.jpg", 300, 100, 1)
    (d / "broken.jpg").write_bytes(b"\xff\xd8 not a jpeg")
    return d


def test_writes_a_dataset_the_wireframe_loader_reads(tmp_path):
    out = tmp_path / "pl"
    errors = []
    s = write_pseudo_labels(
        LsdDetector(),
        list_images([_folder(tmp_path)], recursive=True),
        out,
        CFG,
        max_side=128,
        on_error=lambda k, r: errors.append(k),
    )
    assert (s.labelled, s.skipped) == (2, 0)
    assert [k for k, _ in s.failed] == errors == ["broken.jpg"]
    samples = {x.key: x for x in load_wireframe(out, "train")}
    assert set(samples) == {"images/a.png", "images/sub__b.jpg.png"}  # no a.png.png
    b = samples["images/sub__b.jpg.png"]
    assert b.image_size == (128, 43)  # reduced to the longer side, aspect kept
    assert len(b.lines) > 0 and s.lines == sum(len(x.lines) for x in samples.values())
    assert (b.lines >= 0).all() and (b.lines[..., 0] <= 127).all() and (b.lines[..., 1] <= 42).all()
    label = json.loads((out / "labels" / "sub__b.jpg.json").read_text())
    assert label["source"] == "sub/b.jpg" and len(label["support"]) == len(label["lines"])
    assert json.loads((out / "valid.json").read_text()) == []


def test_image_names_stay_unique_and_resumable(tmp_path):
    """a.png keeps its name; a.jpg / a.png / a.jpg.png in one folder get three image files,
    in one run or over several (a later source never overwrites an earlier one's image)."""
    d = tmp_path / "photos"
    for i, name in enumerate(["a.jpg", "a.png", "a.jpg.png", "b.PNG"]):
        write_scene(d / name, 96, 80, i)
    items = list_images([d])

    def files(out):
        labels = [json.loads(p.read_text()) for p in (out / "labels").glob("*.json")]
        return {x["source"]: x["filename"] for x in labels}

    one = tmp_path / "one"
    write_pseudo_labels(LsdDetector(), items, one, CFG)
    names = files(one)
    assert names["a.png"] == "a.png" and names["a.jpg.png"] == "a.jpg.png"
    assert names["a.jpg"].startswith("a.jpg~") and names["a.jpg"].endswith(".png")
    assert len(set(names.values())) == 4
    assert {p.name for p in (one / "images").iterdir()} == set(names.values())
    # The non-png first, its partner in a later run: the later one moves aside.
    two = tmp_path / "two"
    by_key = {it.key: it for it in items}
    write_pseudo_labels(LsdDetector(), [by_key["a.jpg"]], two, CFG)
    assert files(two) == {"a.jpg": "a.jpg.png"}
    before = (two / "images" / "a.jpg.png").read_bytes()
    det = LsdDetector()
    s = write_pseudo_labels(det, items, two, CFG)
    assert (s.labelled, s.skipped) == (3, 1)
    names = files(two)
    assert names["a.jpg"] == "a.jpg.png" and names["a.jpg.png"].startswith("a.jpg.png~")
    assert (two / "images" / "a.jpg.png").read_bytes() == before  # not overwritten
    assert len(set(names.values())) == 4
    entries = {e["filename"] for e in json.loads((two / "train.json").read_text())}
    assert entries == set(names.values())
    assert {x.key for x in load_wireframe(two, "train")} == {f"images/{n}" for n in names.values()}
    # Nothing left to do on a third run.
    assert write_pseudo_labels(LsdDetector(), items, two, CFG).skipped == 4


def test_a_second_run_resumes(tmp_path):
    out = tmp_path / "pl"
    items = list_images([_folder(tmp_path)], recursive=True)
    write_pseudo_labels(LsdDetector(), items[:1], out, CFG)  # as if interrupted after one
    det = LsdDetector()
    s = write_pseudo_labels(det, items, out, CFG)
    assert (s.labelled, s.skipped) == (1, 1)
    assert det.calls == 1 + CFG.homographies  # only the new image was detected
    assert len(json.loads((out / "train.json").read_text())) == 2


def test_same_seed_same_labels_in_any_order(tmp_path):
    items = [i for i in list_images([_folder(tmp_path)], recursive=True) if i.key != "broken.jpg"]
    write_pseudo_labels(LsdDetector(), items, tmp_path / "x", CFG)
    write_pseudo_labels(LsdDetector(), items[::-1], tmp_path / "y", CFG)
    for name in ("a.png.json", "sub__b.jpg.json"):
        x = json.loads((tmp_path / "x" / "labels" / name).read_text())
        y = json.loads((tmp_path / "y" / "labels" / name).read_text())
        np.testing.assert_array_equal(x["lines"], y["lines"])


def test_cli(tmp_path):
    from typer.testing import CliRunner

    from elsd_cli.app import app

    photos = _folder(tmp_path)
    runner = CliRunner()
    args = [
        "pseudo-label",
        str(photos),
        "-r",
        "-o",
        str(tmp_path / "pl"),
        "-m",
        "random:tiny",
        "--input-size",
        "64",
        "--device",
        "cpu",
        "--homographies",
        "2",
        "--workers",
        "0",
    ]
    r = runner.invoke(app, args)
    assert r.exit_code == 1, r.output  # broken.jpg failed, the others are labelled
    assert "broken.jpg" in r.output and "2 images labelled" in r.output
    r = runner.invoke(app, args)
    assert "0 images labelled, 2 already labelled" in r.output
    r = runner.invoke(app, ["pseudo-label", str(tmp_path / "nothing-here"), "-o", str(tmp_path / "q")])
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1
