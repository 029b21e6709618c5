"""Line tracks over video frames: descriptor matching between consecutive frames, with
ids carried along the matches.

Frame ``t`` gets ``track_ids`` (N_t,) int64: a line matched to line ``i`` of frame ``t-1``
keeps that line's id; an unmatched line starts a new id (never reused). By default a track
that misses one frame ends and its line gets a new id when it comes back; with
``bridge=K`` the lines still unmatched in frame ``t`` are also matched (same options)
against the last appearance of the tracks lost 1 to K frames before ``t-1`` (descriptors
also within ``bridge_max_distance``), and resume their ids.

    >>> from elsd_core.runs.tracking import track_lines
    >>> ids, links = track_lines([feats0, feats1, feats2], max_displacement=20, bridge=2)

Tracks files (``elsd match --track``) hold, per video (docs/conventions.md): one group per
frame ``<video key>/<frame>`` with ``track_ids``, and one hloc-style pair group per pair of
consecutive frames with ``matches0`` and ``matching_scores0``.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from elsd_core.inference.matching import NOT_A_CANDIDATE, match_nn, match_similarity

TRACKS_MARKER = "track_ids"


def midpoints(lines: np.ndarray) -> np.ndarray:
    """(N, 2, 2) segments -> (N, 2) midpoints."""
    return np.asarray(lines, np.float32).reshape(-1, 2, 2).mean(1)


def link_frames(
    feats0: dict,
    feats1: dict,
    *,
    cross_check: bool = True,
    max_distance: float | None = None,
    ratio: float | None = None,
    max_displacement: float | None = None,
    min_score: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Match the lines of two frames.

    Args:
        feats0, feats1: dicts with ``descriptors`` (N_k, D) unit rows and, when
            ``max_displacement`` is set, ``lines`` (N_k, 2, 2) in pixels.
        cross_check, max_distance, ratio, min_score: as
            :func:`elsd_core.inference.matching.match_nn`.
        max_displacement: only lines whose midpoints are at most this many pixels apart
            are candidates (nearest neighbour, cross-check and ratio test among them).
    Returns:
        ``(matches0 (N0,) int64, -1 unmatched; scores0 (N0,) float32 cosine similarity)``.
    """
    d0 = np.asarray(feats0["descriptors"], np.float32)
    d1 = np.asarray(feats1["descriptors"], np.float32)
    if max_displacement is None:
        return match_nn(d0, d1, cross_check=cross_check, max_distance=max_distance, ratio=ratio, min_score=min_score)
    if len(d0) == 0 or len(d1) == 0:
        return match_similarity(np.zeros((len(d0), len(d1)), np.float32))
    gap = np.linalg.norm(midpoints(feats0["lines"])[:, None] - midpoints(feats1["lines"])[None], axis=-1)
    sim = np.where(gap <= max_displacement, d0 @ d1.T, NOT_A_CANDIDATE)
    return match_similarity(sim, cross_check, max_distance, ratio, min_score)


def track_lines(
    frames: Sequence[dict], bridge: int = 0, bridge_max_distance: float = 0.8, **link_opts
) -> tuple[list[np.ndarray], list[tuple]]:
    """Track lines through frames in order.

    Args:
        frames: per frame a dict with ``descriptors`` (N_t, D) (and ``lines`` (N_t, 2, 2)
            for ``max_displacement``).
        bridge: resume tracks that were lost for up to this many frames (0: never).
        bridge_max_distance: a bridged match also needs descriptors at most this L2
            distance apart (0.8: cosine 0.68), so a new line does not take a lost id for
            want of a better candidate.
        link_opts: options of :func:`link_frames`.
    Returns:
        ``(track_ids, links)``: per frame (N_t,) int64 ids; per consecutive pair
        ``(matches0, scores0)`` of :func:`link_frames` (bridged matches are in the ids only).
    """
    ids_all: list[np.ndarray] = []
    links: list[tuple] = []
    next_id = 0
    last_seen: dict[int, tuple[int, int]] = {}  # track id -> (frame, line) where last seen
    for t, feats in enumerate(frames):
        n = len(feats["descriptors"])
        if t == 0:
            ids, next_id = np.arange(n, dtype=np.int64), n
        else:
            m, s = link_frames(frames[t - 1], feats, **link_opts)
            links.append((m, s))
            ids = np.full(n, -1, np.int64)
            ok = m >= 0
            ids[m[ok]] = ids_all[-1][ok]
            if bridge > 0:
                opts = {**link_opts, "max_distance": min(link_opts.get("max_distance") or 2.0, bridge_max_distance)}
                _bridge(frames, feats, ids, last_seen, t, bridge, opts)
            new = ids < 0
            ids[new] = np.arange(next_id, next_id + int(new.sum()))
            next_id += int(new.sum())
        if bridge > 0:
            last_seen = {k: v for k, v in last_seen.items() if v[0] >= t - bridge}
            last_seen.update((tid, (t, i)) for i, tid in enumerate(ids.tolist()))
        ids_all.append(ids)
    return ids_all, links


