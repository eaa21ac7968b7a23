"""`cavshield verify --sensitivity` / `--delay-campaign` (cavshield.verify.sensitivity) at small sizes."""

from __future__ import annotations

import dataclasses
import json

import pytest

from cavshield.cli import main
from cavshield.verify import sensitivity
from cavshield.verify.config import load_config

QUIET = ["--no-progress", "--workers", "1"]


def test_sensitivity_flag_prints_the_table_and_the_uncompensated_column_fails(tmp_path, capsys):
    """One episode per cell: the compensated column is 0 in every must-be-0 count, the uncompensated one is not
    (the check can fail), and the JSON holds every count."""
    report = tmp_path / "r.json"
    assert main(["verify", "--sensitivity", "1", *QUIET, "--json", str(report)]) == 0
    out = capsys.readouterr().out
    assert "not compensated" in out and "verify: PASS" in out
    (part,) = json.loads(report.read_text())["parts"]
    rows = part["details"]["rows"]
    assert len(rows) == len(sensitivity.CELLS) and part["details"]["vehicle_steps_per_cell"] == 3600
    assert all(row["on"][k] == 0 for row in rows for k in sensitivity.PASS_COUNTS)
    assert part["details"]["uncompensated_failures"] > 0
    assert set(rows[0]["on"]) == set(sensitivity.COUNTS)


def test_delay_campaign_flag_lists_every_count(capsys):
    assert main(["verify", "--delay-campaign", "3600", *QUIET]) == 0
    out = capsys.readouterr().out
    assert "delay campaign: 3,600 vehicle-steps" in out
    for key in sensitivity.COUNTS:
        assert key in out
    assert out.count("(must be 0)") == len(sensitivity.PASS_COUNTS)


def _uncompensated(config, delay, e_v, e_s, compensated):
    """A planted bug: the shield is never told the delay or its own error."""
    return _ORIGINAL_PARAMS(config, delay, e_v, e_s, False)


_ORIGINAL_PARAMS = sensitivity._params


def test_planted_uncompensated_shield_fails_the_delay_campaign(monkeypatch, capsys):
    """With the compensation planted away, the same campaign finds unsafe actions and exits 1."""
    monkeypatch.setattr(sensitivity, "_params", _uncompensated)
    result = sensitivity.run_delay_campaign(load_config(None), 3600, progress=False)
    assert result.violations > 0 and result.details["counts"]["unsafe_actions"] > 0 and not result.ok
    assert main(["verify", "--delay-campaign", "3600", *QUIET]) == 1
    assert "verify: FAIL" in capsys.readouterr().out


def test_sensitivity_without_a_failing_uncompensated_cell_is_an_error():
    """A table whose uncompensated column shows nothing (here: no model error at all) did not show that the
    check can fail: the part reports an error and does not pass."""
    result = sensitivity.run_sensitivity(load_config(None), 1, progress=False, cells=((0.0, 0.0, 0.0),))
    assert result.violations == 0 and result.error and not result.ok


@pytest.mark.parametrize(
    "flags, name",
    [
        (["--sensitivity", "0"], "--sensitivity"),
        (["--sensitivity", "-1"], "--sensitivity"),
        (["--delay-campaign", "0"], "--delay-campaign"),
        (["--delay-campaign", "-1"], "--delay-campaign"),
    ],
)
def test_bad_sizes_exit_2_naming_the_flag(flags, name, capsys):
    """Sizes < 1 (-1 included: it is not a hidden "default") are bad input, exit 2, the flag named."""
    assert main(["verify", *flags, *QUIET]) == 2
    assert f"{name} must be >= 1" in capsys.readouterr().err


@pytest.mark.parametrize("flags", [["--sensitivity", "x"], ["--delay-campaign", "1e6"]])
def test_non_integer_sizes_are_refused(flags, capsys):
    with pytest.raises(SystemExit) as stop:
        main(["verify", *flags, *QUIET])
    assert stop.value.code == 2 and flags[0] in capsys.readouterr().err


def test_run_functions_refuse_bad_sizes():
    config = load_config(None)
    with pytest.raises(ValueError, match="--sensitivity"):
        sensitivity.run_sensitivity(config, 0, progress=False)
    with pytest.raises(ValueError, match="--delay-campaign"):
        sensitivity.run_delay_campaign(config, 0, progress=False)
    assert dataclasses.is_dataclass(sensitivity.SensitivitySpec())
