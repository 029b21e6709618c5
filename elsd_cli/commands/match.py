"""`elsd match`: match the lines of two images, or of the pairs of a list (hloc style)."""
from __future__ import annotations

import os

from pathlib import Path
from typing import Annotated, Optional

import typer

from elsd_cli.commands._common import (
    EXIT_INTERRUPTED, EXIT_SOME_FAILED, FLAG, BackendOpt, DeviceOpt, InputSizeOpt, MaxLinesOpt, ModelOpt,
    RefineOpt, ThresholdOpt, check_output_file, dropped_report, load_detector, make_progress, out_console, say,
    sigterm_as_interrupt, usage_error,
)


def match(
    images: Annotated[
        Optional[list[str]],
        typer.Argument(help="Two images to match (leave out with --pairs).", show_default=False),
    ] = None,
    pairs: Annotated[
        Optional[Path],
        typer.Option(help="Text file of pairs, 'name0 name1' per line (hloc style); needs --features."),
    ] = None,
    features: Annotated[
        Optional[Path],
        typer.Option(help="Features file with descriptors (from elsd describe or elsd detect --descriptors)."),
    ] = None,
    output: Annotated[
        Optional[Path],
        typer.Option("--output", "-o", help="Matches file (HDF5). Two-image mode: also stores both images' "
                     "features; default: write nothing. Pairs mode default: matches.h5."),
    ] = None,
    overlay: Annotated[
        Optional[Path],
        typer.Option(help="Two-image mode: write a side-by-side image of the matches (thin lines coloured by "
                     "match score), as PNG or JPEG as its name says (.png, .jpg or .jpeg)."),
    ] = None,
    max_draw: Annotated[
        int, typer.Option(min=0, help="With --overlay: draw at most this many matches, the best by score (0: all).")
    ] = 100,
    cross_check: Annotated[
        bool,
        typer.Option("--cross-check/--no-cross-check", metavar=FLAG, help="Keep only mutual nearest neighbours."),
    ] = True,
    max_distance: Annotated[
        Optional[float],
        typer.Option(min=0.0, max=2.0, help="Reject matches with a larger descriptor L2 distance (a minimum "
                     "cosine score s is the distance sqrt(2 - 2 s)).")
    ] = None,
    min_score: Annotated[
        float,
        typer.Option(min=-1.0, max=1.0, help="Reject matches with a lower cosine similarity (the match score; "
                     "-1: keep all). The default, with --cross-check and no --ratio, has the best F on real "
                     "photos: see docs/matching.md."),
    ] = 0.6,
    ratio: Annotated[
        Optional[float],
        typer.Option(min=0.0, max=1.0, help="Lowe ratio test: nearest/second-nearest distance below this "
                     "(fewer, surer matches: see docs/matching.md)."),
    ] = None,
    model: ModelOpt = "default",
    device: DeviceOpt = "auto",
    input_size: InputSizeOpt = None,
    threshold: ThresholdOpt = None,
    max_lines: MaxLinesOpt = None,
    refine: RefineOpt = None,
    overwrite: Annotated[
        bool,
        typer.Option(metavar=FLAG, help="Replace the output file: start a new one (everything in the old one "
                     "is dropped; the summary says how many groups not in this run) and match every pair "
                     "(default: add to the file, skipping pairs already in it; refused if the file was made "
                     "with other settings)."),
    ] = False,
    backend: BackendOpt = "auto",
    track: Annotated[
        bool,
        typer.Option("--track", metavar=FLAG, help="Track lines through the frames of a video in --features "
                     "(from elsd detect VIDEO --descriptors): ids persist along matches of consecutive "
                     "frames. Output default: tracks.h5."),
    ] = False,
    video_key: Annotated[
        Optional[str],
        typer.Option(help="With --track: the video's key in --features (its file name); needed when the file "
                     "holds several videos."),
    ] = None,
    bridge: Annotated[
        int,
        typer.Option(min=0, help="With --track: resume tracks lost for up to this many frames (0: a missed "
                     "frame ends a track)."),
    ] = 0,
    max_displacement: Annotated[
        Optional[float],
        typer.Option(min=0.0, help="With --track: only match lines whose midpoints moved at most this many "
                     "pixels between frames."),
    ] = None,
) -> None:
    """Match line descriptors: mutual nearest neighbours, cosine at least 0.6 by default.

    Two images: elsd match A.png B.png [-o matches.h5] [--overlay out.png] detects and
    describes both, then matches. A list of pairs: elsd match --pairs pairs.txt
    --features feats.h5 -o matches.h5 uses stored descriptors. Each pair is written as
    matches0 (N0,) (index into image 1's lines, -1 unmatched) and matching_scores0 (N0,)
    (cosine similarity), in the group "name0/name1" (with '/' in names replaced by '-').

    A video: elsd match --track --features out.h5 [--video-key clip.mp4] -o tracks.h5
    matches each frame to the previous one and writes track_ids (N,) per frame group
    ("clip.mp4/000123"), plus the pairs of consecutive frames; tracks are recomputed on
    every run.

    A matches file records the settings that made it (matching options, and the model and
    features file); adding to a file made with other settings is refused (one line naming
    them): use --overwrite to start a new file, or another output file.

    Exit codes: 0 all pairs matched, 1 some pairs failed, 2 bad usage, 130 interrupted.
    """
    opts = dict(cross_check=cross_check, max_distance=max_distance, ratio=ratio,
                min_score=None if min_score <= -1.0 else min_score)
    if track:
        if images or pairs is not None or overlay is not None:
            raise usage_error("--track takes --features only (no images, --pairs or --overlay)")
        if features is None:
            raise usage_error("--track needs --features (from elsd detect VIDEO --descriptors)")
        from elsd_cli.commands._track import run_tracking

        run_tracking(features, output or Path("tracks.h5"), video_key, opts, max_displacement,
                     bridge)
        return
    if video_key is not None or max_displacement is not None or bridge:
        raise usage_error("--video-key, --max-displacement and --bridge go with --track")
    if pairs is not None:
        if images:
            raise usage_error("give either two images or --pairs, not both")
        if features is None:
            raise usage_error("--pairs needs --features (a file with descriptors)")
        if overlay is not None:
            raise usage_error("--overlay is for two-image mode only")
        _match_pairs(pairs, features, output or Path("matches.h5"), overwrite, opts)
        return
    if features is not None:
        raise usage_error("--features goes with --pairs")
    if not images or len(images) != 2:
        raise usage_error(f"give exactly two images (got {len(images or [])}), or --pairs and --features")
    _match_two(images, output, overlay, opts, model, device, input_size, threshold, max_lines,
               backend, refine, overwrite, max_draw)


