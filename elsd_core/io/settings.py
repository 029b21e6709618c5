"""The ``settings`` file attribute of a results file: what made its groups, compared
before a file is added to (:mod:`elsd_core.runs.pipeline`) or merged with another
(:mod:`elsd_core.io.merge`)."""

from __future__ import annotations

MAX_DIFFS_SHOWN = 5
"""How many differing settings an error message names (then "and N more")."""

_UNSET = object()


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _flat_settings(settings: dict) -> dict:
    """One entry per leaf setting; config entries named by their dotted path in the config."""
    config = settings.get("config")
    flat = {k: v for k, v in settings.items() if k != "config"}
    flat.update(_flatten(config) if isinstance(config, dict) else {"config": config})
    return flat


def _show(value) -> str:
    if value is _UNSET:
        return "unset"
    return repr(value) if isinstance(value, str) else str(value)


def _config_defaults() -> dict:
    """The default of every model config field, by its dotted path (``decode.flip``)."""
    import dataclasses

    from elsd_core.model.config import ModelConfig

    return _flatten(dataclasses.asdict(ModelConfig()))


def settings_diff(old: dict, new: dict) -> list[str]:
    """The settings that differ, one ``"name old -> new"`` each, e.g.
    ``"decode.threshold 0.15 -> 0.3"`` (config entries by their dotted path). A config
    field that one side does not record (a file written before the field existed) is the
    same when the other side holds the field's default, which is how the older version
    behaved."""
    fo, fn = _flat_settings(old), _flat_settings(new)
    defaults = _config_defaults() if isinstance(old.get("config"), dict) and isinstance(new.get("config"), dict) else {}
    for a, b in ((fo, fn), (fn, fo)):
        for k in set(b) - set(a):
            if k in defaults and b[k] == defaults[k]:
                a[k] = b[k]
    return [
        f"{k} {_show(fo.get(k, _UNSET))} -> {_show(fn.get(k, _UNSET))}"
        for k in sorted(set(fo) | set(fn))
        if fo.get(k, _UNSET) != fn.get(k, _UNSET)
    ]
