"""Unit tests of the proof helper: proved / counterexample / vacuous / unknown, both solvers."""

from __future__ import annotations

import pytest

from cavshield.proofs.lemmas import longitudinal as L
from cavshield.proofs.model import ParamEnv
from cavshield.proofs.prove import (
    COUNTEREXAMPLE,
    PROVED,
    UNKNOWN,
    VACUOUS,
    ProofFailed,
    check,
    cvc5_batch,
    linear_abstraction,
    prove,
    smtlib_job,
    split_facts,
)
from cavshield.proofs.z3_ops import SmtOps


def test_true_claim_is_proved():
    """x > 1 implies x^2 > 1 (nonlinear): proved, non-vacuously."""
    ops = SmtOps("z3")
    x = ops.real("x")
    assert prove([x > 1], x * x > 1, ops).status == PROVED


def test_false_claim_gives_counterexample_with_model():
    """x > 0 does not imply x > 1: a counterexample model with 0 < x <= 1 is returned, and prove() raises."""
    ops = SmtOps("z3")
    x = ops.real("x")
    verdict = check([x > 0], x > 1, ops)
    assert verdict.status == COUNTEREXAMPLE
    from fractions import Fraction

    value = Fraction(verdict.model["x"])
    assert 0 < value <= 1
    with pytest.raises(ProofFailed, match="counterexample"):
        prove([x > 0], x > 1, ops)


def test_vacuous_premises_are_not_a_proof():
    """Contradictory premises (x > 1 and x < 0) make every claim 'true': reported as vacuous, not proved."""
    ops = SmtOps("z3")
    x = ops.real("x")
    verdict = check([x > 1, x < 0], x == 42, ops)
    assert verdict.status == VACUOUS and not verdict.proved
    with pytest.raises(ProofFailed):
        prove([x > 1, x < 0], x == 42, ops)


def test_timeout_is_unknown_not_proved():
    """A hard query (L3 as one nonlinear query) under a 0.2 s limit is 'unknown', never 'proved'."""
    ops = SmtOps("z3")
    premises, claim = L.l3_invariant_within_period(ops, ParamEnv(ops))
    verdict = check(premises, claim, ops, timeout_s=0.2)
    assert verdict.status == UNKNOWN and not verdict.proved
    assert "timeout" in verdict.reason or "canceled" in verdict.reason or verdict.reason


def test_linear_abstraction_sat_is_unknown():
    """x, y >= 1 implies x*y >= 1, but not in the linear abstraction (x*y a fresh atom): unknown, not a counterexample."""
    ops = SmtOps("z3")
    x, y = ops.real("x"), ops.real("y")
    assert check([x >= 1, y >= 1], x * y >= 1, ops).status == PROVED
    assert check([x >= 1, y >= 1], x * y >= 1, ops, linear=True).status == UNKNOWN


def test_linear_abstraction_keeps_equal_terms_equal():
    """The same product built twice becomes the same atom, so a fact about it is usable."""
    ops = SmtOps("z3")
    x, y = ops.real("x"), ops.real("y")
    fact = x * y >= 3
    assert check([fact], x * y + 1 >= 4, ops, linear=True).status == PROVED
    abstracted = linear_abstraction([x * y > x + 1, y * x > x + 1, 0 * (x * y) + x > 0])
    assert "nl!" in str(abstracted[0]) and str(abstracted[0]) == str(abstracted[1])  # x*y and y*x: one atom
    assert "nl!" not in str(abstracted[2])  # 0 * atom is simplified away


def test_sqrt_side_constraints_define_the_root():
    """ops.sqrt(2) is a fresh r with r >= 0 and r^2 = 2: r > 1.41 is proved, r > 1.42 refuted."""
    ops = SmtOps("z3")
    r = ops.sqrt(ops.const(2))
    assert ops.sqrt(ops.const(2)) is r  # memoised: a function of its argument
    assert check([], r > ops.const("1.41"), ops).status == PROVED
    assert check([], r > ops.const("1.42"), ops).status == COUNTEREXAMPLE


def test_guarded_division_unused_branch_is_unconstrained():
    """guarded_div's unsafe branch can be any value: claims that depend on it are refuted."""
    ops = SmtOps("z3")
    x = ops.real("x")
    q = ops.guarded_div(ops.const(1), x, x != 0)
    assert check([x == 2], q == ops.const("1/2"), ops).status == PROVED
    assert check([x == 0], q == 0, ops).status == COUNTEREXAMPLE


def test_cvc5_decides_true_false_and_vacuous_jobs():
    """The cvc5 path (SMT-LIB 2 export, killed child process) gives the same three verdicts as z3."""
    ops = SmtOps("z3")
    x = ops.real("x")
    jobs = [
        smtlib_job([x > 1], x * x > 1, ops),
        smtlib_job([x > 0], x > 1, ops),
        smtlib_job([x > 1, x < 0], x == 0, ops),
    ]
    statuses = [v.status for v in cvc5_batch(jobs, timeout_s=20.0, workers=2)]
    assert statuses == [PROVED, COUNTEREXAMPLE, VACUOUS]


def test_cvc5_pythonic_backend_evaluates_shield_code():
    """The cvc5.pythonic back-end builds a lemma from the shield's code and proves it natively (L1 base)."""
    ops = SmtOps("cvc5")
    premises, claim = L.l1_base_case(ops, ParamEnv(ops))
    assert check(premises, claim, ops, timeout_s=20.0).status == PROVED


def test_split_facts_separates_fact_instances():
    """Fact instances are recognised and kept out of the plain premises."""
    ops = SmtOps("z3")
    premises, _ = L.l4_from_f5(ops, ParamEnv(ops))
    plain, facts = split_facts(premises)
    assert len(facts) == 1 and len(plain) == len(premises) - 1