def _normalized(settings: dict) -> dict:
    import json

    return json.loads(json.dumps(settings, sort_keys=True, default=str))


def _open_matches(output: Path, settings: dict, overwrite: bool, **attrs):
    """The matches file to add to, checked to hold only results of ``settings`` (else a
    one-line usage error naming the settings that differ); with ``overwrite`` a new file.
    Its attributes are then set to ``settings``, which describe every group in it."""
    from elsd_core.inference.pipeline import mismatch_message
    from elsd_core.io.h5 import ResultsFile, ResultsFileError

    try:
        results = ResultsFile(output, new=overwrite)
    except ResultsFileError as e:
        raise usage_error(str(e)) from None
    old = results.attrs.get("settings")
    if (results.pairs or results.images) and old != settings:
        n = f"{len(results.pairs)} pairs" + (f" and {len(results.images)} images" if results.images else "")
        raise usage_error(mismatch_message(output, n, old, settings, unknown=""))
    try:
        results.set_attrs(settings=settings, **attrs)
    except ResultsFileError as e:
        raise usage_error(str(e)) from None
    return results


def _match_two(images, output, overlay, opts, model, device, input_size, threshold, max_lines,
               backend, refine=None, overwrite=False, max_draw=100):
    from elsd_core.data.images import DEFAULT_MAX_PIXELS, ImageError, _read_bytes, decode_image
    from elsd_core.geometry.lines import rescale_segments
    from elsd_core.inference.matching import match_nn, match_quality

    loaded = []
    for p in images:
        if not Path(p).is_file():
            raise usage_error(f"no such file: {p!r}")
        try:
            loaded.append(decode_image(_read_bytes(p), DEFAULT_MAX_PIXELS))
        except ImageError as e:
            raise usage_error(f"{p!r}: {e}") from None
    names = [Path(p).name for p in images]
    if names[0] == names[1]:
        names = [Path(p).as_posix() for p in images]
    results = None
    _check_two_outputs(output, overlay)
    det = load_detector(model, device, input_size, threshold, max_lines, backend, refine)
    if not getattr(det, "has_descriptors", True):
        raise usage_error(f"model {det.name!r} has no descriptor branch")
    if output is not None:
        from elsd_core.inference.pipeline import detector_settings

        det_settings = detector_settings(det, True)
        results = _open_matches(output, _normalized({**det_settings, **opts}), overwrite,
                                model=str(det.name), config=det_settings["config"],
                                created_by="elsd match", matching=opts)
    res = det.detect_batch([img for img, _ in loaded], descriptors=True)
    m, s = match_nn(res[0]["descriptors"], res[1]["descriptors"], **opts)
    n_match = int((m >= 0).sum())
    quality = match_quality(res[0]["lines"], res[1]["lines"], m, s, (loaded[1][0].shape[1], loaded[1][0].shape[0]))
    if results is not None:
        records = []
        for name, (img, size), r in zip(names, loaded, res):
            lines = r["lines"]
            if (img.shape[1], img.shape[0]) != size:
                lines = rescale_segments(lines, (img.shape[1], img.shape[0]), size).astype("float32")
            records.append({"key": name, "lines": lines, "scores": r["scores"],
                            "image_size": size, "descriptors": r["descriptors"]})
        results.write_images(_new_images(results, records, output), model=str(det.name))
        results.write_pairs([(names[0], names[1], m, s, _quality_attrs(quality))])
    if overlay is not None:
        _write_overlay(overlay, loaded, res, m, s, max_draw)
    where = f" -> {output}" if output is not None else ""
    out_console().print(
        f"match: {names[0]!r} {len(m)} lines, {names[1]!r} {len(res[1]['scores'])} lines, "
        f"{n_match} matches{_quality_text(quality)}{where}"
    )
    if n_match and quality["inlier_ratio"] < WEAK_INLIER_RATIO:
        say(f"few matches agree on one geometry ({100 * quality['inlier_ratio']:.0f} % fit one "
            f"homography): the two images may not show the same scene, or many matches are wrong "
            f"(repeated structures; docs/matching.md)")
    if results is not None and (results.dropped_images or results.dropped_pairs):
        from elsd_core.io.h5 import pair_key

        n = (len(results.dropped_images - set(names))
             + len(results.dropped_pairs - {pair_key(names[0], names[1])}))
        if n:
            out_console().print(dropped_report(n))
    if overlay is not None:
        out_console().print(f"overlay -> {overlay}")


