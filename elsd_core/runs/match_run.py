"""Match the pairs of a list over the descriptors of a features file into a matches file
(what ``elsd match --pairs`` does, usable from Python).

    >>> from elsd_core.runs.match_run import run_matching
    >>> summary = run_matching("pairs.txt", "feats.h5", "matches.h5")

As :func:`elsd_core.runs.pipeline.run_detection` for images: a matches file is added
to (pairs already in it are skipped; ``overwrite`` starts a new one), it records the
settings that made it and refuses others, matches are written in batches, a pair that
cannot be matched is reported through ``on_error`` and skipped, and an interrupted run
(KeyboardInterrupt) keeps the pairs finished so far.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from elsd_core.inference.matching import DEFAULT_MATCHING, match_nn
from elsd_core.inference.params import ParameterError
from elsd_core.io.errors import MissingDescriptorsError
from elsd_core.io.h5 import (
    ResultsFile,
    ResultsFileError,
    image_keys,
    open_results,
    pair_key,
    read_features,
    read_file_attrs,
)
from elsd_core.io.pairs import PairsFileError, parse_pairs, refuse_groups_of_other_pairs, refuse_shared_groups

# Pairs written at once, and the longest wait between two writes (seconds).
WRITE_BATCH, WRITE_EVERY_S = 512, 2.0
# Images whose features are kept in memory (a pair list visits each image several times).
FEATURE_CACHE = 256


@dataclass
class MatchSummary:
    """What a matching run did.

    ``total`` counts the pairs listed (each once), ``matched`` those matched and written
    by this run, ``skipped`` those already in the file; ``failed`` holds ``((name0,
    name1), one-line reason)`` of the pairs not written (an image not in the features
    file, or without descriptors). ``matches`` is the number of matches written.
    ``dropped``: groups of the old file that ``overwrite`` dropped and this run does not
    write again.
    """

    total: int = 0
    matched: int = 0
    skipped: int = 0
    failed: list[tuple[tuple[str, str], str]] = field(default_factory=list)
    matches: int = 0
    seconds: float = 0.0
    dropped: int = 0

    @property
    def matches_per_pair(self) -> float:
        return self.matches / self.matched if self.matched else 0.0


def normalized(settings: dict) -> dict:
    """``settings`` as stored and read back (JSON: sorted keys, tuples as lists)."""
    return json.loads(json.dumps(settings, sort_keys=True, default=str))


def open_matches(output: str | Path, settings: dict, overwrite: bool = False, **attrs) -> ResultsFile:
    """The matches file to add to, checked to hold only results of ``settings``; with
    ``overwrite`` a new file instead (what was in it is dropped). Its attributes are then
    set to ``settings`` (and ``attrs``), which describe every group in it.

    Raises:
        ResultsFileError: ``output`` cannot be written, or holds pairs or images made with
            other settings (one line naming the settings that differ).
    """
    from elsd_core.runs.pipeline import mismatch_message

    results = ResultsFile(output, new=overwrite)
    old = results.attrs.get("settings")
    if (results.pairs or results.images) and old != settings:
        n = f"{len(results.pairs)} pairs" + (f" and {len(results.images)} images" if results.images else "")
        raise ResultsFileError(mismatch_message(Path(output), n, old, settings, unknown=""))
    results.set_attrs(settings=settings, **attrs)
    return results


def new_images(results: ResultsFile, records: list[dict], output: str | Path) -> list[dict]:
    """The records (``{"key", "lines" (N, 2, 2), ...}``) of images not yet in the matches
    file ``results``. An image already in it (matched before with another image) is kept
    as stored, so that the pairs that index its lines stay valid.

    Raises:
        ResultsFileError: an image in the file has other lines than its record (beyond
            float rounding: another image of the same name).
    """
    from elsd_core.io.merge import same_values

    held = [r for r in records if r["key"] in results.images]
    if not held:
        return records
    stored = results.read_images(r["key"] for r in held)
    for r in held:
        if not same_values(stored[r["key"]]["lines"], r["lines"]):
            raise ResultsFileError(
                f"{str(output)!r} already holds other lines for {r['key']!r} (another image of that "
                "name?); use another output file, or overwrite=True to start a new file (drops them)"
            )
    return [r for r in records if r["key"] not in results.images]


def pairs_settings(feats, features: str | Path, options: dict) -> dict:
    """The settings a matches file made from the open features file ``feats`` (at
    ``features``) with the matching ``options`` records: the options, the features file's
    name, and the model and config that made the features."""
    fattrs = read_file_attrs(feats)
    fsettings = fattrs.get("settings") if isinstance(fattrs.get("settings"), dict) else {}
    return normalized(
        {
            **options,
            "features": Path(features).name,
            "model": fsettings.get("model", fattrs.get("model")),
            "config": fsettings.get("config", fattrs.get("config")),
        }
    )


def _relative_to_output(features: Path, output: Path) -> str:
    try:
        return os.path.relpath(features.resolve(), output.resolve().parent)
    except ValueError:  # another drive (Windows)
        return str(features.resolve())


def _check_inputs(pairs, features: Path, output: Path) -> None:
    if isinstance(pairs, (str, Path)) and not Path(pairs).is_file():
        raise PairsFileError(f"pairs file {str(pairs)!r} does not exist")
    if not features.is_file():
        raise ResultsFileError(f"features file {str(features)!r} does not exist")
    if features.resolve() == output.resolve():
        raise ParameterError("output", "must differ from the features file")


def run_matching(
    pairs: str | Path | Sequence[tuple[str, str]],
    features: str | Path,
    output: str | Path,
    *,
    cross_check: bool = DEFAULT_MATCHING["cross_check"],
    max_distance: float | None = DEFAULT_MATCHING["max_distance"],
    ratio: float | None = DEFAULT_MATCHING["ratio"],
    min_score: float | None = DEFAULT_MATCHING["min_score"],
    overwrite: bool = False,
    created_by: str = "elsd_core.runs.match_run",
    on_start: Callable[[int], None] | None = None,
    on_pair: Callable[[str, str, int], None] | None = None,
    on_error: Callable[[tuple[str, str], str], None] | None = None,
) -> MatchSummary:
    """Match the descriptors of each listed pair of images of ``features`` into ``output``.

    Each pair (``name0``, ``name1``) is written as ``matches0`` (N0,) int32 (index into
    ``name1``'s N1 lines, -1 unmatched) and ``matching_scores0`` (N0,) float32 (cosine
    similarity) in the group ``"name0/name1"`` (``'/'`` in names replaced by ``'-'``),
    as hloc's matches files.

    Args:
        pairs: a pairs file (``name0 name1`` per line, :func:`elsd_core.io.pairs.parse_pairs`)
            or a sequence of ``(name0, name1)``; a pair listed twice is matched once.
        features: a results file with descriptors, (N, D) per image (``elsd describe``,
            ``elsd detect --descriptors``, or :func:`elsd_core.runs.pipeline.run_detection`
            with ``descriptors=True``).
        output: the matches ``.h5``: created, or added to (pairs already in it are
            skipped; it must hold results of the same settings only).
        cross_check, max_distance, ratio, min_score: as
            :func:`elsd_core.inference.matching.match_nn` (defaults: ``DEFAULT_MATCHING``).
        overwrite: start a new file instead (everything in ``output`` is dropped, once
            every check has passed) and match every pair.
        created_by: recorded in the file's attributes.
        on_start(n), on_pair(name0, name1, n_matches), on_error((name0, name1), reason):
            progress hooks; ``n`` counts the pairs to match, ``n_matches`` is -1 for a
            pair that failed (also reported through ``on_error``).
    Returns:
        a :class:`MatchSummary`.
    Raises:
        PairsFileError: the pairs file is missing, unreadable or not pairs, lists no
            pairs, or two pairs would share a group of ``output``, or a pair's group in
            ``output`` holds another pair.
        MissingDescriptorsError: ``features`` holds no descriptors.
        ResultsFileError: ``features`` is missing or unreadable, ``output`` cannot be
            written, or it holds results of other settings and ``overwrite`` is False.
        ParameterError: ``output`` is ``features``.
        KeyboardInterrupt: passed on, once the pairs finished so far are written.
    Nothing is created or changed when one of these (but the last) is raised.
    """
    features, output = Path(features), Path(output)
    options = {"cross_check": cross_check, "max_distance": max_distance, "ratio": ratio, "min_score": min_score}
    _check_inputs(pairs, features, output)
    summary = MatchSummary()
    with open_results(features, "r") as feats:
        known = set(image_keys(feats))
        if known and not any("descriptors" in feats[k] for k in list(known)[:1]):
            raise MissingDescriptorsError(f"{str(features)!r} has no descriptors")
        if isinstance(pairs, (str, Path)):
            where = Path(pairs)
            listed = parse_pairs(where, known)
            if not listed:
                raise PairsFileError(f"no pairs in {str(where)!r}")
        else:
            where = "the pairs"
            listed = list(dict.fromkeys((str(a), str(b)) for a, b in pairs))
            if not listed:
                raise PairsFileError("no pairs given")
        refuse_shared_groups(listed, where, output)
        results = open_matches(
            output,
            pairs_settings(feats, features, options),
            overwrite,
            created_by=created_by,
            features=features.name,
            features_path=_relative_to_output(features, output),
            matching=options,
        )
        refuse_groups_of_other_pairs(listed, results, output)
        todo = [p for p in listed if overwrite or pair_key(*p) not in results.pairs]
        summary.total, summary.skipped = len(listed), len(listed) - len(todo)
        summary.dropped = len(results.dropped_images) + len(results.dropped_pairs - {pair_key(*p) for p in listed})
        t0 = time.perf_counter()
        try:
            _match_all(todo, feats, known, features, results, options, summary, on_start, on_pair, on_error)
        finally:
            summary.seconds = time.perf_counter() - t0
    return summary


def _match_all(
    todo,
    feats,
    known,
    features: Path,
    results: ResultsFile,
    options: dict,
    summary: MatchSummary,
    on_start,
    on_pair,
    on_error,
) -> None:
    cache: dict[str, dict] = {}

    def get(name):
        if name not in cache:
            if len(cache) > FEATURE_CACHE:
                cache.pop(next(iter(cache)))
            cache[name] = read_features(feats, name)
        return cache[name]

    def fail(pair, reason):
        summary.failed.append((pair, reason))
        if on_error:
            on_error(pair, reason)
        if on_pair:
            on_pair(*pair, -1)

    if on_start:
        on_start(len(todo))
    pending: list[tuple] = []
    last = time.perf_counter()
    try:
        for n0, n1 in todo:
            missing = [n for n in (n0, n1) if n not in known]
            if missing:
                fail((n0, n1), f"{missing[0]!r} is not in {features.name!r}")
                continue
            f0, f1 = get(n0), get(n1)
            if "descriptors" not in f0 or "descriptors" not in f1:
                fail((n0, n1), "no descriptors stored")
                continue
            m, s = match_nn(f0["descriptors"], f1["descriptors"], **options)
            n = int((m >= 0).sum())
            summary.matches += n
            summary.matched += 1
            pending.append((n0, n1, m, s))
            if on_pair:
                on_pair(n0, n1, n)
            if len(pending) >= WRITE_BATCH or time.perf_counter() - last > WRITE_EVERY_S:
                results.write_pairs(pending)
                pending, last = [], time.perf_counter()
    except KeyboardInterrupt:
        results.write_pairs(pending)
        raise
    results.write_pairs(pending)
