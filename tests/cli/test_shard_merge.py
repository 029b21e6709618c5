"""`elsd detect --shard K/N` + `elsd merge`: the parts merged are the unsharded file (same
`elsd info`); bad --shard, conflicts and other settings are one-line errors (exit 2); Ray
options are checked (and --engine ray without Ray says what to install)."""

import shutil
import sys

import h5py
import numpy as np
import pytest

from elsd_cli.app import app
from elsd_cli.commands.info import summarize
from elsd_core.io.h5 import image_keys, read_file_attrs


def run(runner, args):
    return runner.invoke(app, args)


def test_three_shards_merged_equal_the_unsharded_run(runner, folder, tmp_path, fast_args):
    full = tmp_path / "full.h5"
    r = run(runner, ["detect", str(folder), "-r", "-o", str(full), *fast_args])
    assert r.exit_code == 0, r.output
    parts = []
    for k in (1, 2, 3):
        parts.append(tmp_path / f"part{k}.h5")
        r = run(runner, ["detect", str(folder), "-r", "-o", str(parts[-1]), "--shard", f"{k}/3", *fast_args])
        assert r.exit_code == 0 and "1 images processed" in r.stdout, r.output
    out = tmp_path / "merged.h5"
    r = run(runner, ["merge", str(out), *map(str, parts)])
    assert r.exit_code == 0, r.output
    assert "3 groups copied from 3 parts, 0 already in the file" in r.stdout
    a, b = summarize(out), summarize(full)
    a.pop("file"), b.pop("file")
    assert a == b
    with h5py.File(out, "r") as fo, h5py.File(full, "r") as ff:
        assert read_file_attrs(fo) == read_file_attrs(ff)
        assert image_keys(fo) == image_keys(ff)
        for k in image_keys(ff):
            for name in ff[k]:
                # float tolerance: torch's threaded kernels may differ in the last bits between runs
                np.testing.assert_allclose(fo[k][name][()], ff[k][name][()], rtol=1e-5, atol=1e-4)
    r = run(runner, ["merge", str(out), *map(str, parts)])  # a re-run: nothing to copy
    assert r.exit_code == 0 and "0 groups copied from 3 parts, 3 already in the file" in r.stdout
    # the merged file takes more images of the same settings, like any detect output
    r = run(runner, ["detect", str(folder), "-r", "-o", str(out), *fast_args])
    assert r.exit_code == 0 and "0 images processed, 3 already in the file" in r.stdout


def test_merge_refusals_are_one_line(runner, folder, tmp_path, fast_args):
    a, b, c = tmp_path / "a.h5", tmp_path / "b.h5", tmp_path / "c.h5"
    assert run(runner, ["detect", str(folder), "-o", str(a), *fast_args]).exit_code == 0
    shutil.copy(a, b)
    assert run(runner, ["detect", str(folder), "-o", str(c), *fast_args, "--max-lines", "5"]).exit_code == 0
    with h5py.File(b, "a") as f:
        f["a.png"]["scores"][0] += 0.5
    out = tmp_path / "out.h5"
    for parts, words in (
        ([a, b], ["'a.png' differs between", "a.h5", "b.h5"]),
        ([a, c], ["other settings", "decode.max_lines 12 -> 5"]),
        ([a, tmp_path / "missing.h5"], ["no such file", "missing.h5"]),
    ):
        r = run(runner, ["merge", str(out), *map(str, parts)])
        assert r.exit_code == 2, r.output
        assert r.stderr.count("\n") == 1 and r.stderr.startswith("error:"), r.stderr
        assert all(w in r.stderr for w in words), r.stderr
        assert not out.exists()


@pytest.mark.parametrize("shard", ["0/3", "4/3", "2", "a/b", "1/0"])
def test_bad_shard_is_a_usage_error(runner, folder, tmp_path, fast_args, shard):
    out = tmp_path / "o.h5"
    r = run(runner, ["detect", str(folder), "-o", str(out), "--shard", shard, *fast_args])
    assert r.exit_code == 2 and "--shard takes K/N" in r.stderr and r.stderr.count("\n") == 1
    assert not out.exists()


def test_ray_options_need_engine_ray(runner, folder, tmp_path, fast_args):
    r = run(runner, ["detect", str(folder), "-o", str(tmp_path / "o.h5"), "--num-workers", "2", *fast_args])
    assert r.exit_code == 2 and "--num-workers is for --engine ray" in r.stderr
    r = run(runner, ["describe", str(folder), "-o", str(tmp_path / "o.h5"), "--engine", "spark", *fast_args])
    assert r.exit_code == 2 and "unknown engine 'spark'" in r.stderr


def test_engine_ray_without_ray_says_what_to_install(runner, folder, tmp_path, fast_args, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    out = tmp_path / "o.h5"
    r = run(runner, ["detect", str(folder), "-o", str(out), "--engine", "ray", *fast_args])
    assert r.exit_code == 2, r.output
    assert r.stderr.count("\n") == 1 and "pip install 'elsd[ray]'" in r.stderr
    assert not out.exists()


def test_engine_ray_with_a_bad_model_fails_before_ray_starts(runner, folder, tmp_path, fast_args):
    ray = pytest.importorskip("ray")
    out = tmp_path / "o.h5"
    r = run(runner, ["detect", str(folder), "-o", str(out), "--engine", "ray", "--model", "nosuchmodel"])
    assert r.exit_code == 2, r.output
    assert r.stderr.count("\n") == 1 and "cannot load model 'nosuchmodel': no model named" in r.stderr
    assert not ray.is_initialized() and not out.exists()


def test_an_error_off_the_main_thread_is_said_on_it(capsys):
    from concurrent.futures import ThreadPoolExecutor

    from elsd_cli.errors import DeferredExit, fail

    with ThreadPoolExecutor(1) as pool:
        e = pool.submit(fail, "bad model").result()
    assert isinstance(e, DeferredExit) and e.exit_code == 2 and e.message == "bad model"
    assert capsys.readouterr().err == ""
