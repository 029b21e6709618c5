"""Video input: frames decoded with ``cv2.VideoCapture`` and detected like images.

Frame *keys* are ``"<video key>/<frame index, 6 digits>"`` (``clip.mp4/000123``), the
index counting decoded frames from 0 in stream order; the video key is the file name. In
a results file each frame is an image group nested under the video's group, so every
reader of image groups works on videos too, and resuming skips frames already written.

    >>> from elsd_core.runs.video import run_video
    >>> run_video(detector, "clip.mp4", "out.h5", every=5)
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from elsd_core.data.images import DEFAULT_MAX_PIXELS, ImageItem, LoadedImage

VIDEO_EXTENSIONS = frozenset(".mp4 .m4v .mov .avi .mkv .webm .mpg .mpeg .wmv .flv .mjpeg".split())
FRAME_DIGITS = 6


class VideoError(Exception):
    """A video that cannot be read; ``str(e)`` is one line."""


@dataclass(frozen=True)
class VideoInfo:
    """``frames``: decodable frames (counted, not the container's claim); ``fps`` (0 if
    unknown); ``size`` (w, h)."""

    frames: int
    fps: float
    size: tuple[int, int]


def is_video_file(path: str | Path) -> bool:
    """True if ``path``'s extension is one of :data:`VIDEO_EXTENSIONS` (case-insensitive)."""
    return Path(str(path)).suffix.lower() in VIDEO_EXTENSIONS


def expand_video_inputs(inputs: list[str]) -> list[str]:
    """Video inputs with glob patterns (``'clips/*.mp4'``) expanded, sorted; other inputs
    are kept as given. Raises FileNotFoundError (one line) for a pattern matching nothing."""
    import glob

    out = []
    for p in inputs:
        if glob.has_magic(p):
            found = sorted(glob.glob(p))
            if not found:
                raise FileNotFoundError(f"no videos match {p!r}")
            out += found
        else:
            out.append(p)
    return out


def frame_key(video_key: str, index: int) -> str:
    """``("clip.mp4", 123) -> "clip.mp4/000123"``."""
    return f"{video_key}/{index:0{FRAME_DIGITS}d}"


def parse_frame_key(key: str) -> tuple[str, int] | None:
    """``"clip.mp4/000123" -> ("clip.mp4", 123)``; None if ``key`` is not a frame key."""
    video, _, last = key.rpartition("/")
    if not video or len(last) < FRAME_DIGITS or not last.isdigit():
        return None
    return video, int(last)


def frame_keys(keys: Sequence[str], video_key: str) -> list[str]:
    """The frame keys of one video among ``keys``, by frame index."""
    found = [(p[1], k) for k in keys if (p := parse_frame_key(k)) and p[0] == video_key]
    return [k for _, k in sorted(found)]


def video_keys(keys: Sequence[str]) -> list[str]:
    """The distinct video keys among ``keys`` (sorted)."""
    return sorted({p[0] for k in keys if (p := parse_frame_key(k))})


def _open(path: str | Path):
    import cv2

    if not Path(path).is_file():
        raise VideoError(f"no such video: {str(path)!r}")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise VideoError(f"{str(path)!r} cannot be opened as a video")
    return cap


def video_info(path: str | Path) -> VideoInfo:
    """Count the frames of a video by demuxing it once (``grab``, no colour conversion);
    containers' frame counts are often wrong. Raises VideoError (unreadable, no frames)."""
    import cv2

    cap = _open(path)
    try:
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        n = 0
        while cap.grab():
            n += 1
    finally:
        cap.release()
    if n == 0:
        raise VideoError(f"{str(path)!r} has no decodable frame")
    return VideoInfo(n, fps if np.isfinite(fps) else 0.0, size)


def iter_frames(path: str | Path, indices: Sequence[int] | None = None) -> Iterator[tuple[int, np.ndarray]]:
    """Decode frames in stream order.

    Args:
        indices: increasing frame indices to return (others are grabbed, not converted);
            None: every frame.
    Yields:
        ``(index, (H, W, 3) uint8 RGB)``; stops at the end of the stream.
    """
    import cv2

    wanted = None if indices is None else iter(sorted(indices))
    nxt = None if wanted is None else next(wanted, None)
    cap = _open(path)
    try:
        i = 0
        while wanted is None or nxt is not None:
            if not cap.grab():
                return
            if wanted is None or i == nxt:
                ok, bgr = cap.retrieve()
                if ok and bgr is not None:
                    yield i, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
                if wanted is not None:
                    nxt = next(wanted, None)
            i += 1
    finally:
        cap.release()


def frame_items(video_key: str, path: str | Path, n_frames: int, every: int = 1) -> list[ImageItem]:
    """Items for frames 0, every, 2*every, ... < n_frames (keys: :func:`frame_key`)."""
    return [ImageItem(frame_key(video_key, i), Path(path)) for i in range(0, n_frames, max(1, every))]


