"""`elsd match`: match the lines of two images, or of the pairs of a list (hloc style)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from elsd_cli.commands._common import (
    EXIT_SOME_FAILED,
    FLAG,
    BackendOpt,
    DeviceOpt,
    InputSizeOpt,
    MaxLinesOpt,
    ModelOpt,
    RefineOpt,
    ThresholdOpt,
    check_output_file,
    core_error,
    dropped_report,
    load_detector,
    make_progress,
    out_console,
    saved_on_interrupt,
    say,
    usage_error,
)


def match(
    images: Annotated[
        list[str] | None,
        typer.Argument(help="Two images to match (leave out with --pairs).", show_default=False),
    ] = None,
    pairs: Annotated[
        Path | None,
        typer.Option(help="Text file of pairs, 'name0 name1' per line (hloc style); needs --features."),
    ] = None,
    features: Annotated[
        Path | None,
        typer.Option(help="Features file with descriptors (from elsd describe or elsd detect --descriptors)."),
    ] = None,
    output: Annotated[
        Path | None,
        typer.Option(
            "--output",
            "-o",
            help="Matches file (HDF5). Two-image mode: also stores both images' "
            "features; default: write nothing. Pairs mode default: matches.h5.",
        ),
    ] = None,
    overlay: Annotated[
        Path | None,
        typer.Option(
            help="Two-image mode: write a side-by-side image of the matches (thin lines coloured by "
            "match score), as PNG or JPEG as its name says (.png, .jpg or .jpeg)."
        ),
    ] = None,
    max_draw: Annotated[
        int, typer.Option(min=0, help="With --overlay: draw at most this many matches, the best by score (0: all).")
    ] = 100,
    cross_check: Annotated[
        bool,
        typer.Option("--cross-check/--no-cross-check", metavar=FLAG, help="Keep only mutual nearest neighbours."),
    ] = True,
    max_distance: Annotated[
        float | None,
        typer.Option(
            min=0.0,
            max=2.0,
            help="Reject matches with a larger descriptor L2 distance (a minimum "
            "cosine score s is the distance sqrt(2 - 2 s)).",
        ),
    ] = None,
    min_score: Annotated[
        float,
        typer.Option(
            min=-1.0,
            max=1.0,
            help="Reject matches with a lower cosine similarity (the match score; "
            "-1: keep all). The default, with --cross-check and no --ratio, has the best F on real "
            "photos: see docs/matching.md.",
        ),
    ] = 0.6,
    ratio: Annotated[
        float | None,
        typer.Option(
            min=0.0,
            max=1.0,
            help="Lowe ratio test: nearest/second-nearest distance below this "
            "(fewer, surer matches: see docs/matching.md).",
        ),
    ] = None,
    model: ModelOpt = "default",
    device: DeviceOpt = "auto",
    input_size: InputSizeOpt = None,
    threshold: ThresholdOpt = None,
    max_lines: MaxLinesOpt = None,
    refine: RefineOpt = None,
    overwrite: Annotated[
        bool,
        typer.Option(
            metavar=FLAG,
            help="Replace the output file: start a new one (everything in the old one "
            "is dropped; the summary says how many groups not in this run) and match every pair "
            "(default: add to the file, skipping pairs already in it; refused if the file was made "
            "with other settings).",
        ),
    ] = False,
    backend: BackendOpt = "auto",
    track: Annotated[
        bool,
        typer.Option(
            "--track",
            metavar=FLAG,
            help="Track lines through the frames of a video in --features "
            "(from elsd detect VIDEO --descriptors): ids persist along matches of consecutive "
            "frames. Output default: tracks.h5.",
        ),
    ] = False,
    video_key: Annotated[
        str | None,
        typer.Option(
            help="With --track: the video's key in --features (its file name); needed when the file "
            "holds several videos."
        ),
    ] = None,
    bridge: Annotated[
        int,
        typer.Option(
            min=0, help="With --track: resume tracks lost for up to this many frames (0: a missed frame ends a track)."
        ),
    ] = 0,
    max_displacement: Annotated[
        float | None,
        typer.Option(
            min=0.0,
            help="With --track: only match lines whose midpoints moved at most this many pixels between frames.",
        ),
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
    opts = dict(
        cross_check=cross_check,
        max_distance=max_distance,
        ratio=ratio,
        min_score=None if min_score <= -1.0 else min_score,
    )
    if track:
        if images or pairs is not None or overlay is not None:
            raise usage_error("--track takes --features only (no images, --pairs or --overlay)")
        if features is None:
            raise usage_error("--track needs --features (from elsd detect VIDEO --descriptors)")
        from elsd_cli.commands._track import run_tracking

        run_tracking(features, output or Path("tracks.h5"), video_key, opts, max_displacement, bridge)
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
    _match_two(
        images,
        output,
        overlay,
        opts,
        model,
        device,
        input_size,
        threshold,
        max_lines,
        backend,
        refine,
        overwrite,
        max_draw,
    )


def _match_two(
    images,
    output,
    overlay,
    opts,
    model,
    device,
    input_size,
    threshold,
    max_lines,
    backend,
    refine=None,
    overwrite=False,
    max_draw=100,
):
    from elsd_core.inference.matching import match_nn, match_quality
    from elsd_core.io.h5 import ResultsFileError
    from elsd_core.runs.match_run import normalized, open_matches

    loaded, names = _load_two(images)
    results = None
    _check_two_outputs(output, overlay)
    det = load_detector(model, device, input_size, threshold, max_lines, backend, refine)
    if not getattr(det, "has_descriptors", True):
        raise usage_error(f"model {det.name!r} has no descriptor branch")
    if output is not None:
        from elsd_core.runs.pipeline import detector_settings

        det_settings = detector_settings(det, True)
        try:
            results = open_matches(
                output,
                normalized({**det_settings, **opts}),
                overwrite,
                model=str(det.name),
                config=det_settings["config"],
                created_by="elsd match",
                matching=opts,
            )
        except ResultsFileError as e:
            raise core_error(e) from None
    res = det.detect_batch([img for img, _ in loaded], descriptors=True)
    m, s = match_nn(res[0]["descriptors"], res[1]["descriptors"], **opts)
    n_match = int((m >= 0).sum())
    quality = match_quality(res[0]["lines"], res[1]["lines"], m, s, (loaded[1][0].shape[1], loaded[1][0].shape[0]))
    if results is not None:
        _write_two(results, output, names, loaded, res, m, s, quality, str(det.name))
    if overlay is not None:
        _write_overlay(overlay, loaded, res, m, s, max_draw)
    _report_two(names, res, m, n_match, quality, output, results, overlay)


def _load_two(images) -> tuple[list, list[str]]:
    """The two images decoded (``[(rgb, original (w, h))] x 2``) and their names in the
    file (base names, or the paths when the base names are the same), or a usage error."""
    from elsd_core.data.images import DEFAULT_MAX_PIXELS, ImageError, _read_bytes, decode_image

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
    return loaded, names


def _report_two(names, res, m, n_match: int, quality: dict, output, results, overlay) -> None:
    """Two-image mode's summary: the counts and match quality, a warning when few matches
    agree, the groups ``--overwrite`` dropped, the overlay's path."""
    where = f" -> {output}" if output is not None else ""
    out_console().print(
        f"match: {names[0]!r} {len(m)} lines, {names[1]!r} {len(res[1]['scores'])} lines, "
        f"{n_match} matches{_quality_text(quality)}{where}"
    )
    if n_match and quality["inlier_ratio"] < WEAK_INLIER_RATIO:
        say(
            f"few matches agree on one geometry ({100 * quality['inlier_ratio']:.0f} % fit one "
            f"homography): the two images may not show the same scene, or many matches are wrong "
            f"(repeated structures; docs/matching.md)"
        )
    if results is not None and (results.dropped_images or results.dropped_pairs):
        from elsd_core.io.h5 import pair_key

        n = len(results.dropped_images - set(names)) + len(results.dropped_pairs - {pair_key(names[0], names[1])})
        if n:
            out_console().print(dropped_report(n))
    if overlay is not None:
        out_console().print(f"overlay -> {overlay}")


