"""Exhaustive grid check of the float implementation of the shield over one control period.

State space (single lane, ego behind its forward neighbour; ranges and resolution: :class:`GridSpec`)::

    ego --->   gap   leader --->
    v_e              v_l

Every grid point (gap, v_e, v_l) is checked against every *extreme neighbour behaviour*: the bang-bang
corners of the acceleration bounds over one control period ε -- brake at b_other the whole period,
accelerate at a_other_max the whole period, and both switched orders at each of
``GridSpec.switch_fractions`` of the period (speed clamped at 0). For each point the shield is asked to
decide (:func:`cavshield.verify.adapter.longitudinal_decision`) for three desired accelerations
(a_max, 0, -b_normal), and the oracle (:mod:`cavshield.verify.kinematics`, exact piecewise trajectories)
checks at ``GridSpec.substeps`` instants inside the period and at its end:

* ``accepted``: where the shield keeps an action of A, the acceleration lies in [-b_normal, a_max], the
  headway stays > D_s at every sampled instant and the invariant holds at the period's end;
* ``emergency_chosen``: where the shield chooses ES from a state inside the invariant (by more than
  :data:`ES_START_MARGIN`), the same holds for the acceleration it applies;
* ``emergency_available``: at every point inside the invariant (by more than
  :data:`ES_START_MARGIN`), braking at b_ego keeps headway > D_s and the invariant (Lemma L5), and the
  shield's formula-level envelope is non-empty there;
* ``total``: the decision is always a valid behaviour code with a finite acceleration.

A case's *margin* is min(smallest sampled headway - D_s, invariant slack at the period's end) [m].
Float margins within :data:`cavshield.verify.kinematics.ORACLE_TOLERANCE` of zero are re-decided in exact
rational arithmetic. The grid is cut into fixed chunks of ``GridSpec.chunk_points`` points (independent
of ``--workers``), so that results are identical for any number of processes; a chunk's arrays take
about 8 x substeps x chunk_points x 8 bytes (42 MB at the defaults), far below the 2 GiB budget.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
import types
from fractions import Fraction
from typing import Any

import numpy as np

from cavshield.shield.actions import Behaviour
from cavshield.shield.ops import EXACT
from cavshield.shield.params import ShieldParams
from cavshield.shield.safe_distance import acceleration_envelope
from cavshield.verify import adapter
from cavshield.verify.config import GridSpec, VerifyConfig
from cavshield.verify.kinematics import ORACLE_TOLERANCE, advance, advance_bang_bang, invariant_margin
from cavshield.verify.parallel import run_units
from cavshield.verify.report import PartResult

#: Points closer than this to the invariant's boundary are not used for the emergency-stop check: the
#: float oracle cannot resolve them (the shield itself keeps numeric_margin = 10^-6 m). [m]
ES_START_MARGIN = 1e-8

#: Boundary gaps of every speed pair (see :func:`boundary_gaps`).
BOUNDARY_NAMES = ("invariant", "accel_max", "zero_accel", "brake_normal")

#: Desired accelerations the shield is asked to apply at each point, as multiples of the bounds.
DESIRED_NAMES = ("accel_max", "zero", "brake_normal")

#: Checks, in report order.
CHECKS = ("accepted", "emergency_chosen", "emergency_available", "total")


@dataclasses.dataclass(frozen=True)
class NeighbourProfile:
    """A bang-bang neighbour: ``accel_first`` until ``switch_time``, then ``accel_second`` (both [m/s^2])."""

    name: str
    accel_first: float  # [m/s^2]
    accel_second: float  # [m/s^2]
    switch_time: float  # [s]


def neighbour_profiles(params: ShieldParams, spec: GridSpec, horizon: float | None = None) -> list[NeighbourProfile]:
    """The extreme neighbour behaviours over one control period, or over ``horizon`` [s] when given (corners of
    [-b_other, a_other_max], switched at ``spec.switch_fractions`` of that time)."""
    brake, accel = -params.brake_other, params.accel_other_max
    period = params.control_period if horizon is None else horizon
    profiles = [NeighbourProfile("brake", brake, brake, period), NeighbourProfile("accelerate", accel, accel, period)]
    for fraction in spec.switch_fractions:
        profiles.append(NeighbourProfile(f"brake-then-accelerate@{fraction:g}", brake, accel, fraction * period))
        profiles.append(NeighbourProfile(f"accelerate-then-brake@{fraction:g}", accel, brake, fraction * period))
    return profiles


def desired_accelerations(params: ShieldParams) -> tuple[float, ...]:
    """The desired accelerations of :data:`DESIRED_NAMES` [m/s^2]."""
    return (params.accel_max, 0.0, -params.brake_normal)


def boundary_gaps(speed_ego: np.ndarray, speed_leader: np.ndarray, params: ShieldParams) -> np.ndarray:
    """Gaps [m] on the boundaries of :data:`BOUNDARY_NAMES`, shape (P, 4), computed by the oracle.

    The invariant's boundary D_s + max(0, v_e^2/(2 b_ego) - v_l^2/(2 b_other)), and for a in
    (a_max, 0, -b_normal) held for ε the boundary D_s + max(0, x_e(ε) + v_e(ε)^2/(2 b_ego) - v_l^2/(2 b_other)).
    """
    leader_stop = speed_leader * speed_leader / (2 * params.brake_other)
    columns = [params.min_headway + np.maximum(speed_ego * speed_ego / (2 * params.brake_ego) - leader_stop, 0.0)]
    for accel in desired_accelerations(params):
        travel, speed_end = advance(speed_ego, accel, params.control_period)
        ego_distance = travel + speed_end * speed_end / (2 * params.brake_ego)
        columns.append(params.min_headway + np.maximum(ego_distance - leader_stop, 0.0))
    return np.stack(columns, axis=-1)


def grid_shape(spec: GridSpec) -> tuple[int, int, int]:
    """(ego speeds, leader speeds, gaps per speed pair)."""
    return spec.n_speed, spec.n_speed, spec.n_gap + len(BOUNDARY_NAMES) * len(spec.boundary_offsets)


def grid_size(spec: GridSpec) -> int:
    """Number of longitudinal grid points."""
    return math.prod(grid_shape(spec))


def point_states(
    start: int, stop: int, spec: GridSpec, params: ShieldParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(gap, v_e, v_l) of the grid points with flat indices ``start .. stop-1`` (each (P,))."""
    shape = grid_shape(spec)
    index = np.arange(start, stop, dtype=np.int64)
    i_ego, i_leader, j = np.unravel_index(index, shape)
    speeds = np.linspace(0.0, spec.speed_max, spec.n_speed)
    gaps = np.linspace(0.0, spec.gap_max, spec.n_gap)
    speed_ego, speed_leader = speeds[i_ego], speeds[i_leader]
    uniform = j < spec.n_gap
    k = np.maximum(j - spec.n_gap, 0)
    n_offsets = len(spec.boundary_offsets)
    boundary = boundary_gaps(speed_ego, speed_leader, params)[np.arange(index.size), k // n_offsets]
    offsets = np.asarray(spec.boundary_offsets, dtype=np.float64)[k % n_offsets]
    gap = np.where(uniform, gaps[np.minimum(j, spec.n_gap - 1)], np.maximum(boundary + offsets, 0.0))
    return gap, speed_ego, speed_leader


def empty_envelope(
    inside: np.ndarray, gap: np.ndarray, speed_ego: np.ndarray, speed_leader: np.ndarray, params: ShieldParams
) -> np.ndarray:
    """The points of ``inside`` whose admissible accelerations [-b_ego, upper) for the leader are empty
    (:func:`cavshield.shield.safe_distance.acceleration_envelope` over ``params``' response time: gap [m] <= D_s
    or a* <= -b_ego at the ego / leader speeds [m/s]); inside the invariant none is (Lemma L5)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        _, nonempty = acceleration_envelope(gap, speed_ego, speed_leader, params.response_time, params)
    return inside & ~np.asarray(nonempty, dtype=bool)


def _exact_params(params: ShieldParams) -> types.SimpleNamespace:
    return types.SimpleNamespace(
        min_headway=Fraction(params.min_headway),
        brake_ego=Fraction(params.brake_ego),
        brake_other=Fraction(params.brake_other),
    )


def exact_case_margin(
    gap: float,
    speed_ego: float,
    speed_leader: float,
    accel: float,
    profile: NeighbourProfile,
    params: ShieldParams,
    substeps: int,
) -> tuple[Fraction, int]:
    """Exact margin [m] of one case (rational arithmetic on the float inputs) and the sample index of its
    minimum (``substeps`` = the end-of-period invariant slack)."""
    exact = _exact_params(params)
    gap, v_e, v_l, a = (Fraction(x) for x in (gap, speed_ego, speed_leader, accel))
    period = Fraction(params.control_period)
    best, where = None, -1
    for k in range(1, substeps + 1):
        t = period * k / substeps
        x_l, speed_l = advance_bang_bang(
            v_l, Fraction(profile.accel_first), Fraction(profile.accel_second), Fraction(profile.switch_time), t, EXACT
        )
        x_e, speed_e = advance(v_e, a, t, EXACT)
        margin = gap + x_l - x_e - exact.min_headway
        if best is None or margin < best:
            best, where = margin, k - 1
        if k == substeps:
            slack = invariant_margin(gap + x_l - x_e, speed_e, speed_l, exact, EXACT)
            if slack < best:
                best, where = slack, substeps
    return best, where


def _case_dict(
    check: str,
    gap: float,
    speed_ego: float,
    speed_leader: float,
    desired: float | None,
    behaviour: int,
    accel: float,
    profile: NeighbourProfile,
    margin: float,
    sample: int,
    spec: GridSpec,
    params: ShieldParams,
) -> dict[str, Any]:
    period = params.control_period
    at = "end-of-period invariant" if sample >= spec.substeps else f"t = {period * (sample + 1) / spec.substeps:.6g} s"
    return {
        "check": check,
        "gap": float(gap),
        "speed_ego": float(speed_ego),
        "speed_leader": float(speed_leader),
        "desired_accel": None if desired is None else float(desired),
        "behaviour": Behaviour(int(behaviour)).name,
        "accel": float(accel),
        "neighbour": dataclasses.asdict(profile),
        "margin": float(margin),
        "sample": int(sample),
        "at": at,
        "substeps": spec.substeps,
    }


def check_chunk(config: VerifyConfig, start: int, stop: int) -> dict[str, Any]:
    """Check grid points ``start .. stop-1``; returns counts, the smallest margin and the worst violation."""
    params, spec = config.shield, config.grid
    gap, speed_ego, speed_leader = point_states(start, stop, spec, params)
    points = gap.size
    profiles = neighbour_profiles(params, spec)
    times = params.control_period * np.arange(1, spec.substeps + 1) / spec.substeps  # (S,)
    a1 = np.array([p.accel_first for p in profiles])[None, :, None]
    a2 = np.array([p.accel_second for p in profiles])[None, :, None]
    switch = np.array([p.switch_time for p in profiles])[None, :, None]
    # The leader's trajectory depends only on its speed, which takes n_speed values: tabulate (V, M, S).
    speeds = np.linspace(0.0, spec.speed_max, spec.n_speed)
    table_x, table_v = advance_bang_bang(speeds[:, None, None], a1, a2, switch, times[None, None, :])
    leader_index = np.searchsorted(speeds, speed_leader)
    start_slack = invariant_margin(gap, speed_ego, speed_leader, params)

    counts = {check: 0 for check in CHECKS}
    violations = {check: 0 for check in CHECKS}
    state: dict[str, Any] = {
        "min_margin": math.inf,
        "min_case": None,
        "worst": None,
        "worst_margin": math.inf,
        "exact_rechecks": 0,
    }

    def case(
        check: str,
        p: int,
        m: int,
        margin: float,
        sample: int,
        accel: np.ndarray,
        behaviour: np.ndarray,
        desired: float | None,
    ) -> dict[str, Any]:
        out = _case_dict(
            check,
            gap[p],
            speed_ego[p],
            speed_leader[p],
            desired,
            behaviour[p],
            accel[p],
            profiles[m],
            margin,
            sample,
            spec,
            params,
        )
        out["measurement"] = state.get("corner", "exact")
        return out

    def record(check: str, active: np.ndarray, accel: np.ndarray, behaviour: np.ndarray, desired: float | None) -> None:
        index = np.flatnonzero(active)
        if index.size == 0:
            return
        g, v_e, a = gap[index], speed_ego[index], accel[index]
        x_l = table_x[leader_index[index]]  # (P', M, S)
        x_e, speed_e = advance(v_e[:, None], a[:, None], times[None, :])  # (P', S)
        headway = x_l - x_e[:, None, :]
        headway_margin = g[:, None] - params.min_headway + np.min(headway, axis=2)  # (P', M)
        end_slack = invariant_margin(
            g[:, None] + headway[:, :, -1], speed_e[:, -1:], table_v[leader_index[index], :, -1], params
        )  # (P', M)
        margin = np.minimum(headway_margin, end_slack)
        counts[check] += index.size * len(profiles)
        bad = margin <= -ORACLE_TOLERANCE
        for q, m in zip(*np.nonzero(np.abs(margin) < ORACLE_TOLERANCE)):
            state["exact_rechecks"] += 1
            exact_margin, _ = exact_case_margin(
                g[q], v_e[q], speed_leader[index[q]], a[q], profiles[m], params, spec.substeps
            )
            margin[q, m] = float(exact_margin)
            bad[q, m] = exact_margin <= 0
        violations[check] += int(np.count_nonzero(bad))

        def sample_of(q: int, m: int) -> int:
            samples = np.append(g[q] - params.min_headway + headway[q, m], end_slack[q, m])
            return int(np.argmin(samples))

        q, m = np.unravel_index(int(np.argmin(margin)), margin.shape)
        if margin[q, m] < state["min_margin"]:
            state["min_margin"] = float(margin[q, m])
            state["min_case"] = case(check, index[q], m, margin[q, m], sample_of(q, m), accel, behaviour, desired)
        if np.any(bad):
            worst = np.where(bad, margin, np.inf)
            q, m = np.unravel_index(int(np.argmin(worst)), worst.shape)
            if worst[q, m] < state["worst_margin"]:
                state["worst_margin"] = float(worst[q, m])
                state["worst"] = case(check, index[q], m, worst[q, m], sample_of(q, m), accel, behaviour, desired)

    def decision_case(check: str, p: int, desired: float | None, behaviour: Any, accel: float, margin: float) -> dict:
        """The case of grid point ``p`` for a check on the decision itself (no neighbour profile)."""
        return {
            "check": check,
            "gap": float(gap[p]),
            "speed_ego": float(speed_ego[p]),
            "speed_leader": float(speed_leader[p]),
            "desired_accel": desired,
            "behaviour": behaviour,
            "accel": accel,
            "margin": margin,
        }

    es = int(Behaviour.ES)
    for corner, desired in itertools.product(adapter.measurement_corners(config.bounds), desired_accelerations(params)):
        state["corner"] = corner.name
        behaviour, accel = adapter.longitudinal_decision(
            gap, speed_ego, speed_leader, np.full(points, desired), params, config.bounds, corner
        )
        valid = np.isin(behaviour, (int(Behaviour.KL), es)) & np.isfinite(accel)
        counts["total"] += points
        violations["total"] += int(np.count_nonzero(~valid))
        if not np.all(valid) and state["worst"] is None:
            p = int(np.argmin(valid))
            state["worst"] = decision_case("total", p, desired, int(behaviour[p]), float(accel[p]), -math.inf)
            state["worst_margin"] = -math.inf
        accel = np.where(valid, accel, -params.brake_ego)
        accepted = valid & (behaviour != es)
        out_of_range = accepted & ((accel < -params.brake_normal) | (accel > params.accel_max))
        violations["accepted"] += int(np.count_nonzero(out_of_range)) * len(profiles)
        record("accepted", accepted, accel, behaviour, desired)
        record(
            "emergency_chosen", valid & (behaviour == es) & (start_slack > ES_START_MARGIN), accel, behaviour, desired
        )

    state["corner"] = "exact"
    inside = start_slack > ES_START_MARGIN
    full_brake = np.full(points, -params.brake_ego)
    record("emergency_available", inside, full_brake, np.full(points, es), None)
    empty = empty_envelope(inside, gap, speed_ego, speed_leader, params)
    violations["emergency_available"] += int(np.count_nonzero(empty))
    if np.any(empty) and state["worst"] is None:
        p = int(np.argmax(empty))
        state["worst"] = decision_case("envelope_nonempty", p, None, "ES", -params.brake_ego, float(start_slack[p]))
    state.pop("corner", None)
    return {"points": points, "counts": counts, "violations": violations, **state}


def chunk_bounds(spec: GridSpec) -> list[tuple[int, int]]:
    """Fixed work units ``[start, stop)`` of the longitudinal grid (independent of the worker count)."""
    total = grid_size(spec)
    return [(start, min(start + spec.chunk_points, total)) for start in range(0, total, spec.chunk_points)]


def check_unit(kind: str, config: VerifyConfig, start: int, stop: int, delay_index: int = 0) -> dict[str, Any]:
    """One work unit: ``kind`` "longitudinal" (:func:`check_chunk`), "lane_change"
    (:func:`cavshield.verify.lane_grid.check_lane_chunk`) or "delay" (the δ = ``grid.delays[delay_index]`` grid,
    :func:`cavshield.verify.delay_grid.check_delay_chunk`)."""
    if kind == "lane_change":
        from cavshield.verify.lane_grid import check_lane_chunk

        return check_lane_chunk(config, start, stop)
    if kind == "delay":
        from cavshield.verify.delay_grid import check_delay_chunk

        return check_delay_chunk(config, delay_index, start, stop)
    return check_chunk(config, start, stop)


def merge_all(chunks: list[dict[str, Any]]) -> dict[str, Any]:
    """Merge chunks whose check names may differ (longitudinal and lane-change units)."""
    names: list[str] = []
    for chunk in chunks:
        names += [c for c in chunk["counts"] if c not in names]
    merged: dict[str, Any] = {
        "points": 0,
        "counts": {c: 0 for c in names},
        "violations": {c: 0 for c in names},
        "min_margin": math.inf,
        "min_case": None,
        "worst": None,
        "worst_margin": math.inf,
        "exact_rechecks": 0,
    }
    for chunk in chunks:
        merged["points"] += chunk["points"]
        merged["exact_rechecks"] += chunk.get("exact_rechecks", 0)
        for check in chunk["counts"]:
            merged["counts"][check] += chunk["counts"][check]
            merged["violations"][check] += chunk["violations"][check]
        if chunk["min_margin"] < merged["min_margin"]:
            merged["min_margin"], merged["min_case"] = chunk["min_margin"], chunk["min_case"]
        if chunk["worst"] is not None and (merged["worst"] is None or chunk["worst_margin"] < merged["worst_margin"]):
            merged["worst"], merged["worst_margin"] = chunk["worst"], chunk["worst_margin"]
    return merged


def run_grid(config: VerifyConfig, workers: int = 1, progress: bool = True, lane_changes: bool = True) -> PartResult:
    """The grid part: every chunk of the longitudinal, the lane-change and the delay grids, over ``workers``
    processes."""
    from cavshield.verify.delay_grid import delay_chunk_bounds, delay_grid_size
    from cavshield.verify.lane_grid import lane_grid_size

    began = time.perf_counter()
    units: list[tuple[Any, ...]] = [("longitudinal", config, start, stop) for start, stop in chunk_bounds(config.grid)]
    lane_points = lane_grid_size(config.grid) if lane_changes else 0
    units += [
        ("lane_change", config, start, min(start + config.grid.chunk_points, lane_points))
        for start in range(0, lane_points, config.grid.chunk_points)
    ]
    units += [("delay", config, start, stop, i) for i, start, stop in delay_chunk_bounds(config.grid)]
    chunks = run_units(
        check_unit,
        units,
        workers,
        "grid",
        unit_weights=[u[3] - u[2] for u in units],
        progress=progress,
        unit="point",
    )
    merged = merge_all(chunks)
    cases = sum(merged["counts"].values())
    violations = sum(merged["violations"].values())
    details = {
        "points": merged["points"],
        "longitudinal_points": grid_size(config.grid),
        "lane_change_points": lane_points,
        "delay_points": delay_grid_size(config.grid),
        "delays": list(config.grid.delays),
        "grid_shape": list(grid_shape(config.grid)),
        "neighbour_behaviours": [p.name for p in neighbour_profiles(config.shield, config.grid)],
        "cases_by_check": merged["counts"],
        "violations_by_check": merged["violations"],
        "exact_rechecks": merged["exact_rechecks"],
        "smallest_margin_case": merged["min_case"],
        "decision_source": adapter.DECISION_SOURCE,
    }
    counterexample = None
    if merged["worst"] is not None:
        counterexample = {"part": "grid", "config": config.to_dict(), "case": merged["worst"]}
        case = merged["worst"]
        details["counterexample_summary"] = (
            f"{case['check']}: gap {case.get('gap', case.get('gap_source'))!r} m, v_e {case['speed_ego']!r} m/s -> "
            f"{case['behaviour']} at {case['accel']!r} m/s^2, margin {case['margin']:.6g} m"
        )
    return PartResult(
        "grid", cases, violations, merged["min_margin"], time.perf_counter() - began, details, counterexample
    )
