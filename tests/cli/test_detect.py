import json
import os

import cv2
import h5py
import numpy as np
import pytest
from image_factory import scene, write_scene

from elsd_cli.app import app
from elsd_core.io.h5 import image_keys, read_features, read_file_attrs


def run(runner, args):
    return runner.invoke(app, args)


def test_detect_folder_schema(runner, folder, tmp_path, fast_args):
    out = tmp_path / "lines.h5"
    r = run(runner, ["detect", str(folder), "-r", "-o", str(out), *fast_args])
    assert r.exit_code == 0, r.output
    assert "3 images processed" in r.stdout and "Traceback" not in r.output
    with h5py.File(out, "r") as f:
        assert image_keys(f) == ["a.png", "sub/b.jpg", "sub/deeper/c.png"]
        feat = read_features(f, "sub/b.jpg")
        assert feat["lines"].shape == (12, 2, 2) and feat["lines"].dtype == np.float32
        assert feat["scores"].shape == (12,) and feat["image_size"] == (80, 60)
        assert "descriptors" not in feat and feat["model"] == "random:tiny"
        xy = feat["lines"].reshape(-1, 2)
        assert xy.min() >= -0.5 and xy[:, 0].max() <= 79.5 and xy[:, 1].max() <= 59.5
        attrs = read_file_attrs(f)
        assert attrs["model"] == "random:tiny" and attrs["elsd_version"]
        assert attrs["config"]["input_size"] == 64 and attrs["config"]["decode"]["max_lines"] == 12
        assert attrs["created_by"] == "elsd detect"


def test_not_recursive_and_descriptors(runner, folder, tmp_path, fast_args):
    out = tmp_path / "d.h5"
    r = run(runner, ["detect", str(folder), "-o", str(out), "--descriptors", *fast_args])
    assert r.exit_code == 0, r.output
    with h5py.File(out, "r") as f:
        assert image_keys(f) == ["a.png"]
        d = f["a.png"]["descriptors"][()]
        assert d.shape == (12, 64) and np.allclose(np.linalg.norm(d, axis=1), 1, atol=1e-4)


def test_skip_existing_and_overwrite(runner, folder, tmp_path, fast_args):
    out = tmp_path / "lines.h5"
    args = ["detect", str(folder), "-r", "-o", str(out), *fast_args]
    assert run(runner, args).exit_code == 0
    with h5py.File(out, "a") as f:  # mark an image to see whether it is recomputed
        f["a.png"].attrs["marker"] = 1
    r = run(runner, args)
    assert r.exit_code == 0 and "0 images processed, 3 already in the file" in r.stdout
    with h5py.File(out, "r") as f:
        assert f["a.png"].attrs["marker"] == 1
    write_scene(folder / "new.png", 30, 30)
    r = run(runner, args)
    assert "1 images processed, 3 already" in r.stdout
    r = run(runner, [*args, "--overwrite"])
    assert r.exit_code == 0 and "4 images processed" in r.stdout
    with h5py.File(out, "r") as f:
        assert "marker" not in f["a.png"].attrs and len(image_keys(f)) == 4


def test_other_settings_refused(runner, folder, tmp_path, fast_args):
    out = tmp_path / "lines.h5"
    assert run(runner, ["detect", str(folder), "-o", str(out), *fast_args]).exit_code == 0
    r = run(runner, ["detect", str(folder), "-o", str(out), *fast_args, "--max-lines", "5"])
    assert r.exit_code == 2 and "other settings" in r.stderr and "max_lines" in r.stderr
    r = run(runner, ["detect", str(folder), "-o", str(out), *fast_args, "--max-lines", "5", "--overwrite"])
    assert r.exit_code == 0


def test_overlays(runner, folder, tmp_path, fast_args):
    ov = tmp_path / "ov"
    r = run(runner, ["detect", str(folder), "-r", "-o", str(tmp_path / "o.h5"), "--overlay-dir", str(ov), *fast_args])
    assert r.exit_code == 0, r.output
    for key, (w, h) in {"a.png": (64, 48), "sub/b.jpg": (80, 60), "sub/deeper/c.png": (50, 70)}.items():
        data = (ov / (key + ".png")).read_bytes()  # the key plus .png
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        assert img.shape == (h, w, 3)


