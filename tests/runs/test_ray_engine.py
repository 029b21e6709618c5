"""`--engine ray` on a local Ray cluster (one per module, 2 CPUs). One scenario, shared by
the tests: a folder with bad images is run on Ray with an actor that is killed (twice) on
the last batch; then `elsd detect --engine ray` runs again on the same file and completes
it. The file is checked against a single-process `elsd detect` of the same folder."""

import logging
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pytest

ray = pytest.importorskip("ray")
pytest.importorskip("ray.data")

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
from image_factory import write_scene  # noqa: E402

from elsd_cli.app import app  # noqa: E402
from elsd_cli.commands.info import summarize  # noqa: E402
from elsd_core.data.images import list_images  # noqa: E402
from elsd_core.io.h5 import image_keys, read_features, read_file_attrs  # noqa: E402
from elsd_core.runs.ray_engine import DetectorSpec, run_detection_ray  # noqa: E402

FAST = [
    "--model",
    "random:tiny",
    "--input-size",
    "64",
    "--device",
    "cpu",
    "--threshold",
    "0",
    "--max-lines",
    "12",
    "--workers",
    "1",
]
SPEC = DetectorSpec("random:tiny", input_size=64, threshold=0.0, max_lines=12)
ATOL = 1e-4  # lines in pixels, scores, descriptors: float32 results of other thread counts
BAD = [
    "skipped 'bad/empty.png': empty file (0 bytes)",
    "skipped 'bad/text.jpg': not a readable image (unknown format or corrupt data)",
]
DIE_SHAPE = (56, 72)  # (h, w) of zz_die.png, alone in the last batch


@pytest.fixture(scope="module")
def ray_cluster():
    """One local Ray instance for the module's tests."""
    assert not ray.is_initialized()
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the test-only detector
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    yield
    ray.shutdown()
    ray.cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


class _Dying:
    """A detector whose process dies (os._exit) on a batch holding an image of ``shape``
    while ``marker_dir`` holds fewer than ``deaths`` files (it adds one per death)."""

    def __init__(self, det, marker_dir: str, shape: tuple, deaths: int):
        self.det, self.marker_dir, self.shape, self.deaths = det, Path(marker_dir), shape, deaths

    def __getattr__(self, name):
        return getattr(self.__dict__["det"], name)

    def detect_batch(self, images, descriptors=False):
        if any(im.shape[:2] == self.shape for im in images):
            n = len(list(self.marker_dir.iterdir()))
            if n < self.deaths:
                (self.marker_dir / f"death{n}").touch()
                os._exit(1)
        return self.det.detect_batch(images, descriptors=descriptors)


@dataclass(frozen=True)
class DyingSpec:
    marker_dir: str
    shape: tuple
    deaths: int

    def __call__(self):
        return _Dying(SPEC(), self.marker_dir, self.shape, self.deaths)


def assert_same_results(a, b, atol=ATOL):
    """Same groups and attributes (file and group), data equal within ``atol``."""
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        assert read_file_attrs(fa) == read_file_attrs(fb)
        assert image_keys(fa) == image_keys(fb)
        for k in image_keys(fa):
            assert sorted(fa[k]) == sorted(fb[k])
            assert {n: np.asarray(v).tolist() for n, v in fa[k].attrs.items()} == {
                n: np.asarray(v).tolist() for n, v in fb[k].attrs.items()
            }
            for name in fa[k]:
                x, y = fa[k][name][()], fb[k][name][()]
                assert x.shape == y.shape and x.dtype == y.dtype
                np.testing.assert_allclose(x, y, rtol=0, atol=atol, err_msg=f"{k}/{name}")


