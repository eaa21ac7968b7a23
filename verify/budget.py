"""The margin budget (`cavshield verify --budget`): how much model error a configuration tolerates.

A configuration declares bounds: the leaders' braking b_other, the actuation delay δ, the own-speed and
own-position errors e_v, e_s, the perception errors e_p (gap) and e_q (speed). For each of them the
*tolerance* is the largest true value for which the invariant's closed form still holds at the worst state
the shield admits, the other quantities at their declared bounds.

**Worst admitted state.** One ego at speed v (the domain's largest speed, ``grid.speed_max``: the costs
below grow with it) behind a leader at 0.75 v (:data:`LEADER_SPEED_FRACTION`), every measurement off by its true error in the
unfavourable direction (gap measured long, leader speed high, own speed low), every command in flight a_max
(the shield's δ model), and the gap on the boundary of the shield's invariant in its own view
(``gap_lo = D_s + max(0, X_δ + W_δ^2 / (2 b_ego) - v_l^2 / (2 b_other))`` plus η -> 0): a state the shield
admits (it is inside its invariant; Φ brakes at -b_ego there). Braking at b_ego once the in-flight commands
have acted, while the leader brakes at its true bound to a standstill, the smallest future headway minus D_s
is (``D(v, T) = v T + a_max T^2 / 2 + (v + a_max T)^2 / (2 b_ego)``, the ego's distance to a standstill,
:func:`cavshield.shield.safe_distance.ego_distance_to_standstill`; Δx = true − declared)::

    margin = η - Δe_p - Δe_s - [D(v, δ_true) - D(v - Δe_v, δ)] - [(v + Δe_q)^2 / (2 b_other) - v^2 / (2 b_true)]

(:func:`boundary_margin`; the headway is unimodal because the ego's acceleration is never below
-b_ego >= -b_true, so this end value is the minimum over all time). Every bracket is > 0 as soon as its
quantity exceeds its declared bound, and η -> 0: **every tolerance equals its declared bound exactly, the
slack at the invariant's boundary is zero** (:func:`closed_form_tolerances`). What one unit beyond costs,
``cost_per_unit`` [m of headway per unit], is the derivative of the brackets.

**Slack of the shield's own choices.** Φ adds margins to what it *chooses*: an applied acceleration stays
``ACCEL_MARGIN`` = 10⁻³ m/s² below the supremum a* (:mod:`cavshield.shield.emergency`) and passes the float
re-check with ``numeric_margin`` (10⁻⁶ m). A trajectory that starts at the acceptance boundary of a_max (the
smallest gap at which Φ accepts holding a_max) therefore ends with a small positive margin μ: the
``accepted`` start of :func:`simulate_worst_case`, reported with the limit it gives. That slack protects
states the shield moved into by its choice, not states that enter the invariant's boundary otherwise (an HDV
cut-in that the shield recovers from, a start state), so it is not part of the tolerance.

**Check by simulation** (:func:`simulate_worst_case`, independent of these formulas): the exact closed loop
(piecewise-constant accelerations, :mod:`cavshield.verify.kinematics`) with the real Φ
(:func:`cavshield.shield.mapping.map_actions`) deciding every ε on the measurements with the true errors; the
start gap is the invariant's boundary in the shield's view (written out in :func:`simulate_worst_case`) plus
η = :data:`ETA`, or the smallest gap at which Φ accepts a_max (bisection on its decision); the ego's commands act after the true delay (any real δ,
not only multiples of ε), the leader brakes at its true bound to a standstill; the headway is sampled at 20
instants per period to the standstill. At each limit it runs just inside (the declared bound: must hold,
headway > D_s throughout) and just outside (declared + :data:`OUTSIDE_STEP`: a counterexample, headway
<= D_s), and locates the limit again by bisection on the simulated outcome alone (:func:`simulated_tolerance`:
declared + η / cost_per_unit to first order). The V2V message age is not part of the budget (age 0), nor is a
CAV leader's declared bound (the budget is for a leader bounded by b_other).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np

from cavshield.verify.config import VerifyConfig
from cavshield.verify.report import PartResult

#: The budget's quantities: (name, unit, label).
QUANTITIES = (
    ("leader_braking", "m/s^2", "leader braking b"),
    ("actuation_delay", "s", "actuation delay δ"),
    ("own_speed_error", "m/s", "own-speed error e_v"),
    ("own_position_error", "m", "own-position error e_s"),
    ("perception_position_error", "m", "perception gap error e_p"),
    ("perception_speed_error", "m/s", "perception speed error e_q"),
)
NAMES = tuple(q[0] for q in QUANTITIES)
#: Headway samples per control period of the simulated check.
SUBSTEPS = 20
#: Distance of the simulated start state beyond the boundary of the shield's view (inside). [m]
ETA = 1e-7
#: The "just outside" run: the declared bound plus this much (units of the quantity).
OUTSIDE_STEP = 1e-6
#: Leader speed / ego speed of the worst admitted state: a slower leader, so that the invariant's
#: ``max(0, ·)`` is strictly positive (at equal speeds and b_ego = b_other it is 0: the ego's own errors
#: would then cost nothing to first order).
LEADER_SPEED_FRACTION = 0.75
#: Start states of the simulated check: the invariant's boundary, or Φ's acceptance boundary of a_max.
STARTS = ("invariant", "accepted")


def leader_speed_of(speed: float) -> float:
    """The worst admitted state's leader speed: :data:`LEADER_SPEED_FRACTION` of the ego's. [m/s]"""
    return LEADER_SPEED_FRACTION * float(speed)


def declared(config: VerifyConfig) -> dict[str, float]:
    """The configuration's declared bound of every quantity."""
    p, b = config.shield, config.bounds
    return {
        "leader_braking": p.brake_other,
        "actuation_delay": p.actuation_delay,
        "own_speed_error": b.own_speed_error,
        "own_position_error": b.own_position_error,
        "perception_position_error": b.position_error,
        "perception_speed_error": b.speed_error,
    }


