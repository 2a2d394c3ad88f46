"""The typed configuration: defaults in code, overrides checked key by key."""
from __future__ import annotations

import pytest

from stair_detector.config import (MAX_SENSOR_HEIGHT_M, Config, ConfigError, config_from_dict, describe,
                                   sensor_height_from_translation)
from stair_detector.io.config_file import dump_config, load_config


@pytest.mark.parametrize("overrides,message", [
    ({"stairs": {"bogus": 1}}, "stairs.bogus: unknown key"),
    ({"stairs": {"rise_min_m": "high"}}, "stairs.rise_min_m: 'high' is not allowed; expected a number"),
    ({"stairs": {"rise_min_m": 5.0}}, "stairs.rise_min_m: 5.0 is out of range; allowed 0.01 to 1.0"),
    ({"stairs": {"min_steps": 2.5}}, "stairs.min_steps: 2.5 is not allowed; expected an integer"),
    ({"stairs": {"min_steps": True}}, "expected an integer"),
    ({"railing": {"enabled": "yes"}}, "railing.enabled: 'yes' is not allowed; expected true or false"),
    ({"method": "magic"}, "method: 'magic' is not allowed; choose one of default, thesis"),
    ({"stairs": {"rise_min_m": 0.3}}, "stairs.rise_min_m: 0.3 is larger than stairs.rise_max_m"),
    ({"stairs": 3}, "stairs: expected a mapping"),
    ({"preprocess": {"voxel_leaf_m": float("nan")}}, "expected a finite number"),
])
def test_bad_values_name_key_value_and_what_is_allowed(overrides, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(".", r"\.")):
        config_from_dict(overrides)


def test_overrides_keep_other_defaults_and_do_not_touch_the_base():
    base = config_from_dict({"stairs": {"min_steps": 4}})
    cfg = config_from_dict({"railing": {"enabled": False}}, base=base)
    assert cfg.stairs.min_steps == 4 and cfg.railing.enabled is False
    assert base.railing.enabled is True and cfg.floor == Config().floor


def test_every_leaf_is_documented_with_units():
    for key, _, doc in describe():
        assert doc, f"{key} has no description"
        leaf = key.rsplit(".", 1)[-1]
        assert leaf in ("method", "seed", "enabled") or any(leaf.endswith(u) for u in
                                                              ("_m", "_deg", "_points", "_steps", "_nn", "_k",
                                                               "iterations", "_fraction", "_stddev", "_confidence",
                                                               "_planes")), key


def test_yaml_file_errors_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(str(tmp_path / "missing.yaml"))
    bad = tmp_path / "bad.yaml"
    bad.write_text("stairs: [unclosed\n")
    with pytest.raises(ConfigError, match="bad.yaml: not valid YAML"):
        load_config(str(bad))
    wrong = tmp_path / "wrong.yaml"
    wrong.write_text("stairs:\n  run_max_m: 9\n")
    with pytest.raises(ConfigError, match="wrong.yaml: stairs.run_max_m"):
        load_config(str(wrong))


def test_dump_then_load_is_identity(tmp_path):
    cfg = config_from_dict({"stairs": {"min_steps": 3}, "method": "thesis"})
    path = tmp_path / "c.yaml"
    path.write_text(dump_config(cfg))
    assert load_config(str(path)) == cfg


def test_sensor_height_from_a_tf_translation_is_a_mount_or_none():
    assert sensor_height_from_translation(0.84) == 0.84
    assert sensor_height_from_translation(MAX_SENSOR_HEIGHT_M) == MAX_SENSOR_HEIGHT_M
    # 0 is the key's "unknown"; from tf it would be a sensor lying on the floor
    for no_mount in (0.0, -0.3, MAX_SENSOR_HEIGHT_M + 1.0, float("nan"), float("inf")):
        assert sensor_height_from_translation(no_mount) is None
    with pytest.raises(ConfigError, match="sensor_height_m"):
        config_from_dict({"floor": {"sensor_height_m": MAX_SENSOR_HEIGHT_M + 1.0}})
