"""``elsd match --track``: line tracks over the frames of a video in a features file."""
from __future__ import annotations

from pathlib import Path

from elsd_cli.commands._common import out_console, usage_error


def run_tracking(features: Path, output: Path, video_key: str | None, opts: dict,
                 max_displacement: float | None, bridge: int = 0) -> None:
    """Read the video's frames from ``features``, track, write ``output``, report."""
    import time

    from elsd_core.io.h5 import ResultsFileError, image_keys as list_images, open_results, read_features
    from elsd_core.inference.tracking import track_lines, track_stats, write_tracks
    from elsd_core.inference.video import frame_keys, video_keys

    if not features.is_file():
        raise usage_error(f"features file {str(features)!r} does not exist")
    if output.exists() and features.resolve() == output.resolve():
        raise usage_error("write tracks to another file than --features (-o tracks.h5)")
    t0 = time.perf_counter()
    try:
        with open_results(features, "r") as f:
            keys = list_images(f)
            videos = video_keys(keys)
            if video_key is None:
                if len(videos) != 1:
                    found = ", ".join(map(repr, videos)) or "none"
                    raise usage_error(f"give --video-key: {str(features)!r} holds the frames of "
                                      f"{len(videos)} videos ({found})")
                video_key = videos[0]
            frames = frame_keys(keys, video_key)
            if not frames:
                raise usage_error(f"no frames of {video_key!r} in {str(features)!r} "
                                  f"(videos: {', '.join(map(repr, videos)) or 'none'})")
            feats = [read_features(f, k) for k in frames]
    except ResultsFileError as e:
        raise usage_error(str(e)) from None
    if any("descriptors" not in x for x in feats):
        raise usage_error(f"{str(features)!r} has frames without descriptors: run "
                          "elsd detect VIDEO --descriptors")
    ids, links = track_lines(feats, max_displacement=max_displacement, bridge=bridge, **opts)
    try:
        write_tracks(output, video_key, frames, ids, links, created_by="elsd match --track",
                     features=features.name,
                     matching={**opts, "max_displacement": max_displacement, "bridge": bridge})
    except (ResultsFileError, OSError) as e:
        raise usage_error(f"cannot write {str(output)!r}: {e}") from None
    st = track_stats(ids)
    out_console().print(
        f"track: {video_key!r} {len(frames)} frames, {st['tracks']} tracks (mean length "
        f"{st['mean_length']:.1f} frames, longest {st['max_length']}); "
        f"{time.perf_counter() - t0:.1f} s -> {output}"
    )