# Below this share of matches that fit one homography, two-image mode says the images may
# be unrelated (unrelated photos: 10-23 %; consecutive video frames and warped copies:
# 65-94 %; docs/matching.md).
WEAK_INLIER_RATIO = 0.4


def _quality_text(q: dict) -> str:
    """`` (median score 0.71; 35 fit one homography, 95 %)`` for the summary line."""
    if not q["matches"]:
        return ""
    fit = (f"; {q['homography_inliers']} fit one homography, {100 * q['inlier_ratio']:.0f} %"
           if q["matches"] >= 5 else "; too few to fit a homography")
    return f" (median score {q['score_median']:.2f}{fit})"


def _quality_attrs(q: dict) -> dict:
    """The pair group attributes of the match quality (docs/matching.md)."""
    return {"homography_inliers": q["homography_inliers"], "inlier_ratio": float(q["inlier_ratio"]),
            "homography_tolerance_px": q["tolerance_px"], "score_median": q["score_median"]}


def _check_two_outputs(output: Path | None, overlay: Path | None) -> None:
    """A usage error (exit 2) unless the results file and the overlay can be written."""
    from elsd_core.io.h5 import ResultsFileError, check_output
    from elsd_core.io.viz import IMAGE_SUFFIXES

    if output is not None:
        try:
            check_output(output)
        except ResultsFileError as e:
            raise usage_error(str(e)) from None
    if overlay is not None:
        check_output_file(overlay, "--overlay", IMAGE_SUFFIXES)


