"""Every command checks its output paths before any work starts: one line, exit 2, and
nothing written (no detection run, no results file, no dataset folder)."""

from __future__ import annotations

import sys

import pytest

from elsd_cli.app import app

UNWRITABLE = "/proc/elsd-test"  # a folder where nothing can be created, even by root


def _one_line_usage_error(r, *words):
    assert r.exit_code == 2, r.output
    assert ("Traceback" not in r.output and r.exception is None) or isinstance(r.exception, SystemExit)
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), r.output
    for w in words:
        assert w in lines[0], r.output


def _no_detection(monkeypatch):
    """Loading a model fails the test: the refusal must come first."""
    import elsd_cli.commands._common as common

    def boom(*a, **k):
        raise AssertionError("the model was loaded before the output paths were checked")

    monkeypatch.setattr(common, "_load_torch", boom)


@pytest.fixture
def match_args(fast_args):
    return fast_args[:-2]  # no --workers


@pytest.fixture
def a_file(tmp_path):
    p = tmp_path / "a_file"
    p.write_text("x")
    return p


needs_proc = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="uses /proc")


@needs_proc
@pytest.mark.parametrize(
    "command", [["wireframe", "--n", "1", "--size", "16"], ["scannet", "--frames", "1", "--color-size", "32x24"]]
)
def test_synth_refuses_an_unwritable_output_folder(runner, a_file, command):
    for out in (UNWRITABLE, str(a_file / "sub")):
        r = runner.invoke(app, ["synth", command[0], out, *command[1:]])
        _one_line_usage_error(r, "cannot write")


@needs_proc
def test_match_overlay_is_checked_before_detection(tmp_path, runner, match_args, folder, a_file, monkeypatch):
    _no_detection(monkeypatch)
    a, c = str(folder / "a.png"), str(folder / "sub" / "deeper" / "c.png")
    for overlay in (f"{UNWRITABLE}/m.png", str(a_file / "m.png"), str(tmp_path / "m.gif")):
        r = runner.invoke(app, ["match", a, c, *match_args, "-o", str(tmp_path / "m.h5"), "--overlay", overlay])
        _one_line_usage_error(r, "--overlay")
        assert not (tmp_path / "m.h5").exists()


def test_match_overlay_writes_the_format_its_name_says(tmp_path, runner, match_args, folder):
    import cv2

    a, c = str(folder / "a.png"), str(folder / "sub" / "deeper" / "c.png")
    for name, magic in (("m.jpg", b"\xff\xd8"), ("m.png", b"\x89PNG")):
        r = runner.invoke(app, ["match", a, c, *match_args, "--overlay", str(tmp_path / name)])
        assert r.exit_code == 0, r.output
        assert (tmp_path / name).read_bytes()[: len(magic)] == magic
        assert f"overlay -> {tmp_path / name}" in r.output
        assert cv2.imread(str(tmp_path / name)) is not None


@needs_proc
def test_detect_overlay_dir_refused_up_front(tmp_path, runner, fast_args, folder, monkeypatch):
    _no_detection(monkeypatch)
    r = runner.invoke(
        app,
        ["detect", str(folder), "-r", "-o", str(tmp_path / "o.h5"), *fast_args, "--overlay-dir", f"{UNWRITABLE}/ov"],
    )
    _one_line_usage_error(r, "cannot write overlays", UNWRITABLE)
    assert not (tmp_path / "o.h5").exists()


@needs_proc
def test_overlay_video_refused_up_front(tmp_path, runner, fast_args, monkeypatch):
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from test_video import moving_rectangles, write_video

    clip = tmp_path / "clip.mp4"
    write_video(clip, moving_rectangles(2))
    _no_detection(monkeypatch)
    for video, word in ((f"{UNWRITABLE}/x.mp4", "cannot write"), (str(tmp_path / "x.gif"), ".avi")):
        r = runner.invoke(
            app, ["detect", str(clip), "-o", str(tmp_path / "o.h5"), *fast_args, "--overlay-video", video]
        )
        _one_line_usage_error(r, "--overlay-video", word)
        assert not (tmp_path / "o.h5").exists()


@needs_proc
def test_train_run_dir_checked_and_missing_data_root_is_one_line(tmp_path, runner, a_file):
    r = runner.invoke(app, ["train", "synthetic-tiny", "--run-dir", str(a_file / "run"), "--device", "cpu"])
    _one_line_usage_error(r, "cannot write the run")
    r = runner.invoke(
        app,
        [
            "train",
            "york-tiny",
            f"data.root={tmp_path / 'no-york'}",
            "--run-dir",
            str(tmp_path / "run"),
            "--device",
            "cpu",
        ],
    )
    _one_line_usage_error(r, "data.root", "does not exist")
    assert not (tmp_path / "run").exists()


@needs_proc
@pytest.mark.parametrize("option", ["--json", "--plot-dir", "--cache", "--output-dir"])
def test_eval_outputs_checked_before_the_evaluation(tmp_path, runner, option):
    value = f"{UNWRITABLE}/x.json" if option in ("--json", "--cache") else f"{UNWRITABLE}/d"
    r = runner.invoke(
        app, ["eval", "--dataset", "synthetic", "--data-root", str(tmp_path / "none"), "--method", "lsd", option, value]
    )
    _one_line_usage_error(r, option, "not writable")


@needs_proc
def test_export_and_pseudo_label_outputs_checked_up_front(tmp_path, runner, folder, a_file, monkeypatch):
    pytest.importorskip("onnx")
    _no_detection(monkeypatch)
    r = runner.invoke(app, ["export", "--model", "random:tiny", "-o", f"{UNWRITABLE}/m.onnx"])
    _one_line_usage_error(r, "--output", "not writable")
    for out in (f"{UNWRITABLE}/pl", str(a_file)):
        r = runner.invoke(app, ["pseudo-label", str(folder), "-r", "-o", out, "--model", "random:tiny"])
        _one_line_usage_error(r, "cannot write the labels")
