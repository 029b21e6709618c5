"""Help text details and the one-line messages of `elsd detect` (issue #17, small ones)."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
from image_factory import scene, write_scene

from elsd_cli.app import app

COMMANDS = [
    [],
    ["detect"],
    ["describe"],
    ["match"],
    ["info"],
    ["train"],
    ["eval"],
    ["export"],
    ["pseudo-label"],
    ["synth"],
    ["synth", "wireframe"],
    ["synth", "scannet"],
]


def _help(runner, args):
    r = runner.invoke(app, [*args, "--help"], terminal_width=200, env={"COLUMNS": "200"})
    assert r.exit_code == 0, r.output
    return r.output


def test_backend_help_shows_the_onnx_extra(runner):
    for cmd in (["detect"], ["describe"], ["match"]):
        assert "pip install 'elsd[onnx]'" in _help(runner, cmd), cmd


@pytest.mark.parametrize("args", COMMANDS, ids=lambda a: " ".join(a) or "elsd")
def test_flags_have_no_metavar(runner, args):
    text = _help(runner, args)
    assert "<bool>" not in text
    assert "--help" in text


def test_recursive_hint_only_with_sub_folders(runner, tmp_path, fast_args):
    flat = tmp_path / "flat"
    flat.mkdir()
    (flat / "notes.txt").write_text("no images")
    (flat / ".hidden").mkdir()  # hidden folders are not searched, even with --recursive
    r = runner.invoke(app, ["detect", str(flat), "-o", str(tmp_path / "a.h5"), *fast_args])
    assert r.exit_code == 2 and "no images found" in r.output
    assert "--recursive" not in r.output
    nested = tmp_path / "nested"
    write_scene(nested / "sub" / "x.png", 32, 32)
    r = runner.invoke(app, ["detect", str(nested), "-o", str(tmp_path / "b.h5"), *fast_args])
    assert r.exit_code == 2 and "use --recursive for sub-folders" in r.output
    r = runner.invoke(app, ["pseudo-label", str(flat), "-o", str(tmp_path / "pl"), *fast_args[:6]])
    assert r.exit_code == 2 and "no images found" in r.output and "--recursive" not in r.output
    r = runner.invoke(app, ["pseudo-label", str(nested), "-o", str(tmp_path / "pl"), *fast_args[:6]])
    assert r.exit_code == 2 and "use --recursive for sub-folders" in r.output


def test_corrupt_png_gives_only_the_one_line_message(tmp_path, capfd):
    """libpng and OpenCV print nothing of their own (fd-level capture: C code writes to
    fd 2 directly); the CLI's one-line skip message stays."""
    from typer.testing import CliRunner

    _ok, png = cv2.imencode(".png", scene(64, 48))
    png = png.tobytes()
    d = tmp_path / "imgs"
    d.mkdir()
    (d / "crc.png").write_bytes(png[:60] + bytes(40) + png[100:])  # CRC error in IDAT
    (d / "cut.png").write_bytes(png[:-12])  # no IEND
    (d / "gif.png").write_bytes(b"GIF89a" + b"\x00garbage" * 20)  # OpenCV's own [ERROR] log
    write_scene(d / "good.png", 64, 48)
    before = cv2.utils.logging.getLogLevel()
    runner = CliRunner()
    r = runner.invoke(
        app,
        [
            "detect",
            str(d),
            "-o",
            str(tmp_path / "o.h5"),
            "--model",
            "random:tiny",
            "--input-size",
            "64",
            "--device",
            "cpu",
            "--workers",
            "2",
        ],
    )
    captured = capfd.readouterr()
    assert r.exit_code == 1, r.output
    skips = [line for line in r.output.splitlines() if line.startswith("skipped")]
    assert len(skips) == 3 and any("CRC error" in s for s in skips), r.output
    assert any("truncated PNG" in s for s in skips)
    leaked = captured.err + captured.out
    assert "libpng" not in leaked and "[ERROR" not in leaked and "imdecode" not in leaked, leaked
    assert cv2.utils.logging.getLogLevel() == before  # restored after decoding


def test_version(runner):
    from elsd_core import __version__

    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and r.stdout.strip() == f"elsd {__version__}"
    assert "--version" in _help(runner, [])


def _one_line(r) -> str:
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == 2 and len(lines) == 1, r.output
    return lines[0]


def test_device_and_input_size_errors_say_what_is_wrong_with_the_option(runner, tmp_path, fast_args):
    import torch

    write_scene(tmp_path / "a.png", 64, 48, seed=0)
    base = ["detect", str(tmp_path / "a.png"), "-o", str(tmp_path / "o.h5")]
    line = _one_line(runner.invoke(app, [*base, *fast_args, "--input-size", "100"]))
    assert line == "error: --input-size: must be a positive multiple of 32, got 100"
    line = _one_line(runner.invoke(app, [*base, *fast_args, "--device", "gpu"]))
    assert line == "error: --device: unknown device 'gpu': use auto, cpu, cuda or cuda:N"
    if not torch.cuda.is_available():
        line = _one_line(runner.invoke(app, [*base, *fast_args, "--device", "cuda"]))
        assert line.startswith("error: --device: 'cuda' was asked for but no CUDA device")
    line = _one_line(
        runner.invoke(app, ["train", "synthetic-tiny", "--device", "gpu", "--run-dir", str(tmp_path / "run")])
    )
    assert "--device: unknown device 'gpu'" in line and not (tmp_path / "run").exists()


def test_train_help_lists_every_shipped_preset(runner):
    presets = Path(__file__).resolve().parents[2] / "elsd_core" / "presets"
    text = _help(runner, ["train"])
    docs = (Path(__file__).resolve().parents[2] / "docs" / "training.md").read_text()
    for p in presets.glob("*.yaml"):
        assert p.stem in text and f"`{p.stem}`" in docs, p.stem


def test_core_messages_name_parameters_the_cli_says_flags():
    """Core errors name parameters (``overwrite=True``), never flags; the CLI spells them
    as its flags."""
    import re as _re

    from elsd_cli.commands._common import flag_message

    assert flag_message(
        "'o.h5' holds 3 images made with other settings (x); use overwrite=True to "
        "start a new file (drops them), or another output file"
    ) == (
        "'o.h5' holds 3 images made with other settings (x); use --overwrite to start a new file "
        "(drops them), or another output file"
    )
    assert (
        flag_message("the output file must differ from the lines_from file")
        == "the output file must differ from the --lines file"
    )
    assert (
        flag_message("m.onnx was exported for input size 512 only; export with dynamic=True to use input_size=640")
        == "m.onnx was exported for input size 512 only; export with --dynamic to use --input-size 640"
    )
    assert flag_message("the Ray engine needs Ray: pip install 'elsd[ray]'").startswith("--engine ray needs")
    root = Path(__file__).resolve().parents[2] / "elsd_core"
    quoted = []
    for path in root.rglob("*.py"):
        for n, line in enumerate(path.read_text().splitlines(), 1):
            code = line.split("#")[0]
            # a flag inside a string literal that is not a docstring's ``--flag`` or a Ray command
            for m in _re.finditer(r"""(["'])[^"'`]*?(?<![\w`-])--[a-z][\w-]*""", code):
                if "ray start --head" not in code:
                    quoted.append(f"{path.relative_to(root)}:{n}: {m.group(0)}")
    assert not quoted, quoted