def _write_overlay(overlay: Path, loaded, res, m, s, max_draw: int) -> None:
    from elsd_core.io.viz import draw_matches, save_image

    try:
        save_image(overlay, draw_matches(loaded[0][0], loaded[1][0], res[0]["lines"], res[1]["lines"],
                                         m, s, max_draw=max_draw or None))
    except OSError as e:
        raise usage_error(f"cannot write --overlay {str(overlay)!r}: {e.strerror or e}") from None


def _new_images(results, records: list[dict], output: Path) -> list[dict]:
    """The records of images not yet in the two-image matches file ``results``. An image
    already in it (matched before with another image) is kept as stored, so that the
    pairs that index its lines stay valid; if its stored lines differ from this run's
    (beyond float rounding: another image of the same name), a one-line usage error."""
    from elsd_core.io.merge import same_values

    held = [r for r in records if r["key"] in results.images]
    if not held:
        return records
    stored = results.read_images(r["key"] for r in held)
    for r in held:
        if not same_values(stored[r["key"]]["lines"], r["lines"]):
            raise usage_error(
                f"{str(output)!r} already holds other lines for {r['key']!r} (another image of that "
                "name?); use another output file, or --overwrite to start a new file (drops them)"
            )
    return [r for r in records if r["key"] not in results.images]


def _parse_pairs(path: Path, known: set[str]) -> list[tuple[str, str]]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise usage_error(f"cannot read pairs file {str(path)!r}: {e}") from None
    out = []
    for i, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) != 2:
            # Names with spaces: find the split where both halves are known images.
            splits = [(line[:k].strip(), line[k:].strip()) for k, c in enumerate(line) if c.isspace()]
            splits = [sp for sp in splits if sp[0] in known and sp[1] in known]
            if len(splits) != 1:
                raise usage_error(f"{path}:{i}: expected 'name0 name1', got {line!r}")
            parts = list(splits[0])
        out.append((parts[0], parts[1]))
    return list(dict.fromkeys(out))  # a pair listed twice is matched once


_GROUP_HINT = "(pair groups replace '/' by '-' in names, as hloc's do): rename one of the images"


def _refuse_shared_groups(pairs: list[tuple[str, str]], pairs_path: Path, output: Path) -> None:
    """Exit 2 when two pairs would share one HDF5 group (``a/b.png`` and ``a-b.png`` with
    the same partner): the later would replace the earlier."""
    from elsd_core.io.h5 import colliding_pairs, pair_key

    clashes = colliding_pairs(pairs)
    if clashes:
        (a, b), (c, d) = clashes[0]
        more = f" (and {len(clashes) - 1} more)" if len(clashes) > 1 else ""
        raise usage_error(f"{pairs_path}: pairs ({a}, {b}) and ({c}, {d}) would share the group "
                          f"{pair_key(a, b)!r} of {str(output)!r}{more} {_GROUP_HINT}")


def _refuse_groups_of_other_pairs(pairs: list[tuple[str, str]], results, output: Path) -> None:
    """Exit 2 when a pair's group in the existing ``output`` holds another pair (it would
    be skipped as done)."""
    from elsd_core.io.h5 import open_results, pair_key, stored_pair

    held = [p for p in pairs if pair_key(*p) in results.pairs]
    if not held:
        return
    with open_results(results.path, "r") as f:
        for pair in held:
            stored = stored_pair(f, pair_key(*pair))
            if stored is not None and stored != pair:
                raise usage_error(f"the group {pair_key(*pair)!r} of {str(output)!r} holds the pair "
                                  f"({stored[0]}, {stored[1]}), not ({pair[0]}, {pair[1]}) "
                                  f"{_GROUP_HINT}, or write to another file")


def _check_pair_inputs(pairs_path, features, output) -> None:
    """Exit 2 unless the pairs and features files exist and differ from the output."""
    if not pairs_path.is_file():
        raise usage_error(f"pairs file {str(pairs_path)!r} does not exist")
    if not features.is_file():
        raise usage_error(f"features file {str(features)!r} does not exist")
    if features.resolve() == output.resolve():
        raise usage_error("write matches to another file than --features (-o matches.h5)")


