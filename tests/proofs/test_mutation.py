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

    def swapped(speed_ego, speed_leader, accel, duration, params, ops=sd.NUMPY, brake_leader=None):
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


def test_accepting_a_declared_bound_below_brake_ego_breaks_l11(monkeypatch):
    """leader_brake_bound without its lower end (d <= b_other accepted, d < b_ego too) fails L11."""
    original = sd.leader_brake_bound

    def no_lower_end(declared, params, ops=sd.NUMPY):
        return ops.where(declared <= params.brake_other, declared, params.brake_other)

    monkeypatch.setattr(sd, "leader_brake_bound", no_lower_end)
    results = _run(["L11"])
    assert not results["L11"].passed and results["L11"].status == "counterexample"
    monkeypatch.setattr(sd, "leader_brake_bound", original)
    assert _run(["L11"])["L11"].passed


def test_phi_without_recheck_and_es_floor_breaks_l12(monkeypatch):
    """Φ without its re-check (a >= -b_ego, safe) and with an ES acceleration lacking max(-b_ego, ·) brakes
    harder than b_ego for a desired acceleration below -b_ego: L12 fails. (Either guard alone suffices.)"""
    from cavshield.proofs import lemmas
    from cavshield.shield import emergency as em

    def no_floor(desired, sup_accel, params, ops=sd.NUMPY, accel_margin=em.ACCEL_MARGIN):
        brake = 0 * desired - params.brake_ego
        return ops.where(sup_accel - accel_margin > brake, ops.minimum(desired, sup_accel - accel_margin), brake)

    def phi_without_recheck(leaders, speed_ego, desired, params, ops=sd.NUMPY, accel_margin=em.ACCEL_MARGIN):
        rho = 0 * speed_ego + params.response_time
        sup = None
        for gap, v_l, b_l in leaders:
            s = sd.max_safe_acceleration(gap, speed_ego, v_l, rho, params, ops, b_l)
            sup = s if sup is None else ops.minimum(sup, s)
        normal_ok = sup - accel_margin >= 0 * speed_ego - params.brake_normal
        normal = em.normal_range_acceleration(desired, sup, params, ops, accel_margin)
        return ops.where(normal_ok, normal, em.emergency_acceleration(desired, sup, params, ops, accel_margin))

    monkeypatch.setattr(lemmas, "phi_acceleration", phi_without_recheck)
    assert _run(["L12"])["L12"].passed  # the ES floor alone keeps a >= -b_ego
    monkeypatch.setattr(em, "emergency_acceleration", no_floor)
    results = _run(["L12"])
    assert not results["L12"].passed and results["L12"].status == "counterexample"