def _shield_params(config: VerifyConfig) -> tuple[Any, Any]:
    """The shield's parameters and bounds as the budget uses them (V2V age 0: module docstring)."""
    return config.shield, dataclasses.replace(config.bounds, message_age=0.0)


def _stop_distance(speed: Any, delay: Any, params: Any) -> Any:
    """D(v, δ'): a_max for δ', then braking at b_ego to a standstill -- the shield's own
    :func:`cavshield.shield.safe_distance.ego_distance_to_standstill` (accel -b_ego, hold 0) with δ = δ'. [m]"""
    from cavshield.shield.safe_distance import ego_distance_to_standstill

    p = dataclasses.replace(params, actuation_delay=float(delay), allow_unsound=True)
    return ego_distance_to_standstill(speed, -params.brake_ego, 0.0, p)


def boundary_margin(
    config: VerifyConfig, speed: float, truth: dict[str, float], eta: float = 0.0, leader_speed: float | None = None
) -> float:
    """The closed form: the smallest future headway minus D_s from the worst admitted state (the invariant's
    boundary plus ``eta``; module docstring) for true values ``truth`` (missing: declared bounds); ego speed
    ``speed``, leader speed ``leader_speed`` (default :func:`leader_speed_of`). [m]"""
    from cavshield.shield.safe_distance import stopping_distance

    v_l = leader_speed_of(speed) if leader_speed is None else leader_speed

    params, _ = _shield_params(config)
    dec = declared(config)
    t = {**dec, **truth}
    shield_speed = speed - (t["own_speed_error"] - dec["own_speed_error"])
    shield_leader = v_l + (t["perception_speed_error"] - dec["perception_speed_error"])
    excess = _stop_distance(shield_speed, dec["actuation_delay"], params) - stopping_distance(
        shield_leader, params.brake_other
    )
    gap_shield = params.min_headway + max(float(excess), 0.0) + eta  # the gap's lower end in the shield's view
    gap_loss = (t["perception_position_error"] - dec["perception_position_error"]) + (
        t["own_position_error"] - dec["own_position_error"]
    )
    true_end = gap_shield - gap_loss - _stop_distance(speed, t["actuation_delay"], params)
    return float(true_end + stopping_distance(v_l, t["leader_braking"]) - params.min_headway)