# Below this share of matches that fit one homography, two-image mode says the images may
# be unrelated: it lies between unrelated photos and related ones in
# benchmarks/results/match-quality.json (docs/matching.md).
WEAK_INLIER_RATIO = 0.4


def _quality_text(q: dict) -> str:
    """`` (median score 0.71; 35 fit one homography, 95 %)`` for the summary line."""
    if not q["matches"]:
        return ""
    fit = (
        f"; {q['homography_inliers']} fit one homography, {100 * q['inlier_ratio']:.0f} %"
        if q["matches"] >= 5
        else "; too few to fit a homography"
    )
    return f" (median score {q['score_median']:.2f}{fit})"


def _quality_attrs(q: dict) -> dict:
    """The pair group attributes of the match quality (docs/matching.md)."""
    return {
        "homography_inliers": q["homography_inliers"],
        "inlier_ratio": float(q["inlier_ratio"]),
        "homography_tolerance_px": q["tolerance_px"],
        "score_median": q["score_median"],
    }


def _write_two(results, output: Path, names, loaded, res, m, s, quality: dict, model: str) -> None:
    """Two-image mode: write both images' features (in original pixels; those of an image
    already in the file are kept) and the pair."""
    from elsd_core.geometry.lines import rescale_segments
    from elsd_core.io.h5 import ResultsFileError
    from elsd_core.runs.match_run import new_images

    records = []
    for name, (img, size), r in zip(names, loaded, res):
        lines = r["lines"]
        if (img.shape[1], img.shape[0]) != size:
            lines = rescale_segments(lines, (img.shape[1], img.shape[0]), size).astype("float32")
        records.append(
            {"key": name, "lines": lines, "scores": r["scores"], "image_size": size, "descriptors": r["descriptors"]}
        )
    try:
        records = new_images(results, records, output)
    except ResultsFileError as e:
        raise core_error(e) from None
    results.write_images(records, model=model)
    results.write_pairs([(names[0], names[1], m, s, _quality_attrs(quality))])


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
        save_image(
            overlay,
            draw_matches(loaded[0][0], loaded[1][0], res[0]["lines"], res[1]["lines"], m, s, max_draw=max_draw or None),
        )
    except OSError as e:
        raise usage_error(f"cannot write --overlay {str(overlay)!r}: {e.strerror or e}") from None


