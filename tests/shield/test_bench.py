"""Smoke tests of :mod:`cavshield.shield.bench`'s lane-change planner part (no timing asserted)."""

from __future__ import annotations

import numpy as np

from cavshield.shield.actions import Behaviour
from cavshield.shield.bench import _RULE_1_REASONS, _case_input, plan_figures, plan_report, refused_cases
from cavshield.shield.mapping import map_actions
from cavshield.shield.params import ShieldParams

P = ShieldParams()


def test_refused_cases_are_what_phi_plans():
    """Every drawn case is a CL that Φ refuses for rule 1 (the proposals it sends to the planner)."""
    cases = refused_cases(P, np.random.default_rng(3), 6)
    assert len(cases) == 6
    for case in cases:
        reason = int(map_actions(_case_input(case), P, check=False, backend="numpy").reason[Behaviour.CL])
        assert reason in _RULE_1_REASONS


def test_plan_figures_are_finite_and_reported():
    """The planner part returns finite positive times, a ratio against the fixed rule, and prints them."""
    r = plan_figures(P, seed=0, samples=10, n_cases=4)
    for key in (
        "plan_median_ms",
        "plan_p99_ms",
        "plan_cpu_p99_ms",
        "fixed_rule_median_ms",
        "plan_vs_fixed_rule_median",
    ):
        assert np.isfinite(r[key]) and r[key] > 0, key
    assert 0.0 <= r["plan_accept_rate"] <= 1.0
    text = "\n".join(plan_report(r))
    assert "planner / fixed rule" in text and "with the planner" in text
