"""What the lane-change planner buys: refused proposals it makes safe (freeway), merges before a lane end (lane-drop).

``cavshield plan-study [--episodes 4] [--steps 300] [--seed 0] [--json PATH]`` (or ``python -m
cavshield.env.plan_study``) runs, with the same seeds, the shield in three configurations: ``rule 1`` (without
``ShieldParams.lane_change_plans``), ``plans`` (with it, :mod:`cavshield.shield.lane_change_plan`, no speed
adaptation: ``PlanConfig.adaptation_horizon = 0``) and ``plans + adapt`` (with the speed-adaptation phase
before a refused change, :func:`cavshield.shield.lane_change_plan.adaptation_acceleration`, default settings):

* **freeway** (ρ = 0.3, CAV ratio 0.5, random proposals KL / CL / CR at every decision): how many proposed
  lane changes rule 1 refused and sent to the planner, how many it accepted (the fraction), how many were
  executed, and, per run, unsafe actions (the ground-truth audit, rule 1 replaced by the plan's per-step
  check on the true state for a planned change), CAV-responsible collisions, lane changes, ES steps,
  mean speed;
* **lane-drop** (a 200 m closure of the rightmost lane; the CAVs in it propose CL at every decision, the
  others KL): the CAVs' merge success (share of the CAVs that start in the closed lane and leave it), ES
  steps in the closed lane within 100 m of its end, CAV-steps standing there, unsafe actions, collisions.

Prints one table per scenario and seed; ``--seeds K`` runs the seeds ``seed .. seed + K - 1`` and prints, per
planner configuration, the freeway acceptance pooled over them (:func:`pooled_acceptance`: share of rule-1
refusals accepted, its binomial standard error, the standard error of the per-seed shares) beside the *plannable*
share: refusals where some plan can pass step 0 (``RefusedPlanner.calls_plannable``), an upper bound on the
acceptance of any plan that starts at the proposal's step. ``--json PATH`` writes the numbers.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np

#: Distance before the closure within which a CAV counts as "at the lane end". [m]
LANE_END_ZONE = 100.0
#: Speed below which a CAV counts as standing. [m/s]
STANDING_SPEED = 1.0


#: The configurations compared: label → (lane_change_plans, speed adaptation).
MODES = {"rule 1": (False, False), "plans": (True, False), "plans + adapt": (True, True)}


def run(scenario: str, plans: bool, episodes: int, steps: int, seed: int, adapt: bool = False) -> dict[str, Any]:
    """One run (``plans``: the planner on; ``adapt``: with its speed adaptation); the counts of the module docstring."""
    from cavshield.env.neighbours import find_neighbours
    from cavshield.env.safety.audit import audit_executed_actions
    from cavshield.env.safety.proven_shield import ShieldedHook
    from cavshield.env.scenarios.registry import initial_state, make_config
    from cavshield.env.simulator import step
    from cavshield.shield.actions import Behaviour
    from cavshield.shield.lane_change_plan import PlanConfig
    from cavshield.shield.params import ShieldParams

    params = ShieldParams(lane_change_plans=plans)
    config = make_config(scenario, density=0.3, cav_ratio=0.5, shield=params)
    from cavshield.env.simulator import bounded_hdv_sim_config

    sim = bounded_hdv_sim_config(params, config.n_lanes, cooperative=True)
    seeds = np.random.SeedSequence(seed).spawn(3)
    rng = np.random.default_rng(seeds[0])
    state = initial_state(config, episodes, rng)
    proposal_rng = np.random.default_rng(seeds[1])
    sim_rng = np.random.default_rng(seeds[2])
    plan_config = PlanConfig() if adapt else PlanConfig(adaptation_horizon=0.0)
    hook = ShieldedHook(params, sim_config=sim, mpc=False, plan_config=plan_config)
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
        planned = hook.planned_changes if plans else None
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
    out["refused_plannable"] = 0 if planner is None else planner.calls_plannable
    out["commitments"] = hook.commitments
    out["committed_steps"] = hook.committed_steps
    out["adapted_steps"] = hook.adapted_steps
    if start_closed is not None:
        n_start = int(np.count_nonzero(start_closed))
        left = start_closed & (state.lane != closed) & (state.target_lane != closed)
        out["cavs_starting_in_closed_lane"] = n_start
        out["merge_success"] = float(np.count_nonzero(left)) / max(n_start, 1)
    return out


def pooled_acceptance(runs: list[dict[str, Any]]) -> dict[str, float]:
    """Acceptance pooled over runs (seeds): ``share`` = Σ accepted / Σ refused, ``se`` its binomial standard
    error sqrt(share (1 - share) / Σ refused), ``se_seeds`` the standard error of the per-seed shares (sample
    standard deviation / sqrt(K); NaN for one seed), ``bound`` = Σ plannable / Σ refused, ``refused``.

    >>> r = pooled_acceptance([dict(planner_accepted=1, refused_to_planner=4, refused_plannable=2),
    ...                        dict(planner_accepted=3, refused_to_planner=4, refused_plannable=4)])
    >>> r["share"], r["bound"], round(r["se"], 4), round(r["se_seeds"], 4)
    (0.5, 0.75, 0.1768, 0.25)
    """
    refused = sum(r["refused_to_planner"] for r in runs)
    if refused == 0:
        return {
            "share": float("nan"),
            "se": float("nan"),
            "se_seeds": float("nan"),
            "bound": float("nan"),
            "refused": 0,
        }
    share = sum(r["planner_accepted"] for r in runs) / refused
    shares = [r["planner_accepted"] / r["refused_to_planner"] for r in runs if r["refused_to_planner"]]
    se_seeds = float(np.std(shares, ddof=1) / np.sqrt(len(shares))) if len(shares) > 1 else float("nan")
    return {
        "share": share,
        "se": float(np.sqrt(share * (1 - share) / refused)),
        "se_seeds": se_seeds,
        "bound": sum(r["refused_plannable"] for r in runs) / refused,
        "refused": refused,
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The study's flags (shared by ``python -m`` and the ``cavshield plan-study`` sub-command)."""
    parser.add_argument("--episodes", type=int, default=4, help="episodes per run (one batch)")
    parser.add_argument("--steps", type=int, default=300, help="control steps per episode")
    parser.add_argument("--seed", type=int, default=0, help="seed of states, proposals and the simulator")
    parser.add_argument("--seeds", type=int, default=1, help="run the seeds seed .. seed + K - 1 and pool them")
    parser.add_argument("--json", default=None, help="write the numbers to this file (its folder must exist)")