def _match_pairs(pairs_path: Path, features: Path, output: Path, overwrite: bool, opts: dict) -> None:
    """``elsd match --pairs``: :func:`elsd_core.runs.match_run.run_matching`, with a
    progress bar, each failed pair on one line, and the summary."""
    from elsd_core.inference.params import ParameterError
    from elsd_core.io.errors import MissingDescriptorsError, ResultsFileError
    from elsd_core.io.pairs import PairsFileError
    from elsd_core.runs.match_run import run_matching

    progress = make_progress("pair")
    state = {"task": None}

    def on_start(n: int) -> None:
        state["task"] = progress.add_task("match", total=n)

    def on_error(pair: tuple[str, str], reason: str) -> None:
        say(f"skipped pair ({pair[0]!r}, {pair[1]!r}): {reason}")

    try:
        with saved_on_interrupt("finished pairs", output), progress:
            s = run_matching(
                pairs_path,
                features,
                output,
                overwrite=overwrite,
                created_by="elsd match",
                on_start=on_start,
                on_pair=lambda n0, n1, n: progress.advance(state["task"]),
                on_error=on_error,
                **opts,
            )
    except MissingDescriptorsError as e:
        raise usage_error(f"{e}: run elsd describe, or elsd detect --descriptors") from None
    except (PairsFileError, ResultsFileError, ParameterError) as e:
        raise core_error(e) from None
    out_console().print(
        f"match: {s.matched} pairs matched, {s.skipped} already in the file, {len(s.failed)} failed; "
        f"{s.matches} matches ({s.matches_per_pair:.1f}/pair); {s.seconds:.1f} s -> {output}"
    )
    if s.dropped:
        out_console().print(dropped_report(s.dropped))
    if s.failed:
        raise typer.Exit(EXIT_SOME_FAILED)
