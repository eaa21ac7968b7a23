"""The proofs evaluate the shield's own code: a deliberately broken formula makes its lemma fail."""

from __future__ import annotations

from cavshield.proofs.runner import run_proofs
from cavshield.shield import safe_distance as sd


def _run(lemmas):
    return {r.id: r for r in run_proofs(solvers=("z3",), lemmas=lemmas)}


def test_dropping_the_period_term_breaks_l2_and_l3(monkeypatch):
    """d_ego without its hold phase (duration ignored) contradicts the stopping-point identity (L2) and L3."""
    original = sd.distance_accelerate_then_brake

    def no_hold(speed, accel, duration, brake, ops=sd.NUMPY):
        return original(speed, accel, 0 * duration, brake, ops)

    monkeypatch.setattr(sd, "distance_accelerate_then_brake", no_hold)
    results = _run(["L2", "L3"])
    assert results["L2"].status == "counterexample"
    assert not results["L3"].passed


def test_swapping_the_brakes_breaks_the_headway_lemma(monkeypatch):
    """safe_distance with b_ego and b_other swapped (ego brakes at b_other, leader at b_ego) fails L6 and L5."""

    def swapped(speed_ego, speed_leader, accel, duration, params, ops=sd.NUMPY):
        ego = sd.distance_accelerate_then_brake(speed_ego, accel, duration, params.brake_other, ops)
        leader = sd.stopping_distance(speed_leader, params.brake_ego, ops)
        return params.min_headway + ops.maximum(ego - leader, 0 * ego)

    monkeypatch.setattr(sd, "safe_distance", swapped)
    results = _run(["L6", "L5"])
    assert results["L6"].status == "counterexample"
    assert not results["L5"].passed


def test_unmodified_shield_passes_the_same_lemmas():
    """Control: without the mutation the same lemmas are proved."""
    results = _run(["L2", "L3", "L5", "L6"])
    assert all(r.passed for r in results.values())


def test_emergency_stop_without_its_margin_breaks_l5(monkeypatch):
    """ES's acceleration with δ = 0 may equal a* (the open end of the envelope, not safe): L5 then fails."""
    from cavshield.shield import emergency as em

    original = em.emergency_acceleration

    def no_margin(desired, sup_accel, params, ops=sd.NUMPY, accel_margin=em.ACCEL_MARGIN):
        return original(desired, sup_accel, params, ops, 0)

    monkeypatch.setattr(em, "emergency_acceleration", no_margin)
    results = _run(["L5"])
    assert not results["L5"].passed and results["L5"].status == "counterexample"  # z3's model: a_ES = a*