def closed_form_tolerances(config: VerifyConfig, speed: float) -> dict[str, float]:
    """Every quantity's tolerance at ego and leader speed ``speed`` [m/s]: its declared bound, after checking
    that the margin of :func:`boundary_margin` (η = 0) is 0 there and < 0 one :data:`OUTSIDE_STEP` beyond."""
    dec = declared(config)
    for name in NAMES:
        at, beyond = (boundary_margin(config, speed, {name: dec[name] + x}) for x in (0.0, OUTSIDE_STEP))
        if abs(at) > 1e-9 or not beyond < at:
            raise RuntimeError(f"closed_form_tolerances({name}): margin {at!r} at the bound, {beyond!r} beyond")
    return dict(dec)


def cost_per_unit(config: VerifyConfig, speed: float) -> dict[str, float]:
    """Headway lost per unit of each quantity beyond its bound [m / unit]: the closed form's difference quotient
    over :data:`OUTSIDE_STEP`."""
    dec = declared(config)
    return {
        n: (boundary_margin(config, speed, {n: dec[n]}) - boundary_margin(config, speed, {n: dec[n] + OUTSIDE_STEP}))
        / OUTSIDE_STEP
        for n in NAMES
    }


def _decide(params, bounds, gap, own_speed, leader_speed):
    """Φ's decision on one lane for measured (gap, own speed, leader speed), arrays, desired a_max."""
    from cavshield.shield.mapping import map_actions
    from cavshield.verify.adapter import measured_shield_input

    desired = np.full(np.shape(gap), params.accel_max)
    inputs = measured_shield_input(gap, leader_speed, own_speed, desired, params, bounds)  # own-state bounds told
    return map_actions(inputs, params, check=False)


def simulate_worst_case(
    config: VerifyConfig, speed: float, truth: dict[str, Any], start: str = "invariant"
) -> dict[str, np.ndarray]:
    """The worst-case closed loop (module docstring) for arrays of true values (missing: declared bounds).

    ``start``: ``"invariant"`` (the boundary of the shield's invariant in its own view, plus :data:`ETA`; Φ brakes
    at -b_ego there) or ``"accepted"`` (the smallest gap at which Φ accepts holding a_max). Returns ``min_margin``
    (smallest sampled headway - D_s until both stand still [m]), ``final_margin`` (at the end [m]) and
    ``gap0`` (the true start gap [m]), arrays of the broadcast shape of ``truth``.
    """
    from cavshield.shield.actions import Behaviour
    from cavshield.verify.kinematics import advance

    if start not in STARTS:
        raise ValueError(f"simulate_worst_case: start must be one of {', '.join(STARTS)}, got {start!r}")
    params, bounds = _shield_params(config)
    dec = declared(config)
    t = {k: np.asarray(truth.get(k, dec[k]), dtype=np.float64) for k in NAMES}
    shape = np.broadcast_shapes(*(x.shape for x in t.values()))
    t = {k: np.broadcast_to(x, shape) for k, x in t.items()}
    eps, a_max = params.control_period, params.accel_max
    error_gap = t["perception_position_error"] + t["own_position_error"]

    def decide(gap, v_e, v_l):  # measured with the true errors, unfavourable signs
        own = np.maximum(v_e - t["own_speed_error"], 0.0)
        return _decide(params, bounds, gap + error_gap, own, v_l + t["perception_speed_error"])

    v0, vl0 = np.full(shape, float(speed)), np.full(shape, leader_speed_of(speed))
    if start == "invariant":  # the invariant's boundary in the shield's view, written out (module docstring)
        v_view = v0 - (t["own_speed_error"] - dec["own_speed_error"])  # upper end of the own-speed box
        leader_view = vl0 + (t["perception_speed_error"] - dec["perception_speed_error"])  # lower end
        dl, b = dec["actuation_delay"], params.brake_ego
        ego_stop = v_view * dl + a_max * dl * dl / 2 + (v_view + a_max * dl) ** 2 / (2 * b)
        excess = np.maximum(ego_stop - leader_view**2 / (2 * params.brake_other), 0.0)
        lower_end = params.min_headway + excess + ETA  # the gap box's lower end in the shield's view
        gap0 = lower_end - (t["perception_position_error"] - dec["perception_position_error"])
        gap0 = gap0 - (t["own_position_error"] - dec["own_position_error"])
    else:
        lo, hi = np.full(shape, params.min_headway - 1.0), np.full(shape, params.min_headway + 1000.0)
        for _ in range(64):  # the smallest gap at which Φ accepts a_max: bisection on its own decision
            mid = (lo + hi) / 2
            d = decide(mid, v0, vl0)
            accepted = (d.behaviour == int(Behaviour.KL)) & (d.accel >= a_max)
            hi, lo = np.where(accepted, mid, hi), np.where(accepted, lo, mid)
        gap0 = hi
    delay = t["actuation_delay"]
    lag = np.floor(delay / eps + 1e-12).astype(np.int64)  # whole periods of delay
    frac = np.maximum(delay - lag * eps, 0.0)  # and the rest [s]
    longest = float(np.max(delay)) + eps
    n_steps = int(math.ceil((longest + (speed + a_max * longest + 1.0) / params.brake_ego + 2.0) / eps))
    commands: list[np.ndarray] = []

    def command(k: np.ndarray) -> np.ndarray:  # the command issued at step k (a_max before the first one)
        out = np.full(shape, a_max)
        for j in np.unique(k[k >= 0]):
            out = np.where(k == j, commands[int(j)], out)
        return out

    x_e, x_l = np.zeros(shape), np.zeros(shape)
    v_e, v_l = v0.copy(), vl0.copy()
    min_margin = gap0 - params.min_headway
    taus = eps * np.arange(1, SUBSTEPS + 1) / SUBSTEPS
    for k in range(n_steps):
        commands.append(np.asarray(decide(gap0 + x_l - x_e, v_e, v_l).accel, dtype=np.float64))
        first, second = command(k - lag - 1), command(k - lag)  # acting before / after the delay's rest
        for tau in taus:
            d1, s1 = advance(v_e, first, np.minimum(tau, frac))
            d2, _ = advance(s1, second, np.maximum(tau - frac, 0.0))
            dl, _ = advance(v_l, -t["leader_braking"], tau)
            min_margin = np.minimum(min_margin, gap0 + x_l + dl - x_e - d1 - d2 - params.min_headway)
        d1, s1 = advance(v_e, first, frac)
        d2, v_e = advance(s1, second, eps - frac)
        dl, v_l = advance(v_l, -t["leader_braking"], eps)
        x_e, x_l = x_e + d1 + d2, x_l + dl
    if np.any(v_e > 0) or np.any(v_l > 0):
        raise RuntimeError("simulate_worst_case: the horizon ended before both vehicles stood still")
    return {"min_margin": min_margin, "final_margin": gap0 + x_l - x_e - params.min_headway, "gap0": gap0}