@pytest.fixture(scope="module")
def runs(ray_cluster, tmp_path_factory):
    """The scenario: a single-process `elsd detect` (the reference); a Ray run (1 actor)
    whose actor dies twice on the last batch (first try and retry: the batch is lost); the
    file as that run left it; `elsd detect --engine ray` (2 actors) again on that file."""
    from typer.testing import CliRunner

    tmp = tmp_path_factory.mktemp("ray")
    d = tmp / "imgs"
    for i in range(8):
        write_scene(
            d / ("sub" if i % 3 == 0 else "") / f"img_{i}.{'jpg' if i % 2 else 'png'}", 64 + 8 * i, 48 + 4 * i, seed=i
        )
    write_scene(d / "zz_die.png", DIE_SHAPE[1], DIE_SHAPE[0], seed=9)
    (d / "bad").mkdir()
    (d / "bad" / "empty.png").write_bytes(b"")
    (d / "bad" / "text.jpg").write_bytes(b"not an image at all")
    runner = CliRunner()
    common = ["detect", str(d), "-r", "--descriptors", "--batch-size", "2", *FAST]
    local = runner.invoke(app, [*common, "-o", str(tmp / "local.h5")])

    markers = tmp / "markers"
    markers.mkdir()
    phases = []
    killed = run_detection_ray(
        DyingSpec(str(markers), DIE_SHAPE, deaths=2),
        list_images([d], recursive=True),
        tmp / "ray.h5",
        num_workers=1,
        batch_size=2,
        workers=1,
        descriptors=True,
        max_task_retries=1,
        created_by="elsd detect",
        on_phase=phases.append,
    )
    with h5py.File(tmp / "ray.h5", "r") as f:  # a normal open: the file is valid
        left = {k: read_features(f, k)["lines"].shape for k in image_keys(f)}
    deaths = len(list(markers.iterdir()))
    rerun = runner.invoke(
        app,
        [*common, "-o", str(tmp / "ray.h5"), "--engine", "ray", "--num-workers", "2", "--overlay-dir", str(tmp / "ov")],
    )
    return {
        "tmp": tmp,
        "local": local,
        "killed": killed,
        "left": left,
        "deaths": deaths,
        "rerun": rerun,
        "phases": phases,
    }


def test_the_first_seconds_are_reported_as_phases(runs):
    # Ray was already running (the module's cluster): only the actors' start is a phase.
    assert runs["phases"] == ["1 Ray actor loading the model", None]


def test_ray_run_writes_the_file_of_a_single_process_run(runs):
    tmp, rerun = runs["tmp"], runs["rerun"]
    assert rerun.exception is None or isinstance(rerun.exception, SystemExit), rerun.output
    assert_same_results(tmp / "ray.h5", tmp / "local.h5")
    a, b = summarize(tmp / "ray.h5"), summarize(tmp / "local.h5")
    a.pop("file"), b.pop("file")
    assert a == b and a["images"] == 9 and a["created_by"] == "elsd detect"
    # overlays, drawn by the actors: of the image computed, and of those already in the file
    pngs = sorted(p.relative_to(tmp / "ov").as_posix() for p in (tmp / "ov").rglob("*.png"))
    with h5py.File(tmp / "ray.h5", "r") as f:
        assert pngs == sorted(k + ".png" for k in image_keys(f))
    assert "overlays: 9 written (8 of images already in the file), 0 not written" in rerun.stdout


def test_bad_images_in_a_ray_run_are_reported_and_counted(runs):
    local, killed, rerun = runs["local"], runs["killed"], runs["rerun"]
    assert local.exit_code == 1 and "9 images processed, 0 already in the file, 2 failed" in local.stdout
    assert sorted(local.stderr.strip().splitlines()) == BAD
    failed = dict(killed.failed)
    assert [f"skipped {k!r}: {failed[k]}" for k in ("bad/empty.png", "bad/text.jpg")] == BAD
    assert rerun.exit_code == 1, rerun.output  # the bad images count again
    assert "1 images processed, 8 already in the file, 2 failed" in rerun.stdout
    assert sorted(rerun.stderr.strip().splitlines()) == BAD  # one line each, nothing from Ray


