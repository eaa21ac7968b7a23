"""Configuration files of `cavshield verify`: keys, values, side conditions, formats."""

from __future__ import annotations

import json

import pytest

from cavshield.shield.params import ShieldParams
from cavshield.verify.config import (
    GridSpec,
    UncertaintyBounds,
    VerifyConfig,
    config_from_mapping,
    load_config,
    side_condition_violations,
)


def test_unknown_key_is_named(tmp_path):
    """An unknown top-level key raises ValueError naming the key and the file."""
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"min_headway": 20.0, "brake_egoo": 5.0}))
    with pytest.raises(ValueError, match=r"unknown key 'brake_egoo'.*"):
        load_config(path)


def test_unknown_grid_key_is_named():
    """An unknown key inside the grid table is named with its table."""
    with pytest.raises(ValueError, match=r"grid\.n_speeed"):
        config_from_mapping({"grid": {"n_speeed": 3}})


@pytest.mark.parametrize(
    "key, value, pattern",
    [
        ("min_headway", "18.5", "min_headway"),  # a string, not a number
        ("brake_ego", -1.0, "brake_ego"),  # must be > 0
        ("control_period", float("nan"), "control_period"),
        ("perception_position_error", -0.1, "perception_position_error"),
        ("allow_unsound", 1, "allow_unsound"),  # must be a boolean
    ],
)
def test_bad_value_names_the_key(key, value, pattern):
    """A bad value raises ValueError whose message names the offending key."""
    with pytest.raises(ValueError, match=pattern):
        config_from_mapping({key: value})


def test_bad_grid_value_names_the_key():
    """A grid resolution below 2 is refused, naming grid.n_speed."""
    with pytest.raises(ValueError, match=r"grid\.n_speed"):
        config_from_mapping({"grid": {"n_speed": 1}})


def test_side_condition_violation_is_named():
    """b_ego > b_other without allow_unsound is refused with both keys named."""
    with pytest.raises(ValueError, match=r"brake_ego \(8\.0\) > brake_other \(6\.0\)"):
        config_from_mapping({"brake_ego": 8.0})


def test_planted_bug_configuration_reports_its_side_conditions():
    """With allow_unsound the configuration loads, and its violated side conditions are listed."""
    config = config_from_mapping({"brake_ego": 8.0, "response_time": 0.0, "allow_unsound": True})
    violations = side_condition_violations(config)
    assert any("brake_ego" in v for v in violations)
    assert any("response_time" in v for v in violations)
    assert side_condition_violations(VerifyConfig()) == []


def test_toml_and_json_give_the_same_configuration(tmp_path):
    """The same keys in TOML and JSON load to equal configurations."""
    toml_path = tmp_path / "c.toml"
    toml_path.write_text(
        "min_headway = 20.0\nperception_speed_error = 0.5\n[grid]\nn_speed = 11\nswitch_fractions = [0.5]\n"
    )
    json_path = tmp_path / "c.json"
    json_path.write_text(
        json.dumps(
            {"min_headway": 20.0, "perception_speed_error": 0.5, "grid": {"n_speed": 11, "switch_fractions": [0.5]}}
        )
    )
    a, b = load_config(toml_path), load_config(json_path)
    assert a == b
    assert a.shield.min_headway == 20.0 and a.bounds.speed_error == 0.5
    assert a.grid.n_speed == 11 and a.grid.switch_fractions == (0.5,)


def test_to_dict_round_trips():
    """config_from_mapping(config.to_dict()) rebuilds the configuration (used by --replay)."""
    config = VerifyConfig(
        shield=ShieldParams(response_time=0.0, allow_unsound=True),
        bounds=UncertaintyBounds(0.5, 0.2, 0.1),
        grid=GridSpec(n_speed=5, n_gap=7),
    )
    assert config_from_mapping(json.loads(json.dumps(config.to_dict()))) == config


def test_missing_file_and_bad_syntax(tmp_path):
    """A missing file or invalid syntax raises ValueError naming the file."""
    with pytest.raises(ValueError, match="no such file"):
        load_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("min_headway = = 3\n")
    with pytest.raises(ValueError, match="bad.toml"):
        load_config(bad)


def test_bound_keys_fill_the_shield_uncertainty_bounds():
    """Each file key of the uncertainty bounds fills its UncertaintyBounds field, and to_dict writes the file keys."""
    from cavshield.shield.uncertainty import UncertaintyBounds as ShieldBounds

    config = config_from_mapping({"perception_position_error": 0.5, "perception_speed_error": 0.2, "v2v_max_age": 0.1})
    assert isinstance(config.bounds, ShieldBounds)
    assert config.bounds == ShieldBounds(position_error=0.5, speed_error=0.2, message_age=0.1)
    written = config.to_dict()
    assert (written["perception_position_error"], written["perception_speed_error"], written["v2v_max_age"]) == (
        0.5,
        0.2,
        0.1,
    )
    assert not {"position_error", "speed_error", "message_age"} & set(written)


def test_presets_load_by_name_and_from_a_file(tmp_path):
    """--config paper / realistic load the shipped presets; a file with preset = "realistic" plus an override
    gives that preset with the override; the realistic preset differs from paper in brake_other only."""
    from cavshield.shield.config import load_shield_config

    paper, realistic = load_config("paper"), load_config("realistic")
    assert paper.shield == ShieldParams() and paper.bounds == UncertaintyBounds()
    assert realistic.shield.brake_other == 9.0 and realistic.shield.brake_ego == 6.0
    assert realistic.shield_config.differences(paper.shield_config) == ["brake_other: 9.0 != 6.0"]
    path = tmp_path / "c.toml"
    path.write_text('preset = "realistic"\nmin_headway = 20.0\n[grid]\nn_speed = 11\n')
    loaded = load_config(path)
    assert loaded.shield.brake_other == 9.0 and loaded.shield.min_headway == 20.0 and loaded.grid.n_speed == 11
    # every other command reads the same file (its grid table ignored) to the same shield configuration
    assert load_shield_config(path) == loaded.shield_config
    assert load_shield_config("realistic") == realistic.shield_config


@pytest.mark.parametrize(
    "data, pattern",
    [
        ({"preset": "fast"}, "preset"),
        ({"preset": 1}, "preset"),
        ({"use_declared_brake": 1}, "use_declared_brake"),
        ({"declared_brake_max_age": -0.1}, "declared_brake_max_age"),
    ],
)
def test_bad_preset_or_declared_brake_keys_are_named(data, pattern):
    """An unknown preset or a non-boolean use_declared_brake raises ValueError naming the key."""
    with pytest.raises(ValueError, match=pattern):
        config_from_mapping(data)


def test_to_dict_round_trips_through_the_file_format(tmp_path):
    """VerifyConfig.to_dict() written as JSON loads back to the same configuration (bools included)."""
    config = config_from_mapping({"preset": "realistic", "use_declared_brake": False})
    path = tmp_path / "c.json"
    path.write_text(json.dumps(config.to_dict()))
    assert load_config(path) == config
