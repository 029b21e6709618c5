"""OpenMP settings for a shared machine, applied by the CLI and by :class:`Detector` alike.

torch's OpenMP threads (libgomp) spin-wait for about 300k iterations at every barrier.
Beside another busy process they then wait for each other's time slices: on a 2-core
machine with one core busy, ``Detector().detect`` took a median of 154.6 ms per photo
instead of 126.2 ms with passive waiting (the default model; benchmarks/results/whole-command.json;
docs/api.md, "Threads"). libgomp reads its settings from the
environment once, when torch loads it, so they must be in the environment *during*
``import torch``:

- the ``elsd`` command writes :func:`thread_defaults` into its own environment before
  anything imports torch (:func:`set_thread_defaults`; its child processes inherit them);
- the Python API imports torch through :func:`import_torch` (``elsd_core.inference.detector``
  does, so the first use of ``Detector`` does), which sets them for the import only and
  then restores ``os.environ`` exactly: the user's environment, and that of the processes
  they start, is left as it was.

Nothing is applied when the user set any of :data:`OMP_VARIABLES` (their choice wins), or
when torch was imported before elsd (libgomp has read its settings then; import
``elsd_core`` first, or set ``OMP_WAIT_POLICY`` yourself). :func:`thread_policy` says what
is in effect. This module imports nothing heavy.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator, Mapping

OMP_VARIABLES = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "OMP_NUM_THREADS")
"""The user's OpenMP settings: when any of them is set, elsd sets none."""

DEFAULTS = {"OMP_WAIT_POLICY": "PASSIVE"}
"""What elsd sets when the user set none of :data:`OMP_VARIABLES`."""

_set_by_elsd: dict[str, str] = {}  # what set_thread_defaults wrote into os.environ
_applied: dict | None = None  # how torch was imported: see thread_policy()


def thread_defaults(environ: Mapping[str, str] | None = None) -> dict[str, str]:
    """The OpenMP settings to apply in ``environ`` (default ``os.environ``): :data:`DEFAULTS`,
    or ``{}`` when any of :data:`OMP_VARIABLES` is set there."""
    environ = os.environ if environ is None else environ
    if any(k in environ for k in OMP_VARIABLES):
        return {}
    return dict(DEFAULTS)


def set_thread_defaults() -> dict[str, str]:
    """Write :func:`thread_defaults` into ``os.environ`` (what the ``elsd`` command does, before
    torch is imported); returns what was set."""
    values = thread_defaults()
    os.environ.update(values)
    _set_by_elsd.update(values)
    return values


@contextlib.contextmanager
def thread_defaults_set() -> Iterator[dict[str, str]]:
    """:func:`thread_defaults` in ``os.environ`` inside the block; ``os.environ`` as it was
    after it (the variables set are removed again)."""
    values = thread_defaults()
    os.environ.update(values)
    try:
        yield values
    finally:
        for k in values:
            os.environ.pop(k, None)


def _user_settings() -> dict[str, str]:
    return {k: os.environ[k] for k in OMP_VARIABLES if k in os.environ and _set_by_elsd.get(k) != os.environ[k]}


def import_torch():
    """``torch``, imported with :func:`thread_defaults` in the environment for the import
    only (the OpenMP runtime reads them as it loads), ``os.environ`` restored afterwards.
    A torch imported before is returned as it is."""
    global _applied
    if "torch" in sys.modules:
        if _applied is None:  # imported before elsd: what the environment said then is unknown
            _applied = {"wait_policy": os.environ.get("OMP_WAIT_POLICY"), "before_elsd": True, "user": _user_settings()}
        return sys.modules["torch"]
    user = _user_settings()
    with thread_defaults_set() as values:
        import torch
    policy = values.get("OMP_WAIT_POLICY", os.environ.get("OMP_WAIT_POLICY"))
    _applied = {"wait_policy": policy, "before_elsd": False, "user": user}
    return torch


def default_threads() -> int:
    """The CPU threads a backend that is not torch (onnxruntime) uses by default, the count
    torch would use, without importing it: ``torch.get_num_threads()`` when torch is loaded,
    else ``OMP_NUM_THREADS`` or ``MKL_NUM_THREADS`` when set to a positive number (torch
    reads them too), else the physical cores this process may run on (torch's default)."""
    torch = sys.modules.get("torch")
    if torch is not None:
        return max(1, torch.get_num_threads())
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        value = os.environ.get(name, "").strip()
        if value.isdigit() and int(value) > 0:
            return int(value)
    return physical_cores()


def spin_waiting(environ: Mapping[str, str] | None = None) -> bool:
    """Whether threads of a backend that is not torch (onnxruntime's) may spin-wait between
    tasks: only when ``OMP_WAIT_POLICY=ACTIVE`` is set in ``environ`` (default
    ``os.environ``); otherwise they wait passively, as elsd's setting for torch's OpenMP
    threads has them (on the 2-core development CPU beside a training run, the default
    model's network in onnxruntime took 59 ms per photo spinning against 33 ms not)."""
    environ = os.environ if environ is None else environ
    return environ.get("OMP_WAIT_POLICY", "").strip().upper() == "ACTIVE"


def physical_cores() -> int:
    """Physical cores among the CPUs this process may run on (hyper-threads of one core
    counted once; from Linux's ``/sys`` CPU topology, else the logical CPU count)."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)
    cores = set()
    for cpu in cpus:
        topology = f"/sys/devices/system/cpu/cpu{cpu}/topology"
        try:
            with open(f"{topology}/physical_package_id") as package, open(f"{topology}/core_id") as core:
                cores.add((package.read().strip(), core.read().strip()))
        except OSError:
            cores.add(("cpu", str(cpu)))
    return max(1, len(cores))


def thread_policy() -> dict:
    """What is in effect for torch's OpenMP threads: ``{"wait_policy", "source", "threads"}``,
    e.g. ``{"wait_policy": "PASSIVE", "source": "elsd", "threads": 2}``.

    ``source``: ``"elsd"`` (:data:`DEFAULTS`, set for torch's import by :func:`import_torch`
    or by the ``elsd`` command), ``"user"`` (the user set some of :data:`OMP_VARIABLES`;
    ``settings`` lists them), ``"before elsd"`` (torch was imported before elsd: what
    libgomp read then is not known here; ``wait_policy`` is the environment's now) or
    ``"not loaded"`` (torch not imported yet); ``threads``: ``torch.get_num_threads()``.
    """
    torch = sys.modules.get("torch")
    if torch is None:
        return {"wait_policy": None, "source": "not loaded", "threads": None}
    info = _applied or {"wait_policy": os.environ.get("OMP_WAIT_POLICY"), "before_elsd": True, "user": _user_settings()}
    out = {"wait_policy": info["wait_policy"], "threads": torch.get_num_threads()}
    if info["before_elsd"]:
        out["source"] = "before elsd"
    elif info["user"]:
        out.update(source="user", settings=dict(info["user"]))
    else:
        out["source"] = "elsd"
    return out


def __getattr__(name: str):
    """``from elsd_core.threads import torch``: torch through :func:`import_torch`."""
    if name == "torch":
        return import_torch()
    raise AttributeError(f"module 'elsd_core.threads' has no attribute {name!r}")
