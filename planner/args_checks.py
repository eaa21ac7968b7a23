"""The value checks of :class:`cavshield.planner.train_maddpg.Args`: a bad field raises ``ValueError`` naming it.

Choices (``algo``, ``policy_prior``, ...), integers with their least value, real intervals (open or closed at
either end) and the few checks that relate two fields (``end_e <= start_e``, ``burn_in < sequence_length - 1``,
the prior's needs, one replay window per environment).
"""

from __future__ import annotations

import math
from typing import Any

from cavshield.planner.environments import CAV_CONTROLLERS
from cavshield.planner.prior import POLICY_PRIORS
from cavshield.planner.selection import SELECTIONS

#: Algorithms ``--algo`` accepts.
ALGORITHMS = ("safe-ac", "maddpg")


def check_args(args: Any) -> None:
    """Check every field of ``args`` (an ``Args``); a bad value raises ``ValueError`` naming it (``Args.<field>``)."""
    from cavshield.planner.baselines import BASELINES

    choices = {
        "algo": ALGORITHMS,
        "cav_controller": CAV_CONTROLLERS,
        "actor_update": ("gumbel", "expected", "greedy"),
        "critic_head": ("concat", "per-action"),
        "target_action": ("policy", "stored"),
        "critic_action": ("proposed", "executed"),
        "policy_prior": POLICY_PRIORS,
        "selection": SELECTIONS,
        "selection_reference": tuple(sorted(BASELINES)),
    }
    for name, allowed in choices.items():
        if getattr(args, name) not in allowed:
            raise ValueError(f"Args.{name} must be one of {allowed}, got {getattr(args, name)!r}")
    if args.v2v not in (None, "on", "off"):
        raise ValueError(f"Args.v2v must be 'on', 'off' or None, got {args.v2v!r}")
    positive_ints = ("episodes", "steps", "num_envs", "buffer_size", "hidden_size", "batch_size", "n_step")
    positive_ints += ("target_update_frequency", "sequence_length", "train_frequency", "updates_per_train")
    positive_ints += ("checkpoint_every", "n_vehicles", "n_lanes", "torch_threads", "eval_episodes")
    for name in positive_ints + ("eval_every", "eval_seed", "learning_starts"):
        value, least = getattr(args, name), 1 if name in positive_ints else 0
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise ValueError(f"Args.{name} must be an int >= {least}, got {value!r}")
    # real-valued fields: (name, lowest, highest, lowest allowed, highest allowed)
    intervals = [
        ("cav_ratio", 0.0, 1.0, True, True),
        ("density", 0.0, math.inf, False, False),
        ("decision_period", 0.0, math.inf, False, False),
        ("collision_penalty", 0.0, math.inf, True, False),
        ("reward_mix", 0.0, 1.0, True, True),
        ("reward_politeness", 0.0, math.inf, True, False),
        ("politeness_range", 0.0, math.inf, True, False),
        ("learning_rate", 0.0, math.inf, False, False),
        ("gamma", 0.0, 1.0, False, False),
        ("tau", 0.0, 1.0, False, True),
        ("actor_entropy", 0.0, math.inf, True, False),
        ("prior_threshold", 0.0, math.inf, True, False),
        ("prior_gain_threshold", 0.0, math.inf, True, False),
        ("prior_bonus", 0.0, math.inf, True, False),
        ("change_margin", 0.0, math.inf, True, False),
        ("prior_warmup", 0.0, 1.0, True, True),
        ("explore_guide", 0.0, 1.0, True, True),
        ("exploration_fraction", 0.0, 1.0, False, True),
        ("selection_weight", 0.0, math.inf, True, False),
        ("selection_margin", -math.inf, math.inf, False, False),
    ]
    for name, low, high, low_in, high_in in intervals:
        value = getattr(args, name)
        number = not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)
        if not (number and (low <= value if low_in else low < value) and (value <= high if high_in else value < high)):
            span = f"{'[' if low_in else '('}{low}, {high}{']' if high_in else ')'}"
            raise ValueError(f"Args.{name} must be a finite number in {span}, got {value!r}")
    if not 0 <= args.end_e <= args.start_e <= 1:
        raise ValueError(
            f"Args.end_e and Args.start_e need 0 <= end_e <= start_e <= 1, got {args.end_e}, {args.start_e}"
        )
    if not 0 <= args.burn_in < args.sequence_length - 1:
        raise ValueError(f"Args.burn_in must be in [0, Args.sequence_length - 1), got {args.burn_in}")
    if args.policy_prior == "speed-gain" and not args.time_feature:
        raise ValueError(
            "Args.policy_prior='speed-gain' needs Args.time_feature (the rule weighs a lane change by the "
            "time left in the episode)"
        )
    if args.policy_prior != "none" and args.actor_update != "greedy":
        raise ValueError(
            f"Args.policy_prior={args.policy_prior!r} needs Args.actor_update='greedy', got {args.actor_update!r}"
        )
    if args.buffer_size < args.num_envs * args.sequence_length:
        raise ValueError(
            f"Args.buffer_size must hold at least one window per environment "
            f"({args.num_envs * args.sequence_length}), got {args.buffer_size}"
        )