def study(args: argparse.Namespace) -> int:
    """Run both scenarios in every configuration of :data:`MODES` and print the comparison."""
    from cavshield.shield.files import require_parent_folder, write_json_atomic

    for name in ("episodes", "steps", "seeds"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.json:
        require_parent_folder(args.json, "--json")
    report: dict[str, Any] = {}
    freeway: dict[str, list[dict[str, Any]]] = {label: [] for label in MODES}
    for seed, scenario in (
        (seed, sc) for seed in range(args.seed, args.seed + args.seeds) for sc in ("freeway", "lane-drop")
    ):
        rows = {
            label: run(scenario, on, args.episodes, args.steps, seed, adapt) for label, (on, adapt) in MODES.items()
        }
        report[scenario if args.seeds == 1 else f"{scenario} seed {seed}"] = rows
        if scenario == "freeway":
            for label in MODES:
                freeway[label].append(rows[label])
        print(f"{scenario} (rho 0.3, {args.episodes} episodes x {args.steps} steps, seed {seed})")
        print(f"  {'':<30} " + "  ".join(f"{label:>13}" for label in rows))
        for key in rows["plans"]:
            vals = [rows[label].get(key, "") for label in rows]
            text = "  ".join(f"{v:>13.3f}" if isinstance(v, float) else f"{v!s:>13}" for v in vals)
            print(f"  {key:<30} {text}")
        for label in ("plans", "plans + adapt"):
            plans = rows[label]
            if plans["refused_to_planner"]:
                share = plans["planner_accepted"] / plans["refused_to_planner"]
                print(
                    f"  {label}: planner accepted {plans['planner_accepted']} / {plans['refused_to_planner']}"
                    f" = {share:.1%} of rule-1 refusals"
                )
    seeds = f"seeds {args.seed}..{args.seed + args.seeds - 1}"
    for label in ("plans", "plans + adapt"):
        pooled = pooled_acceptance(freeway[label])
        report.setdefault("freeway pooled", {})[label] = pooled
        print(
            f"freeway {label}, {seeds} pooled: accepted {pooled['share']:.1%} +- {pooled['se']:.1%} (binomial se;"
            f" se of the per-seed shares {pooled['se_seeds']:.1%}) of {pooled['refused']} rule-1 refusals;"
            f" plannable (some plan passes step 0: the bound) {pooled['bound']:.1%}"
        )
    if args.json:
        write_json_atomic(args.json, report)
    return 0


def register(subparsers: Any) -> None:
    """Add the ``plan-study`` sub-command (:func:`study`)."""
    parser = subparsers.add_parser(
        "plan-study",
        help="what the lane-change planner buys: freeway refusals it makes safe, lane-drop merges",
        description=__doc__.splitlines()[0],
    )
    add_arguments(parser)
    parser.set_defaults(func=study)


def main(argv: list[str] | None = None) -> int:
    """``python -m cavshield.env.plan_study``: the same as ``cavshield plan-study``."""
    parser = argparse.ArgumentParser(prog="python -m cavshield.env.plan_study", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return study(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
