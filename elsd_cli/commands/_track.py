"""``elsd match --track``: line tracks over the frames of a video in a features file
(the work: :func:`elsd_core.runs.tracking.track_video`)."""

from __future__ import annotations

from pathlib import Path

from elsd_cli.commands._common import core_error, out_console, usage_error


def run_tracking(
    features: Path, output: Path, video_key: str | None, opts: dict, max_displacement: float | None, bridge: int = 0
) -> None:
    """Track the video's frames of ``features`` into ``output``, report."""
    from elsd_core.inference.params import ParameterError
    from elsd_core.io.errors import MissingDescriptorsError, ResultsFileError
    from elsd_core.runs.tracking import track_video

    try:
        s = track_video(
            features,
            output,
            video_key,
            max_displacement=max_displacement,
            bridge=bridge,
            created_by="elsd match --track",
            **opts,
        )
    except MissingDescriptorsError as e:
        raise usage_error(f"{e}: run elsd detect VIDEO --descriptors") from None
    except (ResultsFileError, ParameterError) as e:
        raise core_error(e) from None
    out_console().print(
        f"track: {s.video_key!r} {len(s.frames)} frames, {s.tracks} tracks (mean length "
        f"{s.mean_length:.1f} frames, longest {s.max_length}); {s.seconds:.1f} s -> {output}"
    )