def simulated_tolerance(
    config: VerifyConfig, speed: float, name: str, start: str = "invariant", rounds: int = 4, points: int = 32
) -> float:
    """The limit of ``name`` located on the simulated worst case alone: the largest true value whose closed loop
    keeps headway > D_s, by ``rounds`` refinements of a ``points``-point grid from the declared bound up to
    where the simulation finds a counterexample (found by doubling from :data:`OUTSIDE_STEP`)."""
    lo = declared(config)[name]
    step = OUTSIDE_STEP
    while simulate_worst_case(config, speed, {name: np.array([lo + step])}, start)["min_margin"][0] > 0:
        step *= 4
        if step > 1e3:
            raise RuntimeError(f"simulated_tolerance({name}): no counterexample up to {lo + step!r}")
    if not simulate_worst_case(config, speed, {name: np.array([lo])}, start)["min_margin"][0] > 0:
        raise RuntimeError(f"simulated_tolerance({name}): the declared bound {lo!r} itself does not hold")
    hi = lo + step
    for _ in range(rounds):
        grid = np.linspace(lo, hi, points)
        holds = simulate_worst_case(config, speed, {name: grid}, start)["min_margin"] > 0
        first_fail = int(np.argmin(holds))
        lo, hi = grid[first_fail - 1], grid[first_fail]
    return float(lo)


def _limit_or_nan(config: VerifyConfig, speed: float, name: str, start: str) -> float:
    """:func:`simulated_tolerance`, NaN where the simulation brackets no limit (e.g. the declared bound breaks)."""
    try:
        return simulated_tolerance(config, speed, name, start)
    except RuntimeError:
        return float("nan")