def _pairs_settings(feats, features, opts) -> dict:
    """The settings a matches file made from ``feats`` with ``opts`` records."""
    from elsd_core.io.h5 import read_file_attrs

    fattrs = read_file_attrs(feats)
    fsettings = fattrs.get("settings") if isinstance(fattrs.get("settings"), dict) else {}
    return _normalized({**opts, "features": features.name,
                        "model": fsettings.get("model", fattrs.get("model")),
                        "config": fsettings.get("config", fattrs.get("config"))})


def _relative_to_output(features, output) -> str:
    try:
        return os.path.relpath(features.resolve(), output.resolve().parent)
    except ValueError:  # another drive (Windows)
        return str(features.resolve())


def _match_pairs(pairs_path, features, output, overwrite, opts):
    import time

    from elsd_core.io.h5 import ResultsFileError, image_keys as list_images, open_results, pair_key, read_features
    from elsd_core.inference.matching import match_nn

    _check_pair_inputs(pairs_path, features, output)
    try:
        feats = open_results(features, "r")
    except ResultsFileError as e:
        raise usage_error(str(e)) from None
    with feats:
        known = set(list_images(feats))
        if known and not any("descriptors" in feats[k] for k in list(known)[:1]):
            raise usage_error(
                f"{str(features)!r} has no descriptors: run elsd describe, or elsd detect --descriptors"
            )
        pairs = _parse_pairs(pairs_path, known)
        if not pairs:
            raise usage_error(f"no pairs in {str(pairs_path)!r}")
        _refuse_shared_groups(pairs, pairs_path, output)
        results = _open_matches(output, _pairs_settings(feats, features, opts), overwrite,
                                created_by="elsd match", features=features.name,
                                features_path=_relative_to_output(features, output), matching=opts)
        _refuse_groups_of_other_pairs(pairs, results, output)
        todo = [p for p in pairs if overwrite or pair_key(*p) not in results.pairs]
        skipped = len(pairs) - len(todo)
        cache: dict[str, dict] = {}

        def get(name):
            if name not in cache:
                if len(cache) > 256:
                    cache.pop(next(iter(cache)))
                cache[name] = read_features(feats, name)
            return cache[name]

        failed, n_matches, pending = 0, 0, []
        t0 = last = time.perf_counter()
        progress = make_progress("pair")
        try:
            with sigterm_as_interrupt(), progress:
                task = progress.add_task("match", total=len(todo))
                for n0, n1 in todo:
                    progress.advance(task)
                    missing = [n for n in (n0, n1) if n not in known]
                    if missing:
                        failed += 1
                        say(f"skipped pair ({n0!r}, {n1!r}): {missing[0]!r} is not in {features.name!r}")
                        continue
                    f0, f1 = get(n0), get(n1)
                    if "descriptors" not in f0 or "descriptors" not in f1:
                        failed += 1
                        say(f"skipped pair ({n0!r}, {n1!r}): no descriptors stored")
                        continue
                    m, s = match_nn(f0["descriptors"], f1["descriptors"], **opts)
                    n_matches += int((m >= 0).sum())
                    pending.append((n0, n1, m, s))
                    if len(pending) >= 512 or time.perf_counter() - last > 2.0:
                        results.write_pairs(pending)
                        pending, last = [], time.perf_counter()
                results.write_pairs(pending)
        except KeyboardInterrupt:
            results.write_pairs(pending)
            say(f"interrupted: finished pairs are saved in {str(output)!r}; run the same command again to continue")
            raise typer.Exit(EXIT_INTERRUPTED) from None
    done = len(todo) - failed
    secs = time.perf_counter() - t0
    out_console().print(
        f"match: {done} pairs matched, {skipped} already in the file, {failed} failed; "
        f"{n_matches} matches ({n_matches / done if done else 0:.1f}/pair); {secs:.1f} s -> {output}"
    )
    dropped = len(results.dropped_images) + len(results.dropped_pairs - {pair_key(*p) for p in pairs})
    if dropped:
        out_console().print(dropped_report(dropped))
    if failed:
        raise typer.Exit(EXIT_SOME_FAILED)