def _bridge(frames, feats: dict, ids: np.ndarray, last_seen: dict, t: int, bridge: int, link_opts: dict) -> None:
    """Give the unmatched lines of frame ``t`` (``ids`` -1) the ids of tracks last seen in
    frames ``t-1-bridge .. t-2`` they match, in place."""
    lost = [(tid, f, i) for tid, (f, i) in last_seen.items() if t - 1 - bridge <= f <= t - 2]
    free = np.flatnonzero(ids < 0)
    if not lost or not len(free):
        return
    pick = {k: np.asarray(feats[k])[free] for k in ("descriptors", "lines") if k in feats}
    old = {
        k: np.stack([np.asarray(frames[f][k])[i] for _, f, i in lost]) for k in ("descriptors", "lines") if k in feats
    }
    m, _ = link_frames(old, pick, **link_opts)
    for j in np.flatnonzero(m >= 0):
        ids[free[m[j]]] = lost[j][0]


def track_stats(track_ids: Sequence[np.ndarray]) -> dict:
    """``tracks`` (distinct ids), ``mean_length`` and ``max_length`` (frames per track)."""
    if not track_ids or not sum(len(t) for t in track_ids):
        return {"tracks": 0, "mean_length": 0.0, "max_length": 0}
    _, counts = np.unique(np.concatenate(track_ids), return_counts=True)
    return {"tracks": int(len(counts)), "mean_length": float(counts.mean()), "max_length": int(counts.max())}


def write_tracks(
    path: str | Path,
    video_key: str,
    frame_keys: Sequence[str],
    track_ids: Sequence[np.ndarray],
    links: Sequence[tuple],
    **attrs,
) -> None:
    """Write (replace) one video's tracks into a tracks file.

    The video's ``track_ids`` group is written under a temporary name and moved into place
    last, so a killed run leaves the previous tracks (or none), never half of them.

    Args:
        frame_keys: the frames' keys (``clip.mp4/000123``), in order; track_ids per frame;
        links: ``(matches0, scores0)`` per consecutive pair (len(frame_keys) - 1).
        attrs: what made these tracks (JSON for dicts), e.g. ``features``, ``matching``:
            stored on the video's group, since each video of a file may be tracked with
            other settings; only ``created_by`` goes to the file's attributes (older
            file-level ``features`` / ``matching`` attributes, which could describe one
            video only, are removed).
    """
    import json

    from elsd_core.io.h5 import open_results, write_file_attrs, write_matches

    tmp = f"{video_key}.partial"
    stats = track_stats(track_ids)
    per_video = {k: v for k, v in attrs.items() if k != "created_by"}
    with open_results(path, "a") as f:
        if "created_by" in attrs:
            write_file_attrs(f, created_by=attrs["created_by"])
        for k in per_video:
            if k in f.attrs:
                del f.attrs[k]
        if tmp in f:
            del f[tmp]
        g = f.create_group(tmp)
        for k, v in per_video.items():
            g.attrs[k] = json.dumps(v, sort_keys=True) if isinstance(v, (dict, list)) else v
        for key, ids in zip(frame_keys, track_ids):
            sub = g.create_group(key[len(video_key) + 1 :])
            sub.create_dataset(TRACKS_MARKER, data=np.asarray(ids, np.int64))
        g.attrs["frames"] = len(frame_keys)
        g.attrs["tracks"] = stats["tracks"]
        for (k0, k1), (m, s) in zip(itertools.pairwise(frame_keys), links):
            write_matches(f, k0, k1, m, s)
        if video_key in f:
            del f[video_key]
        f.move(tmp, video_key)