def run_budget(config: VerifyConfig, progress: bool = True) -> PartResult:
    """The budget table (module docstring). Per quantity: the declared bound, the closed-form tolerance (= the
    bound: slack 0), the headway cost per unit beyond, the simulated limit, the inside / outside runs, and the
    limit after an accepted a_max (the shield's own margins). ``violations`` counts the checks that disagree:
    inside not holding, outside not a counterexample, the simulated limit not at declared + η / cost."""
    began = time.perf_counter()
    speed = float(config.grid.speed_max)
    dec = declared(config)
    tol = closed_form_tolerances(config, speed)
    cost = cost_per_unit(config, speed)
    rows, violations = [], 0
    for name, unit, label in QUANTITIES:
        inside, outside = dec[name], dec[name] + OUTSIDE_STEP
        sim = simulate_worst_case(config, speed, {name: np.array([inside, outside])})
        simulated = _limit_or_nan(config, speed, name, "invariant")
        expected = tol[name] + ETA / cost[name]  # where the margin η of the start state is used up
        agree = abs(simulated - expected) <= 0.05 * ETA / cost[name] + 1e-12 * max(1.0, abs(expected))
        holds_inside, fails_outside = bool(sim["min_margin"][0] > 0), bool(sim["min_margin"][1] <= 0)
        violations += int(not holds_inside) + int(not fails_outside) + int(not agree)
        accepted = simulate_worst_case(config, speed, {name: np.array([inside])}, "accepted")["min_margin"][0]
        rows.append(
            {
                "quantity": name,
                "label": label,
                "unit": unit,
                "declared": dec[name],
                "tolerance": tol[name],
                "slack": tol[name] - dec[name],
                "cost_per_unit": cost[name],
                "simulated_tolerance": simulated,
                "expected_simulated_tolerance": expected,
                "inside": inside,
                "outside": outside,
                "inside_margin": float(sim["min_margin"][0]),
                "outside_margin": float(sim["min_margin"][1]),
                "closed_form_inside_margin": boundary_margin(config, speed, {name: inside}, ETA),
                "closed_form_outside_margin": boundary_margin(config, speed, {name: outside}, ETA),
                "accepted_margin": float(accepted),
                "accepted_tolerance": _limit_or_nan(config, speed, name, "accepted"),
                "holds_inside": holds_inside,
                "fails_outside": fails_outside,
                "agree": agree,
            }
        )
    details = {
        "speed": speed,
        "leader_speed": leader_speed_of(speed),
        "eta": ETA,
        "outside_step": OUTSIDE_STEP,
        "message_age_ignored": config.bounds.message_age,
        "rows": rows,
    }
    return PartResult("budget", 2 * len(rows), violations, float("nan"), time.perf_counter() - began, details)


def format_table(result: PartResult) -> str:
    """The budget table, one row per quantity."""
    d = result.details
    lines = [
        f"margin budget at the worst admitted state (ego at {d['speed']:g} m/s, leader at {d['leader_speed']:g} m/s, "
        "on the boundary of the "
        f"shield's invariant, in-flight commands a_max, measurement errors at the unfavourable sign); tolerated = "
        f"the closed form's limit; simulated: the exact closed loop with Φ from η = {d['eta']:g} m inside "
        f"(limit by bisection; inside = declared, outside = declared + {d['outside_step']:g}); after accepted a_max: "
        "the same from Φ's acceptance boundary of a_max (its ACCEL_MARGIN / numeric_margin slack)",
        f"  {'quantity':<33} {'declared':>9} {'tolerated':>9} {'slack':>6} {'m / unit':>9} {'simulated limit':>20} "
        f"{'inside [m]':>10} {'outside [m]':>11} {'accepted a_max: limit (margin [m])':>36}",
    ]
    for r in d["rows"]:
        check = ("holds" if r["holds_inside"] else "BROKEN") + " / " + ("cex" if r["fails_outside"] else "NO CEX")
        lines.append(
            f"  {r['label'] + ' [' + r['unit'] + ']':<33} {r['declared']:>9.4g} {r['tolerance']:>9.4g} "
            f"{r['slack']:>6.2g} {r['cost_per_unit']:>9.4g} {r['simulated_tolerance']:>20.12g} "
            f"{r['inside_margin']:>10.2e} {r['outside_margin']:>11.2e} "
            f"{r['accepted_tolerance']:>22.12g} ({r['accepted_margin']:.2e})  {check}"
        )
    if d["message_age_ignored"] > 0:
        lines.append(f"  (the configuration's V2V age {d['message_age_ignored']} s is not part of the budget: age 0)")
    return "\n".join(lines)
