"""The lane-change plan study (``cavshield plan-study``): a short run per configuration, and the sub-command."""

from __future__ import annotations

from cavshield.cli import build_parser
from cavshield.env.plan_study import MODES, run


def test_lane_drop_with_adaptation_is_audited_safe():
    """Lane-drop, 2 episodes x 120 steps, plans with the speed adaptation: the phase runs, and the ground-truth
    audit finds 0 unsafe actions and 0 CAV-at-fault collisions."""
    out = run("lane-drop", True, 2, 120, 0, adapt=True)
    assert out["adapted_steps"] > 0
    assert out["unsafe"] == 0 and out["cav_at_fault"] == 0


def test_modes_and_subcommand():
    """The three configurations are compared, and ``cavshield plan-study`` parses the study's flags."""
    assert MODES == {"rule 1": (False, False), "plans": (True, False), "plans + adapt": (True, True)}
    args = build_parser().parse_args(["plan-study", "--episodes", "1", "--steps", "5"])
    assert args.episodes == 1 and args.steps == 5 and callable(args.func)


def test_plannable_bounds_the_acceptance():
    """Freeway, 2 episodes x 100 steps: accepted <= plannable (some plan passes step 0) <= refused, and the
    pooled figures of two such runs are their sums."""
    from cavshield.env.plan_study import pooled_acceptance

    runs = [run("freeway", True, 2, 100, seed) for seed in (0, 1)]
    for out in runs:
        assert 0 < out["planner_accepted"] <= out["refused_plannable"] <= out["refused_to_planner"]
        assert out["unsafe"] == 0 and out["cav_at_fault"] == 0
    pooled = pooled_acceptance(runs)
    refused = sum(r["refused_to_planner"] for r in runs)
    assert pooled["refused"] == refused
    assert pooled["share"] == sum(r["planner_accepted"] for r in runs) / refused <= pooled["bound"]
    assert 0 < pooled["se"] < pooled["share"]


def test_seeds_flag_is_validated():
    """``--seeds`` parses, and 0 seeds is refused naming the flag."""
    import pytest

    from cavshield.env.plan_study import study

    args = build_parser().parse_args(["plan-study", "--seeds", "0"])
    with pytest.raises(ValueError, match="--seeds"):
        study(args)
