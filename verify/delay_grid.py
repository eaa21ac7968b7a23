"""Grid check of the shield with an actuation delay δ (Lemma L14), against exact delayed physics.

The world (``docs/design.md``: "Actuation delay δ: the previous command keeps acting for δ after a decision"):
a command issued at t = 0 takes effect at t = δ; during ``[0, δ)`` the ego still executes the command issued
before, ``a_p``; the command decided now acts on ``[δ, δ + ε)``; a command issued at the next decision
(t = ε) takes effect at ``H = δ + ε``::

    t:      0 ........ δ ............ δ + ε = H ...........
    ego:    a_p (pending)   a (decided at 0)    next decision's command (ES at worst: -b_ego)
    leader: any acceleration in [-b_other, a_other_max], speed >= 0

The shield is told δ (``ShieldParams.actuation_delay``) but not ``a_p``: it bounds it by a_max. The grid
runs every δ of ``GridSpec.delays`` over states ``(gap, v_e, v_l)`` (uniform values plus points on the
delayed boundaries, on ``GridSpec.delay_fraction`` of the longitudinal grid's resolution) and every pending
command ``a_p`` in :func:`pending_commands` (the corners of ``[-b_ego, a_max]`` and 0). Each case is checked
against the extreme leader behaviours over ``[0, H]`` (bang-bang corners switched at the
``GridSpec.switch_fractions`` of H). The headway is sampled at ``substeps · ⌈H / ε⌉`` equally spaced
instants in ``(0, H]``, and at H the invariant (ego braking at b_ego from H, leader at b_other)
``gap > D_s + max(0, v_e^2 / (2 b_ego) - v_l^2 / (2 b_other))`` must hold: the next decision can then still
issue ES. Checks:

* ``delay_accepted``: the shield keeps KL with ``a`` in ``[-b_normal, a_max]``, and the margin is > 0;
* ``delay_emergency_chosen``: where the shield chooses ES (``a = -b_ego`` from δ) from a state inside the
  delayed invariant, the margin is > 0;
* ``delay_emergency_available``: at every state inside the delayed invariant, ES keeps the margin > 0
  (Lemmas L14 + L5), and the shield's envelope is non-empty there;
* ``delay_total``: the decision is a valid behaviour code with a finite acceleration.

The delayed invariant is written here from the physics, independently of the shield's formulas: the worst
pending command is a_max (travel and speed grow with it), so with ``X = v_e δ + a_max δ^2 / 2`` and
``W = v_e + a_max δ``::

    gap > D_s + max(0, X + W^2 / (2 b_ego) - v_l^2 / (2 b_other))

Float margins within :data:`cavshield.verify.kinematics.ORACLE_TOLERANCE` of zero are re-decided in exact
rational arithmetic (:func:`exact_delay_margin`). Negative control (tests): the shield told δ = 0 in a
world with δ = 0.3 s must fail ``delay_accepted``.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from fractions import Fraction
from typing import Any

import numpy as np

from cavshield.shield.actions import Behaviour
from cavshield.shield.ops import EXACT, NUMPY, Ops
from cavshield.shield.params import ShieldParams
from cavshield.verify import adapter
from cavshield.verify.config import GridSpec, VerifyConfig
from cavshield.verify.grid import (
    ES_START_MARGIN,
    NeighbourProfile,
    _exact_params,
    desired_accelerations,
    empty_envelope,
    neighbour_profiles,
)
from cavshield.verify.kinematics import ORACLE_TOLERANCE, advance, advance_bang_bang, invariant_margin

#: Checks of the delay grid, in report order.
DELAY_CHECKS = ("delay_accepted", "delay_emergency_chosen", "delay_emergency_available", "delay_total")

#: Boundary gaps per speed pair: the delayed invariant's, and the shield's acceptance boundary for each
#: desired acceleration of :func:`cavshield.verify.grid.desired_accelerations`.
DELAY_BOUNDARIES = 4


def delayed_invariant_margin(
    gap: Any, speed_ego: Any, speed_leader: Any, params: ShieldParams, delay: Any, ops: Ops = NUMPY
) -> Any:
    """gap - D_s - max(0, X + W^2 / (2 b_ego) - v_l^2 / (2 b_other)) [m] with ``X = v_e δ + a_max δ^2 / 2`` and
    ``W = v_e + a_max δ`` (module docstring): > 0 exactly inside the delayed invariant.

    >>> # X = 6.135 m, W = 20.9 m/s: 60 - 18.5 - (6.135 + 20.9^2 / 12 - 20^2 / 12) = 32.2975
    >>> round(float(delayed_invariant_margin(60.0, 20.0, 20.0, ShieldParams(), 0.3)), 6)
    32.2975
    """
    travel = speed_ego * delay + params.accel_max * delay * delay / 2
    speed = speed_ego + params.accel_max * delay
    excess = travel + speed * speed / (2 * params.brake_ego) - speed_leader * speed_leader / (2 * params.brake_other)
    return gap - params.min_headway - ops.maximum(excess, 0 * excess)


def pending_commands(params: ShieldParams) -> tuple[float, ...]:
    """The commands still acting during δ [m/s^2]: a_max (the worst), 0 and -b_ego."""
    return (params.accel_max, 0.0, -params.brake_ego)


def delay_axes(spec: GridSpec) -> tuple[int, int]:
    """(speed values, uniform gap values) of the delay grid: ``delay_fraction`` of the longitudinal grid's, >= 2."""
    return max(2, round(spec.n_speed * spec.delay_fraction)), max(2, round(spec.n_gap * spec.delay_fraction))


