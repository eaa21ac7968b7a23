"""The lemmas behind the shield's guarantee: the catalogue :data:`LEMMAS` (id, statement, proof steps, uses).

Every lemma is built by *calling the shield's own functions* (:mod:`cavshield.shield.safe_distance`,
:mod:`cavshield.shield.emergency`, :mod:`cavshield.shield.lane_change`) with a symbolic back-end
(:class:`cavshield.proofs.z3_ops.SmtOps`) and symbolic (or concrete) parameters (:class:`cavshield.proofs.model.ParamEnv`).
The shield modules are looked up at call time (``sd.is_safe_distance``), so a test that replaces a shield
formula by a broken variant changes what the lemmas prove.

Signature of every lemma: ``lemma(ops, p) -> (premises, claim)``: the claim follows from the premises
(and ``ops.side_constraints``) for all reals. A lemma whose single query is too hard for the solvers is
proved through :class:`Step`s: case splits (always binary, ``c`` / ``¬c``, so they are exhaustive by
construction) and *fact instances*: a proved formula ``∀x. H(x) ⇒ C(x)`` added as the premise
``H(t) ⇒ C(t)`` at particular terms ``t``. A fact is itself a lemma with its own steps, proved in the same
run; facts ``F*`` hold for symbolic (free) physical constants, so they instantiate soundly at any
parameter values. Combination steps marked ``linear`` are decided on the linear abstraction
(:func:`cavshield.proofs.prove.linear_abstraction`): sound, and a ``sat`` there is reported as ``unknown``.

The statements live in one module per lemma family:

==========================  ==================================================================
module                      lemmas
==========================  ==================================================================
:mod:`.facts`               F1–F4, F6–F12: generic kinematics on free physical constants
:mod:`.longitudinal`        L1–L7 and F0, F5: worst-case neighbour, stopping point, headway,
                            invariant, emergency stop, literature, the admissible interval
:mod:`.lane_change`         L8 (rule 1, RSS cut-in), L16 (rule 2': a shielded CAV follower)
:mod:`.phi`                 L9 (induction step with Φ), L12 (Φ never brakes harder than b_ego)
:mod:`.perception`          L10 (perception / V2V boxes), L11 (declared leader bound), L13 (visibility)
:mod:`.delay`               L14 (actuation delay), L15 (own-state error)
:mod:`.plans`               L17 (verified lane-change plans)
:mod:`.negative_controls`   NC1–NC10: broken variants that must yield counterexamples
==========================  ==================================================================

Statements in math: ``proofs/README.md``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from cavshield.proofs.lemmas.base import Lemma, Obligation, Step
from cavshield.proofs.lemmas.delay import (
    _L15_PARTS,
    _l15_step,
    l14_after_delay,
    l14_after_from_f10,
    l14_pipeline_step,
    l14_window_from_f5,
    l15_own_state_error,
)
from cavshield.proofs.lemmas.facts import (
    _f_generic,
    f_accelerating_plan,
    f_braking_speed_order,
    f_braking_stop_point,
    f_distance_monotone_in_speed,
    f_hold_semigroup,
    f_plan_stop_point,
    f_safe_congruence_free,
    f_scale_order,
    f_slower_rear_travels_less,
    f_stopping_distance_order,
    f_travel_semigroup,
)
from cavshield.proofs.lemmas.lane_change import (
    l8_cut_in_follower_invariant,
    l8_follower_from_f5,
    l8_lane_change_leaders,
    l8_leaders_from_facts,
    l16_from_facts,
    l16_shielded_follower,
    l16_start_invariant,
)
from cavshield.proofs.lemmas.longitudinal import (
    _l2,
    _l4_case,
    f_headway,
    l1_base_case,
    l1_worst_case_neighbour,
    l2_stopping_point_within_period,
    l3_from_facts,
    l3_invariant_within_period,
    l4_from_f5,
    l4_headway_every_instant,
    l5_emergency_stop_admissible,
    l5_from_facts,
    l5_full_brake_safe,
    l6_literature,
    l7_envelope_from_exact,
    l7_monotone,
    l7_no_gap_no_action,
    l7_safe_iff_below_sup,
)
from cavshield.proofs.lemmas.negative_controls import (
    nc_brake_order_violated,
    nc_declared_bound_below_brake_ego,
    nc_delay_ignored,
    nc_follower_assumed_cruising,
    nc_leader_brakes_harder_than_declared,
    nc_neighbour_brakes_harder,
    nc_no_period_term,
    nc_own_error_ignored,
    nc_plan_without_recheck,
    nc_unknown_road_free,
)
from cavshield.proofs.lemmas.perception import (
    _l10_step,
    l10_box_worst_case,
    l11_bound_in_range,
    l11_declared_leader_bound,
    l11_full_brake,
    l11_headway_from_f5,
    l11_invariant_from_facts,
    l13_from_facts,
    l13_monotone,
    l13_phantom_leads,
    l13_phi_safe,
    l13_visibility,
)
from cavshield.proofs.lemmas.phi import (
    l9_from_facts,
    l9_induction_step,
    l9_phi_accepts_safe,
    l12_phi_never_below_brake_ego,
)
from cavshield.proofs.lemmas.plans import (
    l17_phi_fallback,
    l17_plan_commitment,
    l17_recheck_safe,
    l17_start_from_f0,
    l17_step_from_facts,
)
from cavshield.proofs.model import ParamEnv


def _direct(lemma_id: str, title: str, statement: Callable[[Any, ParamEnv], Obligation], **kw: Any) -> Lemma:
    """A lemma proved by its statement as one query."""
    return Lemma(lemma_id, title, statement, (Step("direct", statement),), **kw)


def _fact(lemma_id: str, title: str, build: Callable[..., Obligation], names: tuple[str, ...]) -> Lemma:
    """A generic fact ``build(ops, *terms)`` stated over fresh variables ``names``, proved as one query."""
    return _direct(lemma_id, title, _f_generic(build, names), generic=True)


def _control(lemma_id: str, title: str, statement: Callable[[Any, ParamEnv], Obligation]) -> Lemma:
    """A negative control: its one query must yield a counterexample."""
    return _direct(lemma_id, title, statement, expect="counterexample")


_L4_CASES = ("hold/rear-faster", "hold/rear-slower", "brake/rear-faster", "brake/rear-slower")

LEMMAS: tuple[Lemma, ...] = (
    _fact("F0", "L2 with a free brake (for the generic facts)", _l2, ("b", "v", "a", "t", "tau")),
    _fact("F1", "braking at b keeps the stopping point fixed", f_braking_stop_point, ("b", "v", "t")),
    _fact(
        "F2",
        "x >= y >= 0, b_rear <= b_front => x^2/2b_rear >= y^2/2b_front",
        f_stopping_distance_order,
        ("b_rear", "b_front", "x", "y"),
    ),
    _fact(
        "F3", "after the hold, the plan's stopping point is d(v, a, h)", f_plan_stop_point, ("b", "v", "a", "h", "t")
    ),
    _fact("F4", "holding a for t then tau = holding it for t + tau", f_hold_semigroup, ("b", "v", "a", "t", "tau")),
    Lemma(
        "F5",
        "generic headway lemma (free brakes, headway, hold)",
        f_headway,
        tuple(Step(c, _l4_case(c), linear=True) for c in _L4_CASES),
        generic=True,
        uses=("F0", "F1", "F2", "F3", "F6", "F7", "F8"),
    ),
    _fact(
        "F6",
        "a rear vehicle slower at t (relative speed monotone) travelled no further",
        f_slower_rear_travels_less,
        ("b_rear", "b_front", "v_r", "v_f", "a", "t"),
    ),
    _fact(
        "F7",
        "braking for t1 then t2 = braking for t1 + t2 (position, speed)",
        f_travel_semigroup,
        ("v", "u", "t1", "t2"),
    ),
    _fact(
        "F8",
        "braking preserves the speed order when b_rear <= b_front",
        f_braking_speed_order,
        ("b_rear", "b_front", "x", "y", "t"),
    ),
    _direct(
        "F9", "is_safe_distance is a function of the acceleration (congruence)", f_safe_congruence_free, generic=True
    ),
    _fact(
        "F10",
        "d(v, a, tau) is non-decreasing in the speed v",
        f_distance_monotone_in_speed,
        ("b", "w", "w_hi", "a", "tau"),
    ),
    _fact("F11", "x <= y, c >= 0 => x c <= y c", f_scale_order, ("x", "y", "c")),
    _fact(
        "F12",
        "holding a >= 0: plan travel = v t + a t^2/2 on [0, h]; d = X_h + W_h^2/2b",
        f_accelerating_plan,
        ("b", "v", "a", "h", "t"),
    ),
    Lemma(
        "L1",
        "worst-case neighbour: braking at b_other reaches least far",
        l1_worst_case_neighbour,
        (Step("base", l1_base_case), Step("step", l1_worst_case_neighbour)),
    ),
    _direct(
        "L2", "ego stopping point within a period is monotone between its end values", l2_stopping_point_within_period
    ),
    Lemma(
        "L3",
        "invariant + accepted accel => invariant at every t in [0, eps]",
        l3_invariant_within_period,
        (Step("from L2, L4", l3_from_facts, linear=True),),
        uses=("F0", "F5"),
    ),
    Lemma(
        "L4",
        "headway > D_s at every instant t >= 0 (period and braking after)",
        l4_headway_every_instant,
        (Step("from F5", l4_from_f5, linear=True),),
        uses=("F5",),
    ),
    Lemma(
        "L5",
        "emergency stop admissible from every invariant state (2 leaders)",
        l5_emergency_stop_admissible,
        (Step("core: -b_ego safe", l5_full_brake_safe), Step("from core, L7", l5_from_facts, linear=True)),
        uses=("L7",),
    ),
    _direct("L6", "closed form = RSS (Def. 1) + D_s; invariant/accel rule = Loos-Platzer", l6_literature),
    Lemma(
        "L7",
        "safe(a) <=> a < a*: interval [-b_ego, a*), exact envelope, monotone",
        l7_safe_iff_below_sup,
        (
            Step("safe <=> a < a*", l7_safe_iff_below_sup),
            Step("monotone", l7_monotone),
            Step("gap <= D_s: empty", l7_no_gap_no_action),
            Step("envelope exact", l7_envelope_from_exact, linear=True),
        ),
    ),
    Lemma(
        "L8",
        "lane change: leaders (rule 1) and target follower (RSS cut-in)",
        l8_lane_change_leaders,
        (
            Step("leaders", l8_leaders_from_facts, linear=True),
            Step("follower (RSS)", l8_follower_from_f5, linear=True),
            Step("CAV follower invariant", l8_cut_in_follower_invariant),
        ),
        uses=("F0", "F4", "F5"),
    ),
    Lemma(
        "L9",
        "induction: invariant + Phi + admissible leaders (2 lanes) => invariant next",
        l9_induction_step,
        (
            Step("Phi applies a safe accel", l9_phi_accepts_safe, linear=True),
            Step("from Phi, L3", l9_from_facts, linear=True),
        ),
        uses=("L3", "L5", "F9"),
    ),
    Lemma(
        "L10",
        "perception boxes: worst-case corners sound (monotone predicates, upper reach)",
        l10_box_worst_case,
        tuple(Step(part, _l10_step(part)) for part in ("leader box", "follower box", "upper travel", "upper speed")),
    ),
    Lemma(
        "L11",
        "declared leader bound b_ego <= b_l <= b_other replaces b_other (L3/L4 at b_l)",
        l11_declared_leader_bound,
        (
            Step("b_l in [b_ego, b_other]", l11_bound_in_range),
            Step("L4 at b_l, from F5", l11_headway_from_f5, linear=True),
            Step("L3 at b_l, from L2, F5", l11_invariant_from_facts, linear=True),
            Step("L5 core at b_l", l11_full_brake),
        ),
        uses=("F0", "F5"),
    ),
    _direct("L12", "Phi's applied acceleration >= -b_ego for every input, ES included", l12_phi_never_below_brake_ego),
    Lemma(
        "L13",
        "visibility: phantom stationary obstacle at the known-free limit => stoppable, invariant next",
        l13_visibility,
        (
            Step("monotone in the gap", l13_monotone),
            Step("the phantom leads", l13_phantom_leads),
            Step("Phi safe w.r.t. the phantom", l13_phi_safe, linear=True),
            Step("from Phi, L3, monotone", l13_from_facts, linear=True),
        ),
        uses=("L3", "L5", "F9"),
    ),
    _control("NC1", "negative control: b_ego > b_other", nc_brake_order_violated),
    _control("NC2", "negative control: neighbour brakes harder than b_other", nc_neighbour_brakes_harder),
    _control("NC3", "negative control: shield without its eps term (rho = 0)", nc_no_period_term),
    _control("NC4", "negative control: declared bound below b_ego used unchecked", nc_declared_bound_below_brake_ego),
    _control(
        "NC5", "negative control: leader brakes harder than its declared bound", nc_leader_brakes_harder_than_declared
    ),
    _control("NC6", "negative control: unknown road treated as free (no phantom obstacle)", nc_unknown_road_free),
    Lemma(
        "L14",
        "actuation delay: pending commands <= a_max; headway during the delay; check after it",
        l14_after_delay,
        (
            Step("pipeline step", l14_pipeline_step),
            Step("during the delay, from F5, F0, F12", l14_window_from_f5, linear=True),
            Step("after the delay, from F10", l14_after_from_f10, linear=True),
        ),
        uses=("F0", "F5", "F10", "F11", "F12"),
    ),
    Lemma(
        "L15",
        "own-state error: checks at the box's corners hold at every true own state",
        l15_own_state_error,
        tuple(Step(f"{part}, from F10, F11, F2", _l15_step(part)) for part in _L15_PARTS),
        uses=("F2", "F10", "F11"),
    ),
    Lemma(
        "L16",
        "rule 2': shielded follower safe at a_max => its invariant behind the ego",
        l16_shielded_follower,
        (
            Step("start: safe braking => invariant", l16_start_invariant),
            Step("from L7, the start, L3", l16_from_facts, linear=True),
        ),
        uses=("L3", "L7"),
    ),
    _control("NC9", "negative control: rule 2' with the follower assumed cruising", nc_follower_assumed_cruising),
    Lemma(
        "L17",
        "lane-change plan: checked start, re-checked steps, ES fallback => invariant",
        l17_plan_commitment,
        (
            Step("start: step 0 of the check => invariant, from F0", l17_start_from_f0, linear=True),
            Step("re-check => safe for rho", l17_recheck_safe),
            Step("fallback: Phi's decision safe (as L9)", l17_phi_fallback, linear=True),
            Step("step k: from the re-check, Phi, F9, L3", l17_step_from_facts, linear=True),
        ),
        uses=("F0", "F2", "L3", "L5", "F9"),
    ),
    _control("NC10", "negative control: a committed plan executed without the per-step check", nc_plan_without_recheck),
    _control("NC7", "negative control: shield without the actuation-delay term", nc_delay_ignored),
    _control("NC8", "negative control: shield without the own-state error inflation", nc_own_error_ignored),
)


def lemma_by_id(lemma_id: str) -> Lemma:
    """The :class:`Lemma` named ``lemma_id`` (``"L4"``, ``"NC1"``, ...)."""
    for lemma in LEMMAS:
        if lemma.id == lemma_id:
            return lemma
    raise ValueError(f"unknown lemma {lemma_id!r}; known: {[lemma.id for lemma in LEMMAS]}")


__all__ = ["LEMMAS", "Lemma", "Step", "lemma_by_id"]