def make_bad_folder(d):
    """Good and bad images side by side; returns {key: expected status}."""
    d.mkdir(parents=True, exist_ok=True)
    bgr = cv2.cvtColor(scene(48, 40), cv2.COLOR_RGB2BGR)
    jpg = cv2.imencode(".jpg", bgr)[1].tobytes()
    (d / "truncated.jpg").write_bytes(jpg[: len(jpg) // 2])
    (d / "zero.png").write_bytes(b"")
    (d / "text.png").write_text("not an image\n")
    cv2.imwrite(str(d / "deep16.png"), (np.arange(48 * 40).reshape(40, 48) * 30).astype(np.uint16))
    cv2.imwrite(str(d / "rgba.png"), np.dstack([bgr, np.full((40, 48), 128, np.uint8)]))
    cv2.imwrite(str(d / "gray.png"), bgr[..., 1])
    cv2.imwrite(str(d / "tiny.png"), np.zeros((1, 1, 3), np.uint8))
    (d / "ünïcödé name with spaces.jpg").write_bytes(jpg)
    (d / "[brackets].png").write_bytes(cv2.imencode(".png", bgr)[1].tobytes())
    return {
        "truncated.jpg": "bad",
        "zero.png": "bad",
        "text.png": "bad",
        "tiny.png": "bad",
        "deep16.png": "ok",
        "rgba.png": "ok",
        "gray.png": "ok",
        "ünïcödé name with spaces.jpg": "ok",
        "[brackets].png": "ok",
    }


def test_bad_inputs_are_skipped(runner, tmp_path, fast_args):
    d = tmp_path / "mixed"
    expected = make_bad_folder(d)
    out = tmp_path / "out.h5"
    r = run(runner, ["detect", str(d), "-o", str(out), *fast_args])
    assert r.exit_code == 1, r.output
    assert "Traceback" not in r.output
    msgs = [line for line in r.stderr.splitlines() if line.startswith("skipped")]
    bad = sorted(k for k, v in expected.items() if v == "bad")
    assert len(msgs) == len(bad)  # exactly one line per bad image
    for k in bad:
        assert any(repr(k) in m for m in msgs), (k, msgs)
    with h5py.File(out, "r") as f:
        assert image_keys(f) == sorted(k for k, v in expected.items() if v == "ok")
        assert read_features(f, "deep16.png")["image_size"] == (48, 40)
    # The failures are retried on the next run; the good ones are not recomputed.
    r = run(runner, ["detect", str(d), "-o", str(out), *fast_args])
    assert r.exit_code == 1 and "0 images processed, 5 already in the file, 4 failed" in r.stdout


def test_same_name_in_two_subfolders(runner, tmp_path, fast_args):
    write_scene(tmp_path / "in" / "x" / "img.png", 40, 30, seed=1)
    write_scene(tmp_path / "in" / "y" / "img.png", 30, 40, seed=2)
    out = tmp_path / "o.h5"
    assert run(runner, ["detect", str(tmp_path / "in"), "-r", "-o", str(out), *fast_args]).exit_code == 0
    with h5py.File(out, "r") as f:
        assert image_keys(f) == ["x/img.png", "y/img.png"]
        assert read_features(f, "y/img.png")["image_size"] == (30, 40)
    # Given as two files they would collide: a usage error, nothing written.
    r = run(
        runner,
        [
            "detect",
            str(tmp_path / "in/x/img.png"),
            str(tmp_path / "in/y/img.png"),
            "-o",
            str(tmp_path / "o2.h5"),
            *fast_args,
        ],
    )
    assert r.exit_code == 2 and "common parent" in r.stderr and not (tmp_path / "o2.h5").exists()


@pytest.mark.slow
def test_huge_image(runner, tmp_path, fast_args):
    big = np.zeros((9000, 12000, 3), np.uint8)
    cv2.rectangle(big, (500, 500), (11500, 8500), (255, 255, 255), 50)
    cv2.imwrite(str(tmp_path / "huge.jpg"), big)
    del big
    out = tmp_path / "o.h5"
    r = run(
        runner,
        ["detect", str(tmp_path / "huge.jpg"), "-o", str(out), "--overlay-dir", str(tmp_path / "ov"), *fast_args],
    )
    assert r.exit_code == 0, r.output
    with h5py.File(out, "r") as f:
        feat = read_features(f, "huge.jpg")
    assert feat["image_size"] == (12000, 9000)
    xy = feat["lines"].reshape(-1, 2)
    assert xy[:, 0].max() > 3000 and xy[:, 0].max() <= 11999.5  # original pixels
    ov = cv2.imread(str(tmp_path / "ov" / "huge.jpg.png"))
    assert ov.shape == (2250, 3000, 3)  # overlay at the reduced decoding resolution


def test_usage_errors(runner, folder, tmp_path, fast_args):
    r = run(runner, ["detect", str(tmp_path / "missing"), *fast_args])
    assert r.exit_code == 2 and "no such file or folder" in r.stderr
    (tmp_path / "empty").mkdir()
    r = run(runner, ["detect", str(tmp_path / "empty"), *fast_args])
    assert r.exit_code == 2 and "no images found" in r.stderr
    r = run(runner, ["detect", str(folder), "--model", "no-such-model", "-o", str(tmp_path / "x.h5")])
    assert r.exit_code == 2 and "cannot load model" in r.stderr and "Traceback" not in r.output
    r = run(runner, ["detect", str(folder), *fast_args, "--input-size", "50", "-o", str(tmp_path / "y.h5")])
    assert r.exit_code == 2 and "multiple of 32" in r.stderr
    r = run(runner, ["detect"])
    assert r.exit_code == 2


def test_unwritable_output(runner, folder, tmp_path, fast_args):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    r = run(runner, ["detect", str(folder), "-o", str(blocker / "out.h5"), *fast_args])
    assert r.exit_code == 2 and "not a folder" in r.stderr and "Traceback" not in r.output
    r = run(runner, ["detect", str(folder), "-o", str(blocker), *fast_args])
    assert r.exit_code == 2 and "not an HDF5 file" in r.stderr and blocker.read_text() == "x"
    r = run(runner, ["detect", str(folder), "-o", str(folder), *fast_args])
    assert r.exit_code == 2 and "is a folder" in r.stderr


def test_read_only_folder(runner, folder, tmp_path, fast_args):
    """A folder the output needs cannot be created: a usage error before any work, and
    nothing created. A regular file where a parent folder must be blocks root too (CI
    runs as root, where chmod does not block writes); chmod 500 is checked where it does."""
    blocker = tmp_path / "ro"
    blocker.write_text("x")
    out = blocker / "results" / "out.h5"  # two missing levels under a regular file
    r = run(runner, ["detect", str(folder), "-o", str(out), *fast_args])
    assert r.exit_code == 2 and "Traceback" not in r.output
    assert "cannot create" in r.stderr and "not a folder" in r.stderr
    ok = tmp_path / "ok.h5"
    r = run(runner, ["detect", str(folder), "-o", str(ok), "--overlay-dir", str(blocker / "overlays"), *fast_args])
    assert r.exit_code == 2 and "cannot write overlays" in r.stderr and "not a folder" in r.stderr
    assert blocker.read_text() == "x" and sorted(p.name for p in tmp_path.iterdir()) == ["imgs", "ro"]
    ro = tmp_path / "ro_dir"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if not os.access(ro, os.W_OK):  # not root
            r = run(runner, ["detect", str(folder), "-o", str(ro / "out.h5"), *fast_args])
            assert r.exit_code == 2 and "cannot create" in r.stderr
            assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o700)


def test_help_explains(runner):
    r = run(runner, ["detect", "--help"])
    assert r.exit_code == 0
    for word in ("--overlay-dir", "--recursive", "--overwrite", "Exit codes"):
        assert word in r.stdout


def test_refine_option_is_recorded_and_checked(runner, folder, tmp_path, fast_args):
    out = tmp_path / "lines.h5"
    r = run(runner, ["detect", str(folder), "-o", str(out), *fast_args, "--refine"])
    assert r.exit_code == 0, r.output
    with h5py.File(out, "r") as f:
        assert read_file_attrs(f)["config"]["decode"]["refine"]["enabled"] is True
        lines = read_features(f, "a.png")["lines"]
        assert 0 < len(lines) <= 12  # duplicates may be dropped after refinement
    # The random model's own setting is off: a run without --refine is another setting.
    r = run(runner, ["detect", str(folder), "-o", str(out), *fast_args])
    assert r.exit_code == 2 and "other settings" in r.stderr and "refine" in r.stderr


def test_flip_option_is_recorded_and_checked(runner, folder, tmp_path, fast_args):
    out, plain = tmp_path / "flip.h5", tmp_path / "plain.h5"
    r = run(runner, ["detect", str(folder / "a.png"), "-o", str(out), *fast_args, "--flip"])
    assert r.exit_code == 0, r.output
    assert run(runner, ["detect", str(folder / "a.png"), "-o", str(plain), *fast_args]).exit_code == 0
    with h5py.File(out, "r") as f, h5py.File(plain, "r") as g:
        assert read_file_attrs(f)["config"]["decode"]["flip"] is True
        assert read_file_attrs(g)["config"]["decode"]["flip"] is False
        assert not np.array_equal(read_features(f, "a.png")["scores"], read_features(g, "a.png")["scores"])
    r = run(runner, ["detect", str(folder / "a.png"), "-o", str(out), *fast_args])
    assert r.exit_code == 2 and "other settings" in r.stderr and "flip" in r.stderr
    r = run(runner, ["describe", str(folder / "a.png"), "-o", str(tmp_path / "d.h5"), "--lines", str(plain), "--flip"])
    assert r.exit_code == 2 and "--flip/--no-flip selects detected lines" in r.stderr


# ------------------------------------------------------------------ issue #17 hardening


def test_overwrite_starts_a_new_file(runner, folder, tmp_path, fast_args):
    """--overwrite replaces the file: its metadata then describes every group in it."""
    out = tmp_path / "y.h5"
    args = ["detect", str(folder), "-r", "-o", str(out), *fast_args]
    assert run(runner, [*args, "--threshold", "0.15"]).exit_code == 0
    r = run(runner, ["detect", str(folder / "a.png"), "-o", str(out), *fast_args, "--threshold", "0.3", "--overwrite"])
    assert r.exit_code == 0, r.output
    assert "1 images processed, 0 already in the file" in r.stdout
    with h5py.File(out, "r") as f:
        assert image_keys(f) == ["a.png"]  # the 0.15 groups are gone
        attrs = read_file_attrs(f)
    assert attrs["settings"]["config"]["decode"]["threshold"] == 0.3
    assert attrs["config"]["decode"]["threshold"] == 0.3
    r = run(runner, ["info", str(out), "--json"])
    assert json.loads(r.stdout)["images"] == 1
    # Bad usage with --overwrite leaves the file alone.
    r = run(runner, ["detect", str(folder), "-o", str(out), "--model", "nosuch", "--overwrite"])
    assert r.exit_code == 2
    with h5py.File(out, "r") as f:
        assert image_keys(f) == ["a.png"]


def test_settings_mismatch_names_only_what_differs(runner, folder, tmp_path, fast_args):
    out = tmp_path / "y.h5"
    assert run(runner, ["detect", str(folder), "-o", str(out), *fast_args, "--threshold", "0.15"]).exit_code == 0
    r = run(runner, ["detect", str(folder), "-o", str(out), *fast_args, "--threshold", "0.3"])
    assert r.exit_code == 2 and "Traceback" not in r.output
    err = " ".join(r.stderr.split())
    assert "threshold 0.15 -> 0.3" in err and "--overwrite" in err
    assert "max_lines" not in err and "refine" not in err and len(err) < 250, err
    with h5py.File(out, "r") as f:  # nothing was changed
        assert read_file_attrs(f)["settings"]["config"]["decode"]["threshold"] == 0.15


def test_file_without_settings_is_not_added_to(runner, folder, tmp_path, fast_args):
    out = tmp_path / "other.h5"
    with h5py.File(out, "w") as f:
        f["x.png/lines"] = np.zeros((1, 2, 2), np.float32)  # another program's results
    r = run(runner, ["detect", str(folder), "-o", str(out), *fast_args])
    assert r.exit_code == 2 and "1 images without a record of the settings" in " ".join(r.stderr.split())
    with h5py.File(out, "r") as f:
        assert image_keys(f) == ["x.png"] and "settings" not in f.attrs


def test_overlay_names_do_not_collide_and_missing_ones_are_written(runner, tmp_path, fast_args):
    write_scene(tmp_path / "in" / "C" / "x.jpg", 40, 30, seed=1)
    write_scene(tmp_path / "in" / "C" / "x.png", 30, 40, seed=2)
    out, ov = tmp_path / "o.h5", tmp_path / "ov"
    args = ["detect", str(tmp_path / "in"), "-r", "-o", str(out), "--overlay-dir", str(ov), *fast_args]
    r = run(runner, args)
    assert r.exit_code == 0, r.output
    jpg, png = ov / "C" / "x.jpg.png", ov / "C" / "x.png.png"
    assert cv2.imread(str(jpg)).shape == (30, 40, 3) and cv2.imread(str(png)).shape == (40, 30, 3)
    before = jpg.read_bytes()
    with h5py.File(out, "a") as f:  # to see that the image is not recomputed
        f["C/x.jpg"].attrs["marker"] = 1
    jpg.unlink()  # as after kill -9: the image is in the file, its overlay is not
    r = run(runner, args)
    assert r.exit_code == 0, r.output
    assert "0 images processed, 2 already in the file" in r.stdout
    assert "overlays: 1 written (1 of images already in the file), 0 not written" in r.stdout
    assert jpg.read_bytes() == before  # drawn from the stored lines
    with h5py.File(out, "r") as f:
        assert f["C/x.jpg"].attrs["marker"] == 1
    r = run(runner, args)
    assert "overlays: 0 written" in r.stdout


def test_failed_overlay_is_not_a_failed_image_and_is_retried(runner, folder, tmp_path, fast_args):
    ov = tmp_path / "ov"
    ov.mkdir()
    (ov / "sub").write_text("a file where the overlay folder 'sub' should be")
    out = tmp_path / "o.h5"
    args = ["detect", str(folder), "-r", "-o", str(out), "--overlay-dir", str(ov), *fast_args]
    r = run(runner, args)
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert "3 images processed, 0 already in the file, 0 failed" in r.stdout
    msgs = [m for m in r.stderr.splitlines() if "not written" in m]
    assert len(msgs) == 2 and all(m.startswith("overlay of 'sub/") for m in msgs), msgs
    assert "2 not written" in r.stdout and not r.stderr.count("skipped")
    (ov / "sub").unlink()
    r = run(runner, args)
    assert r.exit_code == 0, r.output
    assert "0 images processed, 3 already" in r.stdout and "overlays: 2 written" in r.stdout
    assert (ov / "sub" / "b.jpg.png").is_file() and (ov / "sub" / "deeper" / "c.png.png").is_file()


def test_bad_usage_creates_nothing(runner, folder, tmp_path, fast_args):
    out = tmp_path / "new" / "y.h5"
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    bad = [
        (["--model", "nosuch"], "cannot load model"),
        ([*fast_args, "--input-size", "100"], "multiple of 32"),
        ([*fast_args, "--overlay-dir", str(blocker / "ov")], "not a folder"),
        ([*fast_args, "--overlay-dir", str(blocker)], "not a folder"),
    ]
    for extra, message in bad:
        r = run(runner, ["detect", str(folder), "-o", str(out), *extra])
        assert r.exit_code == 2 and message in r.stderr, (extra, r.output)
        assert not (tmp_path / "new").exists(), extra
    r = run(runner, ["describe", str(folder), "-o", str(out), "--lines", str(blocker), *fast_args[:6]])
    assert r.exit_code == 2 and "not an HDF5" in r.stderr and not (tmp_path / "new").exists()
    # An overlay folder that does not exist yet is fine, and created only by the run.
    r = run(runner, ["detect", str(folder), "-o", str(out), *fast_args, "--overlay-dir", str(tmp_path / "new" / "ov")])
    assert r.exit_code == 0 and (tmp_path / "new" / "ov" / "a.png.png").is_file()


def test_first_compilation_is_announced(runner, folder, tmp_path, fast_args, monkeypatch):
    from elsd_core.inference import refine_kernels

    out = tmp_path / "c.h5"
    monkeypatch.setattr(refine_kernels, "compiled_on_disk", lambda: False)
    r = run(runner, ["detect", str(folder), "-o", str(out), "--refine", *fast_args])
    assert r.exit_code == 0, r.output
    assert "compiling the line refinement" in r.output
    monkeypatch.setattr(refine_kernels, "compiled_on_disk", lambda: True)
    r = run(runner, ["detect", str(folder), "-o", str(out), "--refine", "--overwrite", *fast_args])
    assert r.exit_code == 0 and "compiling" not in r.output
    monkeypatch.setattr(refine_kernels, "compiled_on_disk", lambda: False)
    r = run(runner, ["detect", str(folder), "-o", str(out), "--no-refine", "--overwrite", *fast_args])
    assert r.exit_code == 0 and "compiling" not in r.output


def test_a_truncated_output_is_recovered_not_waited_for(runner, folder, tmp_path, fast_args, monkeypatch, caplog):
    """HDF5's message for a file cut short names the superblock ("sblock->base_addr"),
    which was taken for a file lock: 30 s of waiting, exit 2, nothing recovered. It is
    kept as .damaged and the run starts a new file (docs/conventions.md)."""
    import elsd_core.io.h5 as h5

    monkeypatch.setattr(h5, "LOCK_WAIT_SECONDS", 1.0)
    out = tmp_path / "lines.h5"
    assert run(runner, ["detect", str(folder), "-r", "-o", str(out), *fast_args]).exit_code == 0
    data = out.read_bytes()
    out.write_bytes(data[: len(data) // 2])
    r = run(runner, ["info", str(out)])  # reading says so, and moves nothing
    assert r.exit_code == 2 and "is damaged (truncated file" in r.stderr and "another program" not in r.stderr
    with caplog.at_level("WARNING"):
        r = run(runner, ["detect", str(folder), "-r", "-o", str(out), *fast_args])
    assert r.exit_code == 0, r.output
    assert "3 images processed" in r.stdout and "another program" not in r.output
    assert (tmp_path / "lines.h5.damaged").read_bytes() == data[: len(data) // 2]
    assert any("was damaged" in m.getMessage() for m in caplog.records)
    with h5py.File(out, "r") as f:
        assert image_keys(f) == ["a.png", "sub/b.jpg", "sub/deeper/c.png"]


def test_overwrite_says_how_many_groups_it_dropped(runner, folder, tmp_path, fast_args):
    out = tmp_path / "o.h5"
    assert run(runner, ["detect", str(folder), "-r", "-o", str(out), *fast_args]).exit_code == 0
    r = run(runner, ["detect", str(folder / "a.png"), "-o", str(out), "--overwrite", *fast_args])
    assert r.exit_code == 0, r.output
    assert "--overwrite dropped 2 groups of the old file" in r.stdout
    r = run(runner, ["detect", str(folder / "a.png"), "-o", str(out), "--overwrite", *fast_args])
    assert r.exit_code == 0 and "dropped" not in r.output  # a.png is written again