def delay_grid_shape(spec: GridSpec) -> tuple[int, int, int]:
    """(ego speeds, leader speeds, gaps per speed pair) of one δ's delay grid."""
    n_speed, n_gap = delay_axes(spec)
    return n_speed, n_speed, n_gap + DELAY_BOUNDARIES * len(spec.boundary_offsets)


def delay_grid_size(spec: GridSpec) -> int:
    """Points of the delay grid over all δ of ``spec.delays`` (each point is checked for every pending command)."""
    return math.prod(delay_grid_shape(spec)) * len(spec.delays)


def delay_boundary_gaps(speed_ego: np.ndarray, speed_leader: np.ndarray, params: ShieldParams, delay: float) -> Any:
    """Gaps [m] on the delayed boundaries, shape (P, 4): the delayed invariant's, and for a in (a_max, 0,
    -b_normal) held for ε after the delay (the pending command bounded by a_max)
    ``D_s + max(0, X + x(W, a, ε) + v(W, a, ε)^2 / (2 b_ego) - v_l^2 / (2 b_other))``."""
    travel = speed_ego * delay + params.accel_max * delay * delay / 2
    speed = speed_ego + params.accel_max * delay
    leader_stop = speed_leader * speed_leader / (2 * params.brake_other)
    columns = [params.min_headway + np.maximum(travel + speed * speed / (2 * params.brake_ego) - leader_stop, 0.0)]
    for accel in desired_accelerations(params):
        x, v = advance(speed, accel, params.control_period)
        columns.append(params.min_headway + np.maximum(travel + x + v * v / (2 * params.brake_ego) - leader_stop, 0.0))
    return np.stack(columns, axis=-1)