def frame_source(
    path: str | Path, max_pixels: int | None = DEFAULT_MAX_PIXELS
) -> Callable[[list[ImageItem]], Iterator[LoadedImage]]:
    """A ``source`` for :func:`elsd_core.runs.pipeline.run_detection`: decodes the requested
    frame items of one video in order; a frame that cannot be decoded gets ``error``."""
    from elsd_core.data.images import _fit

    def source(items: list[ImageItem]) -> Iterator[LoadedImage]:
        index = {parse_frame_key(it.key)[1]: it for it in items}
        done = set()
        try:
            for i, rgb in iter_frames(path, sorted(index)):
                size = (rgb.shape[1], rgb.shape[0])
                img = _fit(rgb, max_pixels) if max_pixels is not None else rgb
                done.add(i)
                yield LoadedImage(index[i], np.ascontiguousarray(img), size)
        except VideoError as e:
            reason = str(e)
        else:
            reason = "frame not decodable (the video ended before it)"
        for i in sorted(set(index) - done):
            yield LoadedImage(index[i], error=reason)

    return source


def run_video(
    detector,
    path: str | Path,
    output: str | Path,
    *,
    key: str | None = None,
    every: int = 1,
    info: VideoInfo | None = None,
    **kwargs,
):
    """Detect lines in every ``every``-th frame of a video into a results file.

    Args:
        detector: a Detector (or any backend with its interface).
        path: the video file; ``key`` its key (default: the file name).
        info: :func:`video_info` of it, if already known.
        kwargs: the options of :func:`elsd_core.runs.pipeline.run_detection`
            (``options``, a :class:`~elsd_core.runs.pipeline.DetectionOptions`, and its
            fields: ``batch_size``, ``descriptors``, ``overlay_dir``, hooks, ...;
            ``overwrite`` starts a new ``output``, dropping what it held, other videos'
            frames too).
    Returns:
        the :class:`elsd_core.runs.pipeline.RunSummary`; frames already in ``output`` are skipped.
    """
    from elsd_core.runs.pipeline import DetectionOptions, run_detection

    info = info or video_info(path)
    key = key or Path(path).name
    items = frame_items(key, path, info.frames, every)
    opts = DetectionOptions.of(kwargs.pop("options", None), kwargs)
    return run_detection(detector, items, output, opts, source=frame_source(path, opts.max_pixels))


# The file name suffixes :func:`video_writer` writes (mp4v for the first three, MJPG for .avi).
VIDEO_SUFFIXES = (".mp4", ".m4v", ".mov", ".avi")


def video_writer(path: str | Path, fps: float, size: tuple[int, int]):
    """An opened ``cv2.VideoWriter`` (mp4v for .mp4/.m4v/.mov, MJPG for .avi).

    Raises:
        VideoError: a suffix not in :data:`VIDEO_SUFFIXES`, or the writer did not open.
    """
    import cv2

    path = Path(path)
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise VideoError(f"cannot write video {str(path)!r}: the file name must end in {', '.join(VIDEO_SUFFIXES)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    codec = "mp4v" if path.suffix.lower() in (".mp4", ".m4v", ".mov") else "MJPG"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec), max(fps, 1.0), size)
    if not writer.isOpened():
        raise VideoError(f"cannot write video {str(path)!r} (codec {codec})")
    return writer


def write_overlay_video(
    video_path: str | Path,
    results_path: str | Path,
    out_path: str | Path,
    *,
    key: str | None = None,
    fps: float | None = None,
) -> int:
    """The frames of a video that have lines in a results file, with their lines drawn,
    as a video. Reads the lines back from the file, so after a resumed run the overlay
    still covers every frame in it.

    Args:
        fps: output frame rate; default the source's divided by the frame step.
    Returns:
        the number of frames written.
    """
    import cv2

    from elsd_core.io.h5 import image_keys, open_results, read_features
    from elsd_core.io.viz import draw_lines

    key = key or Path(video_path).name
    with open_results(results_path, "r") as f:
        keys = frame_keys(image_keys(f), key)
        feats = {parse_frame_key(k)[1]: read_features(f, k) for k in keys}
    if not feats:
        raise VideoError(f"no frames of {key!r} in {str(results_path)!r}")
    idx = sorted(feats)
    if fps is None:
        step = int(np.median(np.diff(idx))) if len(idx) > 1 else 1
        src = cv2.VideoCapture(str(video_path))
        fps = float(src.get(cv2.CAP_PROP_FPS) or 25.0) / max(step, 1)
        src.release()
    writer, n = None, 0
    try:
        for i, rgb in iter_frames(video_path, idx):
            if writer is None:
                writer = video_writer(out_path, fps, (rgb.shape[1], rgb.shape[0]))
            canvas = draw_lines(rgb, feats[i]["lines"], feats[i]["scores"])
            writer.write(cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR))
            n += 1
    finally:
        if writer is not None:
            writer.release()
    return n
