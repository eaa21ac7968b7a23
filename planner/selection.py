"""Validation and model selection: which of a run's policies becomes ``best_policy.pt``.

Every ``eval_every`` training episodes the greedy policy runs on ``eval_episodes`` fixed validation
scenarios (seed ``eval_seed``); the policy with the highest :func:`selection_score` is kept (as
stable-baselines3's ``EvalCallback``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cavshield.planner.checkpoint import BEST_POLICY_FILE, CHECKPOINT_FORMAT, save_atomic
from cavshield.planner.environments import make_env
from cavshield.planner.evaluate import BaselinePolicy, PlannerPolicy, rollout
from cavshield.planner.learner import Learner

#: Model-selection rules ``selection`` accepts.
SELECTIONS = ("score", "comfort-constrained")


#: Penalty [m/s per unit of comfort] of :func:`selection_score` for a comfort shortfall: 0.001 below the
#: required comfort costs 1 m/s, more than the velocity spread of the validated policies of a run.
COMFORT_SHORTFALL_PENALTY = 1000.0


#: Validation episodes stepped together (the batched simulator's cost per episode falls with the batch: 96
#: episodes take 4.9 s with 48 environments against 20.9 s with 8, measured 2026-12-13).
EVAL_NUM_ENVS = 48


def selection_score(
    args: Any, velocity: float, comfort: float, comfort_required: float | None, unsafe: int = 0
) -> float:
    """The validation score that ``best_policy.pt`` maximises (``Args.selection``): ``score``: w·v̄ + c̄;
    ``comfort-constrained``: v̄ - P·max(0, c_req - c̄) - P·u [m/s], an exact penalty (P =
    :data:`COMFORT_SHORTFALL_PENALTY`) that ranks the policies meeting c_req by their speed and those short
    of it below them, by their shortfall; u unsafe actions executed on validation (possible only without
    the shield, MADDPG) rank a policy below every safe one.

    >>> from types import SimpleNamespace
    >>> a = SimpleNamespace(selection="comfort-constrained", selection_weight=0.1)
    >>> selection_score(a, 22.40, 2.9840, 2.9835), round(selection_score(a, 22.45, 2.9830, 2.9835), 6)
    (22.4, 21.95)
    """
    if args.selection == "score":
        return args.selection_weight * velocity + comfort
    if comfort_required is None:
        raise ValueError("the comfort-constrained selection needs the required comfort")
    return velocity - COMFORT_SHORTFALL_PENALTY * (max(0.0, comfort_required - comfort) + unsafe)


def validation_env(args: Any, env_factory: Callable[..., Any] | None = None, shielded: bool | None = None):
    """``(env, num_envs)``: the validation scenarios' environment (``eval_seed``; shielded as in training
    unless ``shielded`` says otherwise)."""
    num_envs = min(EVAL_NUM_ENVS, args.eval_episodes)
    return (env_factory or make_env)(args, batch_size=num_envs, seed=args.eval_seed, shielded=shielded), num_envs


def required_comfort(args: Any, env_factory: Callable[..., Any] | None = None) -> float | None:
    """c_req of the ``comfort-constrained`` selection: the comfort of ``selection_reference`` on the
    validation scenarios plus ``selection_margin``; None for the ``score`` selection. The reference runs
    shielded, as ``cavshield evaluate`` runs the baselines, also when the validated policy does not
    (MADDPG: unshielded gap acceptance collides and brakes hard, which would set the bar at 2.94)."""
    if args.selection != "comfort-constrained":
        return None
    from cavshield.planner.baselines import build_baseline

    env, num_envs = validation_env(args, env_factory, shielded=True)
    reference = BaselinePolicy(
        build_baseline(args.selection_reference, int(env.n_agents), args.n_lanes, args.steps, args.decision_period)
    )
    metrics = rollout(env, reference, args.eval_episodes, args.steps, num_envs, args.eval_seed, args.density)
    return float(metrics["comfort"]) + args.selection_margin


def validate(
    args: Any, actor, env_factory: Callable[..., Any] | None = None, comfort_required: float | None = None
) -> dict[str, Any]:
    """Metrics of the greedy ``actor`` on the validation scenarios (``Args.eval_episodes``, ``eval_seed``,
    shielded as in training) plus its :func:`selection_score` ``score``. ``comfort_required``: the bar of
    :func:`required_comfort`, computed here when not given (``main`` computes it once per run)."""
    if comfort_required is None:
        comfort_required = required_comfort(args, env_factory)

    env, num_envs = validation_env(args, env_factory)
    policy = PlannerPolicy(
        actor,
        args.algo,
        args.steps if args.time_feature else None,
        args.incentive_features,
        prior_args=args,
        shared_leaders=args.shared_leaders,
    )
    metrics = rollout(env, policy, args.eval_episodes, args.steps, num_envs, args.eval_seed, args.density)
    metrics["score"] = selection_score(
        args, metrics["average_velocity_mps"], metrics["comfort"], comfort_required, int(metrics["unsafe_actions"])
    )
    return metrics


def save_best_policy(run_dir: Path, args: Any, learner: Learner, metrics: dict, episode: int) -> None:
    """Write the actor as ``best_policy.pt`` (atomically), in the layout ``cavshield.planner.evaluate.load_policy`` reads."""
    save_atomic(
        {
            "format": CHECKPOINT_FORMAT,
            "kind": "policy",
            "args": dataclasses.asdict(args),
            "obs_size": args.obs_size,
            "n_agents": args.n_agents,
            "hidden_size": args.hidden_size,
            "learner": {"actor": learner.actor.state_dict()},
            "episode": episode,
            "validation": {k: float(v) for k, v in metrics.items() if isinstance(v, (int, float))},
        },
        run_dir / BEST_POLICY_FILE,
    )