def delay_point_states(start: int, stop: int, spec: GridSpec, params: ShieldParams, delay: float) -> Any:
    """(gap, v_e, v_l) of one δ's delay-grid points with flat indices ``start .. stop-1`` (each (P,))."""
    shape = delay_grid_shape(spec)
    n_speed, n_gap = delay_axes(spec)
    i_ego, i_leader, j = np.unravel_index(np.arange(start, stop, dtype=np.int64), shape)
    speeds = np.linspace(0.0, spec.speed_max, n_speed)
    gaps = np.linspace(0.0, spec.gap_max, n_gap)
    speed_ego, speed_leader = speeds[i_ego], speeds[i_leader]
    k = np.maximum(j - n_gap, 0)
    n_offsets = len(spec.boundary_offsets)
    boundary = delay_boundary_gaps(speed_ego, speed_leader, params, delay)[np.arange(j.size), k // n_offsets]
    offsets = np.asarray(spec.boundary_offsets, dtype=np.float64)[k % n_offsets]
    gap = np.where(j < n_gap, gaps[np.minimum(j, n_gap - 1)], np.maximum(boundary + offsets, 0.0))
    return gap, speed_ego, speed_leader


def sample_times(params: ShieldParams, spec: GridSpec, delay: float) -> np.ndarray:
    """The instants in ``(0, H]`` at which the headway is sampled, ``H = δ + ε`` [s]."""
    horizon = delay + params.control_period
    count = spec.substeps * math.ceil(horizon / params.control_period - 1e-9)
    return horizon * np.arange(1, count + 1) / count


def exact_delay_margin(
    gap: float,
    speed_ego: float,
    speed_leader: float,
    pending: float,
    accel: float,
    profile: NeighbourProfile,
    params: ShieldParams,
    times: np.ndarray,
    delay: float,
) -> Fraction:
    """The case's margin [m] in exact rational arithmetic on its float inputs: the smallest sampled headway
    minus D_s and the invariant slack at the horizon."""
    exact = _exact_params(params)
    g, v_e, v_l, a_p, a = (Fraction(x) for x in (gap, speed_ego, speed_leader, pending, accel))
    first, second, switch = (Fraction(x) for x in (profile.accel_first, profile.accel_second, profile.switch_time))
    best = None
    for k, t in enumerate(times):
        t = Fraction(t)
        x_l, speed_l = advance_bang_bang(v_l, first, second, switch, t, EXACT)
        x_e, speed_e = advance_bang_bang(v_e, a_p, a, Fraction(delay), t, EXACT)
        margin = g + x_l - x_e - exact.min_headway
        if k == len(times) - 1:
            margin = min(margin, invariant_margin(g + x_l - x_e, speed_e, speed_l, exact, EXACT))
        best = margin if best is None else min(best, margin)
    assert best is not None
    return best


def check_delay_chunk(
    config: VerifyConfig, delay_index: int, start: int, stop: int, told_delay: float | None = None
) -> dict[str, Any]:
    """Check the points ``start .. stop-1`` of the δ = ``config.grid.delays[delay_index]`` grid (module
    docstring); returns counts, violations, the smallest margin and the worst violating case.
    ``told_delay``: the δ the shield is told (None: the world's; another value is a negative control)."""
    spec = config.grid
    delay = float(spec.delays[delay_index])
    params = dataclasses.replace(config.shield, actuation_delay=delay)
    told = params if told_delay is None else dataclasses.replace(config.shield, actuation_delay=float(told_delay))
    gap, speed_ego, speed_leader = delay_point_states(start, stop, spec, params, delay)
    points = gap.size
    times = sample_times(params, spec, delay)
    profiles = neighbour_profiles(params, spec, float(times[-1]))
    a1, a2, switch = (np.array([getattr(p, f) for p in profiles])[None, :, None] for f in ("accel_first",
                      "accel_second", "switch_time"))  # fmt: skip
    x_l, v_l_end = advance_bang_bang(speed_leader[:, None, None], a1, a2, switch, times[None, None, :])  # (P, M, S)
    start_slack = delayed_invariant_margin(gap, speed_ego, speed_leader, params, delay)
    counts = dict.fromkeys(DELAY_CHECKS, 0)
    violations = dict.fromkeys(DELAY_CHECKS, 0)
    found: dict[str, Any] = {"min_margin": math.inf, "min_case": None, "worst": None, "worst_margin": math.inf}
    found["exact_rechecks"] = 0

    def describe(check: str, p: int, m: int, pending: float, accel: float, margin: float, corner: str) -> dict:
        return {
            "check": check,
            "delay": delay,
            "desired_accel": state["desired"] if check != "delay_emergency_available" else None,
            "gap": float(gap[p]),
            "speed_ego": float(speed_ego[p]),
            "speed_leader": float(speed_leader[p]),
            "pending_accel": pending,
            "behaviour": "ES" if check != "delay_accepted" else "KL",
            "accel": float(accel),
            "neighbour": dataclasses.asdict(profiles[m]),
            "margin": float(margin),
            "measurement": corner,
        }

    def record(check: str, active: np.ndarray, accel: np.ndarray, pending: float, corner: str) -> None:
        index = np.flatnonzero(active)
        if index.size == 0:
            return
        x_e, v_e_end = advance_bang_bang(speed_ego[index, None], pending, accel[index, None], delay, times[None, :])
        headway = gap[index, None, None] + x_l[index] - x_e[:, None, :]  # (P', M, S)
        margin = np.min(headway, axis=2) - params.min_headway
        end = invariant_margin(headway[:, :, -1], v_e_end[:, -1:], v_l_end[index, :, -1], params)
        margin = np.minimum(margin, end)
        counts[check] += margin.size
        bad = margin <= -ORACLE_TOLERANCE
        for q, m in zip(*np.nonzero(np.abs(margin) < ORACLE_TOLERANCE)):
            found["exact_rechecks"] += 1
            p = index[q]
            exact = exact_delay_margin(
                gap[p], speed_ego[p], speed_leader[p], pending, accel[p], profiles[m], params, times, delay
            )
            margin[q, m] = float(exact)
            bad[q, m] = exact <= 0
        violations[check] += int(np.count_nonzero(bad))
        q, m = np.unravel_index(int(np.argmin(margin)), margin.shape)
        if margin[q, m] < found["min_margin"]:
            found["min_margin"] = float(margin[q, m])
            found["min_case"] = describe(check, index[q], m, pending, accel[index[q]], margin[q, m], corner)
        if np.any(bad):
            worst = np.where(bad, margin, np.inf)
            q, m = np.unravel_index(int(np.argmin(worst)), worst.shape)
            if worst[q, m] < found["worst_margin"]:
                found["worst_margin"] = float(worst[q, m])
                found["worst"] = describe(check, index[q], m, pending, accel[index[q]], worst[q, m], corner)

    es = int(Behaviour.ES)
    inside = start_slack > ES_START_MARGIN
    corners = adapter.measurement_corners(config.bounds)
    state: dict[str, Any] = {"desired": None}
    for corner, desired in itertools.product(corners, desired_accelerations(params)):
        state["desired"] = float(desired)
        behaviour, accel = adapter.longitudinal_decision(
            gap, speed_ego, speed_leader, np.full(points, desired), told, config.bounds, corner
        )
        valid = np.isin(behaviour, (int(Behaviour.KL), es)) & np.isfinite(accel)
        counts["delay_total"] += points
        violations["delay_total"] += int(np.count_nonzero(~valid))
        accel = np.where(valid, accel, -params.brake_ego)
        accepted = valid & (behaviour != es)
        out_of_range = accepted & ((accel < -params.brake_normal) | (accel > params.accel_max))
        for pending in pending_commands(params):
            violations["delay_accepted"] += int(np.count_nonzero(out_of_range)) * len(profiles)
            record("delay_accepted", accepted, accel, pending, corner.name)
            record("delay_emergency_chosen", valid & (behaviour == es) & inside, accel, pending, corner.name)
    full_brake = np.full(points, -params.brake_ego)
    for pending in pending_commands(params):
        record("delay_emergency_available", inside, full_brake, pending, "exact")
    empty = empty_envelope(inside, gap, speed_ego, speed_leader, told)
    violations["delay_emergency_available"] += int(np.count_nonzero(empty))
    if np.any(empty) and found["worst"] is None:
        p = int(np.argmax(empty))
        found["worst"] = describe("delay_envelope_nonempty", p, 0, params.accel_max, -params.brake_ego,
                                  float(start_slack[p]), "exact")  # fmt: skip
        found["worst_margin"] = float(start_slack[p])
    return {"points": points, "counts": counts, "violations": violations, **found}


def delay_chunk_bounds(spec: GridSpec) -> list[tuple[int, int, int]]:
    """Fixed work units ``(delay index, start, stop)`` of the delay grid (independent of the worker count)."""
    size = math.prod(delay_grid_shape(spec))
    return [
        (i, start, min(start + spec.chunk_points, size))
        for i in range(len(spec.delays))
        for start in range(0, size, spec.chunk_points)
    ]


def replay_delay_case(config: VerifyConfig, case: dict[str, Any], told_delay: float | None = None) -> bool:
    """Re-run one delay-grid case (the current shield decides again, told ``told_delay`` or the case's δ);
    print it; return whether it still violates (exact margin <= 0, or an accepted acceleration out of range)."""
    delay = float(case["delay"])
    params = dataclasses.replace(config.shield, actuation_delay=delay)
    told = params if told_delay is None else dataclasses.replace(config.shield, actuation_delay=float(told_delay))
    gap, v_e, v_l, pending = case["gap"], case["speed_ego"], case["speed_leader"], case["pending_accel"]
    print(f"delay grid case ({case['check']}): δ {delay} s, gap {gap!r} m, v_e {v_e!r} m/s, v_l {v_l!r} m/s, "
          f"pending command {pending!r} m/s^2")  # fmt: skip
    accel = -params.brake_ego
    if case.get("desired_accel") is not None:
        corners = {c.name: c for c in adapter.measurement_corners(config.bounds)}
        corner = corners.get(case.get("measurement", "exact"), next(iter(corners.values())))
        behaviour, decided = adapter.longitudinal_decision(
            np.array([gap]), np.array([v_e]), np.array([v_l]), np.array([case["desired_accel"]]), told,
            config.bounds, corner,
        )  # fmt: skip
        accel = float(decided[0])
        print(f"  shield told δ = {told.actuation_delay} s: {Behaviour(int(behaviour[0])).name} at {accel!r} m/s^2")
        if int(behaviour[0]) != int(Behaviour.ES) and not -params.brake_normal <= accel <= params.accel_max:
            return True
        if case["check"] == "delay_accepted" and int(behaviour[0]) == int(Behaviour.ES):
            return False  # the shield now applies ES here: no longer an accepted action
    times = sample_times(params, config.grid, delay)
    profile = NeighbourProfile(**case["neighbour"])
    margin = exact_delay_margin(gap, v_e, v_l, pending, accel, profile, params, times, delay)
    print(f"  leader {profile.name}: exact margin {float(margin):.6g} m")
    return bool(margin <= 0)
