"""What the lane-change planner buys: refused proposals it makes safe (freeway), merges before a lane end (lane-drop).

``python -m cavshield.env.plan_study [--episodes 4] [--steps 300] [--seed 0]`` runs, with the same seeds,
the shield without and with ``ShieldParams.lane_change_plans`` (:mod:`cavshield.shield.lane_change_plan`):

* **freeway** (ρ = 0.3, CAV ratio 0.5, random proposals KL / CL / CR at every decision): how many proposed
  lane changes rule 1 refused and sent to the planner, how many it accepted (the fraction), how many were
  executed, and, per run, unsafe actions (the ground-truth audit, rule 1 replaced by the plan's per-step
  check on the true state for a planned change), CAV-responsible collisions, lane changes, ES steps,
  mean speed;
* **lane-drop** (a 200 m closure of the rightmost lane; the CAVs in it propose CL at every decision, the
  others KL): the CAVs' merge success (share of the CAVs that start in the closed lane and leave it), ES
  steps in the closed lane within 100 m of its end, CAV-steps standing there, unsafe actions, collisions.

Prints one table per scenario; ``--json PATH`` writes the numbers.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from typing import Any

import numpy as np

#: Distance before the closure within which a CAV counts as "at the lane end". [m]
LANE_END_ZONE = 100.0
#: Speed below which a CAV counts as standing. [m/s]
STANDING_SPEED = 1.0


def _sim(params: Any, n_lanes: int) -> Any:
    from cavshield.env.simulator import SimConfig
    from cavshield.env.vehicles.cooperative import CooperativeParams
    from cavshield.env.vehicles.idm import IDMParams

    limit = min(IDMParams().accel_limit, params.brake_other)
    idm = dataclasses.replace(
        IDMParams(), accel_limit=limit, accel_comfort=min(IDMParams().accel_comfort, params.accel_other_max, limit)
    )
    return SimConfig(
        dt=params.control_period,
        lane_change_duration=params.lane_change_duration,
        n_lanes=n_lanes,
        idm=idm,
        cav_controller=CooperativeParams(shield=params),
        hard_brake_rate=0.0,
        hard_brake_decel=limit,
    )


def run(scenario: str, plans: bool, episodes: int, steps: int, seed: int) -> dict[str, Any]:
    """One run (``plans``: the planner on); the counts of the module docstring."""
    from cavshield.env.neighbours import find_neighbours
    from cavshield.env.safety.proven_shield import ShieldedHook, audit_executed_actions
    from cavshield.env.scenarios.registry import initial_state, make_config
    from cavshield.env.simulator import step
    from cavshield.shield.actions import Behaviour
    from cavshield.shield.params import ShieldParams

    params = ShieldParams(lane_change_plans=plans)
    config = make_config(scenario, density=0.3, cav_ratio=0.5, shield=params)
    sim = _sim(params, config.n_lanes)
    seeds = np.random.SeedSequence(seed).spawn(3)
    rng = np.random.default_rng(seeds[0])
    state = initial_state(config, episodes, rng)
    proposal_rng = np.random.default_rng(seeds[1])
    sim_rng = np.random.default_rng(seeds[2])
    hook = ShieldedHook(params, sim_config=sim, mpc=False)
    neighbours = find_neighbours(state, config.n_lanes)
    cav = state.is_cav & state.valid
    closed = getattr(config, "lane_closed", None)
    start_closed = cav & (state.lane == closed) if closed is not None else None
    counts = dict.fromkeys(
        ("unsafe", "cav_at_fault", "lane_changes", "emergency_steps", "es_at_lane_end", "standing_at_lane_end"), 0
    )
    speed_sum = 0.0
    for _ in range(steps):
        if closed is None:
            proposed = proposal_rng.integers(0, 3, state.shape).astype(np.int64)
        else:  # lane-drop: leave the closed lane towards lane closed - 1 (or + 1 for lane 0)
            merge = int(Behaviour.CL) if closed > 0 else int(Behaviour.CR)
            proposed = np.where(state.lane == closed, merge, int(Behaviour.KL)).astype(np.int64)
        new_state, info = step(state, proposed, sim, sim_rng, hook, neighbours)
        planned = None
        if plans and hook.last_planned is not None:
            planned = (hook.last_planned, hook.plans)
        audit = audit_executed_actions(state, neighbours, info.shield_output, params, planned=planned)
        counts["unsafe"] += int(np.count_nonzero(audit.unsafe & cav))
        counts["cav_at_fault"] += int(np.count_nonzero(info.cav_at_fault & cav))
        counts["lane_changes"] += int(np.count_nonzero(info.lane_change_started & cav))
        counts["emergency_steps"] += int(np.count_nonzero(info.emergency & cav))
        speed_sum += float(np.mean(state.speed[cav]))
        if closed is not None:
            gap = neighbours.leader_gap[..., closed]
            index = neighbours.leader_index[..., closed]
            to_end = (
                (state.lane == closed)
                & (index >= 0)
                & np.take_along_axis(state.is_obstacle, np.maximum(index, 0), -1)
                & (gap < LANE_END_ZONE)
            )
            counts["es_at_lane_end"] += int(np.count_nonzero(info.emergency & cav & to_end))
            counts["standing_at_lane_end"] += int(np.count_nonzero(cav & to_end & (state.speed < STANDING_SPEED)))
        state, neighbours = new_state, info.neighbours_after
    out: dict[str, Any] = dict(counts, mean_speed=speed_sum / steps)
    planner = hook.lane_change_planner
    out["refused_to_planner"] = 0 if planner is None else planner.calls
    out["planner_accepted"] = 0 if planner is None else planner.accepted
    out["refused_passing_cut_in"] = 0 if planner is None else planner.calls_cut_in_ok
    out["accepted_passing_cut_in"] = 0 if planner is None else planner.accepted_cut_in_ok
    out["commitments"] = hook.commitments
    out["committed_steps"] = hook.committed_steps
    if start_closed is not None:
        n_start = int(np.count_nonzero(start_closed))
        left = start_closed & (state.lane != closed) & (state.target_lane != closed)
        out["cavs_starting_in_closed_lane"] = n_start
        out["merge_success"] = float(np.count_nonzero(left)) / max(n_start, 1)
    return out


def main(argv: list[str] | None = None) -> int:
    """Run both scenarios without and with the planner and print the comparison."""
    parser = argparse.ArgumentParser(prog="python -m cavshield.env.plan_study", description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4, help="episodes per run (one batch)")
    parser.add_argument("--steps", type=int, default=300, help="control steps per episode")
    parser.add_argument("--seed", type=int, default=0, help="seed of states, proposals and the simulator")
    parser.add_argument("--json", default=None, help="write the numbers to this file")
    args = parser.parse_args(argv)
    for name in ("episodes", "steps"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name} must be >= 1, got {getattr(args, name)}")
    report: dict[str, Any] = {}
    for scenario in ("freeway", "lane-drop"):
        rows = {
            label: run(scenario, on, args.episodes, args.steps, args.seed)
            for label, on in (("rule 1", False), ("plans", True))
        }
        report[scenario] = rows
        print(f"{scenario} (rho 0.3, {args.episodes} episodes x {args.steps} steps, seed {args.seed})")
        keys = list(rows["plans"])
        for key in keys:
            vals = [rows[label].get(key, "") for label in rows]
            text = "  ".join(f"{v:>10.3f}" if isinstance(v, float) else f"{v!s:>10}" for v in vals)
            print(f"  {key:<30} {text}")
        plans = rows["plans"]
        if plans["refused_to_planner"]:
            share = plans["planner_accepted"] / plans["refused_to_planner"]
            print(
                f"  planner accepted {plans['planner_accepted']} / {plans['refused_to_planner']} = {share:.1%} of rule-1 refusals"
            )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump(report, handle, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
