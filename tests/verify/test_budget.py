"""The margin budget (cavshield.verify.budget): closed forms against the simulated worst case, inside / outside."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cavshield.cli import main
from cavshield.verify import budget
from cavshield.verify.config import config_from_mapping, load_config

#: A configuration that declares every error (the presets declare none but b_other).
ERRORS = {
    "preset": "realistic",
    "actuation_delay": 0.3,
    "own_speed_error": 0.5,
    "own_position_error": 0.5,
    "perception_position_error": 0.5,
    "perception_speed_error": 0.5,
}


@pytest.fixture(scope="module")
def with_errors():
    return config_from_mapping(ERRORS, source="test")


@pytest.mark.parametrize("name", budget.NAMES)
def test_closed_form_margin_equals_the_simulated_closed_loop(with_errors, name):
    """The closed form of the margin from the worst admitted state equals the exact closed loop with Φ (which
    decides every step on the measurements and acts after the true delay), at the bound and beyond it."""
    dec = budget.declared(with_errors)[name]
    values = dec + np.array([0.0, 1e-6, 1e-4, 1e-2])
    sim = budget.simulate_worst_case(with_errors, 40.0, {name: values})
    closed = [budget.boundary_margin(with_errors, 40.0, {name: v}, budget.ETA) for v in values]
    np.testing.assert_allclose(sim["min_margin"], closed, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sim["final_margin"], sim["min_margin"], rtol=0, atol=1e-12)  # unimodal
    assert sim["min_margin"][0] > 0 and np.all(sim["min_margin"][1:] < 0)


@pytest.mark.parametrize("name", ["leader_braking", "actuation_delay", "own_speed_error", "perception_speed_error"])
def test_tolerance_is_the_declared_bound_by_bisection_on_the_simulation(with_errors, name):
    """Zero slack: bisection on the simulated outcome alone puts the limit where the start state's η is used up,
    declared + η / cost_per_unit, i.e. at the declared bound as η -> 0."""
    tol = budget.closed_form_tolerances(with_errors, 40.0)[name]
    assert tol == budget.declared(with_errors)[name]
    cost = budget.cost_per_unit(with_errors, 40.0)[name]
    limit = budget.simulated_tolerance(with_errors, 40.0, name)
    assert cost > 0
    assert limit == pytest.approx(tol + budget.ETA / cost, abs=0.05 * budget.ETA / cost)


def test_cost_per_unit_is_the_derivative_of_the_closed_form():
    """Paper preset, ego 40 m/s behind 30 m/s: δ costs (v + a_max δ)(1 + a_max/b_ego) + ... = 60 m/s at δ = 0,
    b costs v_l^2 / (2 b^2) = 12.5 m per m/s^2, e_q costs v_l / b = 5 m per m/s, e_v costs v / b = 6.67."""
    cost = budget.cost_per_unit(load_config("paper"), 40.0)
    assert cost["actuation_delay"] == pytest.approx(40.0 * (1 + 3.0 / 6.0), rel=1e-4)
    assert cost["leader_braking"] == pytest.approx(900 / 72, rel=1e-4)
    assert cost["perception_speed_error"] == pytest.approx(30 / 6, rel=1e-4)
    assert cost["own_speed_error"] == pytest.approx(40 / 6, rel=1e-4)
    assert cost["own_position_error"] == pytest.approx(1.0) and cost["perception_position_error"] == pytest.approx(1.0)


def test_accepted_start_keeps_the_shields_own_slack():
    """From Φ's acceptance boundary of a_max the closed loop ends with a positive margin (ACCEL_MARGIN and
    numeric_margin), so there the limit lies beyond the declared bound; from the invariant's boundary it is η."""
    config = load_config("paper")
    accepted = float(budget.simulate_worst_case(config, 40.0, {}, "accepted")["min_margin"])
    invariant = float(budget.simulate_worst_case(config, 40.0, {}, "invariant")["min_margin"])
    assert invariant == pytest.approx(budget.ETA, abs=1e-12)
    assert accepted > config.shield.numeric_margin


def test_budget_flag_prints_the_table_and_passes(capsys):
    assert main(["verify", "--budget", "--config", "paper", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "margin budget" in out and "verify: PASS" in out
    for _, _, label in budget.QUANTITIES:
        assert label in out
    assert out.count("holds / cex") == len(budget.QUANTITIES)


def test_planted_shield_not_told_its_delay_breaks_the_budget(monkeypatch, with_errors):
    """Planted bug: the configuration declares δ = 0.3 s but its shield is run with δ = 0; the inside runs (the
    declared bounds) must break and the part must fail."""
    original = budget._shield_params

    def ignores_delay(config):
        params, bounds = original(config)
        return dataclasses.replace(params, actuation_delay=0.0), bounds

    monkeypatch.setattr(budget, "_shield_params", ignores_delay)
    assert float(budget.simulate_worst_case(with_errors, 40.0, {})["min_margin"]) < 0
    result = budget.run_budget(with_errors, progress=False)
    assert result.violations > 0 and not result.ok
    assert not any(row["holds_inside"] for row in result.details["rows"])


def test_unknown_start_is_refused():
    with pytest.raises(ValueError, match="start must be one of"):
        budget.simulate_worst_case(load_config("paper"), 40.0, {}, "nowhere")