def test_killed_worker_leaves_a_valid_file_that_a_rerun_completes(runs):
    killed = runs["killed"]
    assert runs["deaths"] == 2  # its first try and the retry, on the restarted actor
    lost = {k: r for k, r in killed.failed if r.startswith("lost: ")}
    assert list(lost) == ["zz_die.png"] and killed.processed == 8
    with h5py.File(runs["tmp"] / "local.h5", "r") as f:
        assert sorted(runs["left"]) == [k for k in image_keys(f) if k != "zz_die.png"]
    assert set(runs["left"].values()) == {(12, 2, 2)}  # every group in it complete
    assert runs["rerun"].exit_code == 1 and "1 images processed, 8 already in the file" in runs["rerun"].stdout


def test_no_ray_for_a_matches_file(tmp_path):
    """A run into a matches file is refused by open_run: Ray is not started for it."""
    from elsd_core.data.images import ImageItem
    from elsd_core.io.h5 import ResultsFile
    from elsd_core.runs.ray_engine import _needs_ray

    out = tmp_path / "matches.h5"
    ResultsFile(out, settings={"cross_check": True}).write_pairs([("a.png", "b.png", np.zeros(2), np.ones(2))])
    items = [ImageItem(path=tmp_path / "a.png", key="a.png")]
    assert not _needs_ray(items, out, False, None, {"model": "random:tiny"})
    assert _needs_ray(items, tmp_path / "new.h5", False, None, {"model": "random:tiny"})


def test_the_driver_writes_each_batch_as_it_comes(tmp_path, monkeypatch):
    """The driver's loop (_run_on_ray) with Ray's dataset replaced by batches of 2 run
    in-process through _Worker: before each batch is handed over, the file already holds
    the batches before it; a crash at the third batch leaves the first two in the file."""
    from types import SimpleNamespace

    from elsd_core.data.images import ImageItem
    from elsd_core.runs import ray_engine
    from elsd_core.runs.pipeline import open_run

    paths = [tmp_path / "imgs" / f"im{i}.png" for i in range(6)]
    for i, p in enumerate(paths):
        write_scene(p, 40, 32, seed=i)
    items = [ImageItem(p.name, p) for p in paths]
    keys = [p.name for p in paths]
    out = tmp_path / "out.h5"
    seen_before = []

    class Crash(Exception):
        pass

    class Batches:
        def __init__(self, rows, constructor):
            self.rows, self.worker = rows, ray_engine._Worker(**constructor)

        def iter_batches(self, batch_size=None, batch_format="numpy"):
            for n, i in enumerate(range(0, len(self.rows), 2)):
                with h5py.File(out, "r") as f:
                    seen_before.append(image_keys(f))
                if n == 2:
                    raise Crash("the driver died")
                rows = self.rows[i : i + 2]
                yield self.worker({k: np.array([r[k] for r in rows], dtype=object) for k in ("key", "path", "stored")})

    monkeypatch.setattr(ray_engine, "_dataset", lambda ray, rows, *a: Batches(rows, a[-2]))
    monkeypatch.setattr(ray_engine, "_plan_workers", lambda *a, **k: (1, 0))
    fake_ray = SimpleNamespace(exceptions=SimpleNamespace(RayError=RuntimeError))
    with pytest.raises(Crash):
        with open_run(SPEC(), items, out, queue_overlays=False) as run:
            ray_engine._run_on_ray(
                fake_ray,
                SPEC,
                run,
                num_workers=1,
                threads=1,
                gpus=0,
                batch_size=2,
                decode_threads=0,
                lines_from=None,
                overlay_dir=None,
                max_pixels=None,
                max_task_retries=0,
            )
    assert seen_before == [[], keys[:2], keys[:4]]
    with h5py.File(out, "r") as f:
        assert image_keys(f) == keys[:4]
        assert all(read_features(f, k)["lines"].shape == (12, 2, 2) for k in keys[:4])


def test_detector_spec_carries_the_decoding_overrides():
    """What each Ray actor builds: the driver's --refine and --flip reach it."""
    det = DetectorSpec(model="random:tiny", input_size=64, refine=True, flip=True)()
    assert det.config.decode.flip and det.config.decode.refine.enabled
    det = DetectorSpec(model="random:tiny", input_size=64)()
    assert not det.config.decode.flip and not det.config.decode.refine.enabled