def read_tracks(path: str | Path, video_key: str) -> dict[str, np.ndarray]:
    """``{frame key: (N,) int64 track_ids}`` of one video in a tracks file, by frame."""
    from elsd_core.io.h5 import open_results
    from elsd_core.runs.video import frame_keys

    with open_results(path, "r") as f:
        if video_key not in f:
            raise KeyError(f"no tracks of {video_key!r} in {path}")
        g = f[video_key]
        keys = frame_keys([f"{video_key}/{k}" for k in g if TRACKS_MARKER in g[k]], video_key)
        return {k: g[k[len(video_key) + 1 :]][TRACKS_MARKER][()] for k in keys}


@dataclass
class TrackSummary:
    """What :func:`track_video` did: the video's key, its ``frames`` (keys, in order), the
    tracks' statistics (:func:`track_stats`: ``tracks``, ``mean_length``, ``max_length``)
    and the run's ``seconds``."""

    video_key: str
    frames: list[str]
    tracks: int
    mean_length: float
    max_length: int
    seconds: float


def track_video(
    features: str | Path,
    output: str | Path,
    video_key: str | None = None,
    *,
    cross_check: bool = True,
    max_distance: float | None = None,
    ratio: float | None = None,
    min_score: float | None = 0.6,
    max_displacement: float | None = None,
    bridge: int = 0,
    created_by: str = "elsd_core.runs.tracking",
) -> TrackSummary:
    """Track the lines of one video's frames in a features file into a tracks file.

    Reads the frames ``<video_key>/<frame>`` of ``features`` (``elsd detect VIDEO
    --descriptors``, :func:`elsd_core.runs.video.run_video` with ``descriptors=True``),
    each with ``lines`` (N_t, 2, 2) and ``descriptors`` (N_t, D); tracks them
    (:func:`track_lines`) and writes (replaces) the video's tracks in ``output``
    (:func:`write_tracks`): ``track_ids`` (N_t,) per frame, and ``matches0`` (N_t,) /
    ``matching_scores0`` (N_t,) per pair of consecutive frames.

    Args:
        video_key: the video's key in ``features`` (its file name); None: the only one.
        cross_check, max_distance, ratio, min_score, max_displacement: as
            :func:`link_frames`.
        bridge: as :func:`track_lines`.
    Returns:
        a :class:`TrackSummary`.
    Raises:
        ResultsFileError: ``features`` is missing or unreadable, holds no frames of
            ``video_key``, or ``output`` cannot be written.
        MissingDescriptorsError: frames without descriptors.
        ParameterError: ``video_key`` is None and ``features`` holds several videos (or
            none); ``output`` is ``features``.
    """
    import time

    from elsd_core.inference.params import ParameterError
    from elsd_core.io.errors import MissingDescriptorsError, ResultsFileError
    from elsd_core.io.h5 import image_keys, open_results, read_features
    from elsd_core.runs.video import frame_keys, video_keys

    features, output = Path(features), Path(output)
    if not features.is_file():
        raise ResultsFileError(f"features file {str(features)!r} does not exist")
    if output.exists() and features.resolve() == output.resolve():
        raise ParameterError("output", "must differ from the features file")
    t0 = time.perf_counter()
    with open_results(features, "r") as f:
        keys = image_keys(f)
        videos = video_keys(keys)
        if video_key is None:
            if len(videos) != 1:
                found = ", ".join(map(repr, videos)) or "none"
                raise ParameterError(
                    "video_key", f"needed: {str(features)!r} holds the frames of {len(videos)} videos ({found})"
                )
            video_key = videos[0]
        frames = frame_keys(keys, video_key)
        if not frames:
            raise ResultsFileError(
                f"no frames of {video_key!r} in {str(features)!r} (videos: {', '.join(map(repr, videos)) or 'none'})"
            )
        feats = [read_features(f, k) for k in frames]
    if any("descriptors" not in x for x in feats):
        raise MissingDescriptorsError(f"{str(features)!r} has frames without descriptors")
    opts = {"cross_check": cross_check, "max_distance": max_distance, "ratio": ratio, "min_score": min_score}
    ids, links = track_lines(feats, max_displacement=max_displacement, bridge=bridge, **opts)
    try:
        write_tracks(
            output,
            video_key,
            frames,
            ids,
            links,
            created_by=created_by,
            features=features.name,
            matching={**opts, "max_displacement": max_displacement, "bridge": bridge},
        )
    except (ResultsFileError, OSError) as e:
        raise ResultsFileError(f"cannot write {str(output)!r}: {e}") from None
    st = track_stats(ids)
    return TrackSummary(
        video_key=video_key,
        frames=frames,
        tracks=st["tracks"],
        mean_length=st["mean_length"],
        max_length=st["max_length"],
        seconds=time.perf_counter() - t0,
    )
