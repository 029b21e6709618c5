import dataclasses

from elsd_core.io.settings import settings_diff
from elsd_core.model.config import ModelConfig


def _settings(**decode) -> dict:
    config = dataclasses.asdict(ModelConfig())
    config["decode"].update(decode)
    return {"model": "default", "config": config}


def test_a_changed_setting_is_named():
    assert settings_diff(_settings(threshold=0.1), _settings(threshold=0.3)) == ["decode.threshold 0.1 -> 0.3"]
    assert settings_diff(_settings(), _settings()) == []


def test_a_field_the_older_file_lacks_matches_its_default():
    """A file written before ``decode.flip`` existed was decoded without the flip: adding
    to it without the flip is the same setting, with the flip it is not."""
    old = _settings()
    del old["config"]["decode"]["flip"]
    assert settings_diff(old, _settings()) == []
    assert settings_diff(_settings(), old) == []
    assert settings_diff(old, _settings(flip=True)) == ["decode.flip unset -> True"]


def test_an_unknown_setting_outside_the_config_still_differs():
    old, new = _settings(), _settings()
    new["engine"] = "ray"
    assert settings_diff(old, new) == ["engine unset -> 'ray'"]
