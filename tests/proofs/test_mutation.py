"""The proofs evaluate the shield's own code: a deliberately broken formula makes its lemma fail."""

from __future__ import annotations

import math
from fractions import Fraction as F

from cavshield.proofs.runner import run_proofs
from cavshield.shield import ops
from cavshield.shield import safe_distance as sd
from cavshield.shield.params import ShieldParams
from tests.strategies import exact_params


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


class _ExactOpsWithSquares(ops.ExactOps):
    """Exact rational arithmetic whose square root is exact on perfect rational squares (else it refuses)."""

    def sqrt(self, x):
        x = F(x)
        root = F(math.isqrt(x.numerator), math.isqrt(x.denominator))
        if root * root != x:
            raise ValueError(f"sqrt({x}) is not rational")
        return root


def test_emergency_stop_without_its_margin_breaks_l5(monkeypatch):
    """ES's acceleration with δ = 0 may equal a* (the open end of the envelope, not safe): L5 is then not proved,
    and an exact counterexample to it exists.

    The counterexample (exact rationals; ρ = 1/8 s, b_ego = b_other = 6 m/s², D_s = 18.5 m, a_max = 3 m/s²):
    the ego stands still (v_e = 0) behind two stopped leaders at gap D_s + 9/256 m and wants a_max. The budget
    is R = 9/256 m, so v_1 = -b ρ/2 + sqrt((b ρ/2)² + 2 b R) = -3/8 + sqrt(9/64 + 27/64) = 3/8 m/s and
    a* = v_1 / ρ = 3 m/s² = a_max: without δ, a_ES = min(desired, a*) = a*, which is not safe to hold
    (safe ⇔ a < a*, Lemma L7), while the state is inside the invariant. With δ the same state gets a* - δ, safe.
    The solver's refutation of the mutant takes ~4 s of its 5 s limit, so the test does not depend on it
    finishing; it requires that the mutant is never proved and checks the counterexample itself.
    """
    from cavshield.shield import emergency as em

    original = em.emergency_acceleration

    def no_margin(desired, sup_accel, params, ops=sd.NUMPY, accel_margin=em.ACCEL_MARGIN):
        return original(desired, sup_accel, params, ops, 0)

    monkeypatch.setattr(em, "emergency_acceleration", no_margin)
    results = _run(["L5"])
    assert not results["L5"].passed and results["L5"].status in ("counterexample", "not proved")

    exact = _ExactOpsWithSquares()
    p = exact_params(ShieldParams(control_period=0.125, response_time=0.125))
    gap, v_e, v_l, desired = p.min_headway + F(9, 256), F(0), F(0), p.accel_max
    rho = p.response_time
    assert sd.invariant_holds(gap, v_e, v_l, p, exact)  # a state of L5's premises (both leaders alike)
    sup = sd.max_safe_acceleration(gap, v_e, v_l, rho, p, exact)
    assert sup == 3
    assert sd.acceleration_envelope(gap, v_e, v_l, rho, p, exact)[1]
    assert sd.is_safe_distance(gap, v_e, v_l, -p.brake_ego, rho, p, exact)
    a_es = em.emergency_acceleration(desired, min(sup, sup), p, exact)
    assert a_es == sup >= -p.brake_ego
    assert not sd.is_safe_distance(gap, v_e, v_l, a_es, rho, p, exact)  # L5's claim fails here
    assert not em.emergency_obligation_holds(gap, v_e, v_l, desired, p, exact)
    # Control: the shield's own ES (δ = ACCEL_MARGIN) is safe at the same state.
    a_safe = original(desired, sup, p, exact, F(em.ACCEL_MARGIN))
    assert a_safe < sup and sd.is_safe_distance(gap, v_e, v_l, a_safe, rho, p, exact)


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
    from cavshield.proofs.lemmas import phi as phi_lemmas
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

    monkeypatch.setattr(phi_lemmas, "phi_acceleration", phi_without_recheck)
    assert _run(["L12"])["L12"].passed  # the ES floor alone keeps a >= -b_ego
    monkeypatch.setattr(em, "emergency_acceleration", no_floor)
    results = _run(["L12"])
    assert not results["L12"].passed and results["L12"].status == "counterexample"


def test_commitment_recheck_without_the_safe_distance_breaks_l17(monkeypatch):
    """A committed step re-checked only for the normal range (no safe distance w.r.t. the leaders) fails L17;
    the unmodified re-check proves it."""
    from cavshield.shield import lane_change_plan as lcp

    original = lcp.commitment_step_safe

    def normal_range_only(gap, speed, leader_speed, planned, params, ops=sd.NUMPY):
        return ops.and_(planned >= 0 * planned - params.brake_normal, planned <= 0 * planned + params.accel_max)

    monkeypatch.setattr(lcp, "commitment_step_safe", normal_range_only)
    results = _run(["L17"])
    assert not results["L17"].passed and results["L17"].status == "counterexample"
    monkeypatch.setattr(lcp, "commitment_step_safe", original)
    assert _run(["L17"])["L17"].passed
