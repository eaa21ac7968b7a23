"""The batched freeway environment of a run, and the features the planner appends to its observation.

Training and evaluation build their environments here. :func:`make_env` reads the scenario fields of any
object that has them: a ``cavshield.planner.train_maddpg.Args``, or :func:`task_args` of a saved run
(evaluation, which does not depend on the training module).
"""

from __future__ import annotations

import dataclasses
import json
from types import SimpleNamespace
from typing import Any

import numpy as np

#: The fields of ``Args`` that :func:`make_env` and :func:`extra_features` read, with ``Args``' defaults
#: (``tests/planner/test_environments.py`` checks that they agree): the task of a baseline, which has no
#: checkpoint, and of a field a checkpoint does not record.
TASK_DEFAULTS: dict[str, Any] = {
    "algo": "safe-ac",
    "scenario": "freeway",
    "v2v": None,
    "share_vision": True,
    "seed": 1,
    "cav_ratio": 0.6,
    "cav_controller": "cooperative",
    "density": 0.3,  # [vehicles / 10 m]
    "n_vehicles": 30,
    "n_lanes": 3,
    "decision_period": 1.0,  # [s]
    "reward_weight": 1.0,  # [s/m]
    "collision_penalty": 10.0,
    "terminate_on_collision": True,
    "incentive_features": True,
    "time_feature": True,
    "steps": 60,
    "num_envs": 16,
    "shield_config": None,
    "shield_config_values": None,
}
#: CAV car-following laws of a run (``Args.cav_controller``).
CAV_CONTROLLERS = ("cooperative", "idm")
#: ``cav_controller`` of a saved run that does not record it: runs before the field existed followed with IDM.
LEGACY_CAV_CONTROLLER = "idm"
#: File of a run directory holding its resolved shield configuration (JSON, the configuration-file keys).
SHIELD_CONFIG_FILE = "shield_config.json"


def resolved_shield_config(args: Any):
    """The :class:`cavshield.shield.config.ShieldConfig` of a run: its stored values (a checkpoint's
    ``shield_config_values``, JSON) if any, else its ``shield_config`` spec (a preset or a file; None: paper)."""
    from cavshield.shield.config import load_shield_config, shield_config_from_mapping

    values = getattr(args, "shield_config_values", None)
    if values:
        return shield_config_from_mapping(json.loads(values), source="the run's shield_config_values")[0]
    return load_shield_config(getattr(args, "shield_config", None), flag="--shield-config")


def task_args(saved_args: dict[str, Any], **overrides: Any) -> SimpleNamespace:
    """The task fields (:data:`TASK_DEFAULTS`) of a run's saved ``args`` dict, then ``overrides``; with
    ``shielded`` (as ``Args.shielded``: ``algo == 'safe-ac'``) unless an override sets it."""
    recorded = {k: v for k, v in saved_args.items() if k in TASK_DEFAULTS}
    if saved_args and "cav_controller" not in saved_args:
        recorded["cav_controller"] = LEGACY_CAV_CONTROLLER
    values = {**TASK_DEFAULTS, **recorded, **overrides}
    values.setdefault("shielded", values["algo"] == "safe-ac")
    return SimpleNamespace(**values)


def make_env(args: Any, batch_size: int | None = None, seed: int | None = None, shielded: bool | None = None):
    """The batched freeway environment (``cavshield.env.agents.batched.BatchedEnv``) of ``args``'s task:
    ``n_vehicles`` vehicles, a fraction ``cav_ratio`` of them CAVs, at density ``density`` [vehicles / 10 m]
    on ``n_lanes`` lanes, one decision every ``decision_period`` [s], episodes of ``steps`` decisions;
    ``batch_size``, ``seed`` and ``shielded`` default to ``args.num_envs``, ``args.seed``, ``args.shielded``."""
    from cavshield.env.agents.batched import BatchedEnv
    from cavshield.env.scenarios.freeway import FreewayConfig
    from cavshield.env.sensing.observation_layout import ObservationConfig
    from cavshield.env.simulator import SimConfig
    from cavshield.env.vehicles.cooperative import CooperativeParams

    shield = resolved_shield_config(args)
    freeway = FreewayConfig(
        n_vehicles=args.n_vehicles,
        cav_ratio=args.cav_ratio,
        density=args.density,
        n_lanes=args.n_lanes,
        shield=shield.shield,
    )
    controller = getattr(args, "cav_controller", TASK_DEFAULTS["cav_controller"])
    if controller not in CAV_CONTROLLERS:
        raise ValueError(f"cav_controller must be one of {CAV_CONTROLLERS}, got {controller!r}")
    sim = SimConfig(decision_period=args.decision_period, n_lanes=args.n_lanes)
    if controller == "cooperative":
        sim = dataclasses.replace(sim, cav_controller=CooperativeParams(shield=shield.shield))
    kwargs: dict[str, Any] = dict(
        freeway=freeway,
        sim=sim,
        batch_size=batch_size or args.num_envs,
        seed=args.seed if seed is None else seed,
        shielded=args.shielded if shielded is None else shielded,
        observation=ObservationConfig(share_vision=bool(args.share_vision)),
        episode_steps=args.steps,
        terminate_on_collision=args.terminate_on_collision,
        collision_penalty=args.collision_penalty,
        scenario=args.scenario,
        shield_config=shield,
        shared_vision=args.v2v,
    )
    if args.reward_weight is not None:
        kwargs["reward_weight"] = args.reward_weight
    return BatchedEnv(**kwargs)


def extra_features(args: Any) -> int:
    """Features the planner appends to the environment's observation
    (:func:`cavshield.planner.incentive_features.policy_features`): 8 incentive features with
    ``incentive_features``, 1 remaining-time feature with ``time_feature``."""
    from cavshield.planner.incentive_features import INCENTIVE_SIZE

    return INCENTIVE_SIZE * int(args.incentive_features) + int(args.time_feature)


def episode_seed(seed: int, episode: int) -> int:
    """Reset seed of training episode ``episode`` (independent streams per (seed, episode))."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


def check_task(args: Any, env) -> None:
    """Refuse an environment the run cannot train on: one without CAVs, or one whose observation is not the
    freeway layout (``cavshield.env.sensing.observation``, F features) that ``incentive_features``,
    ``policy_prior`` and ``explore_guide`` decode."""
    from cavshield.env.sensing.observation_layout import OBS_SIZE

    if int(env.n_agents) == 0:
        raise ValueError(
            f"the scenario has no CAV (Args.cav_ratio={args.cav_ratio}, Args.n_vehicles={args.n_vehicles}): "
            "nothing to train"
        )
    decoding = [
        name
        for name, on in (
            ("incentive_features", args.incentive_features),
            ("policy_prior", args.policy_prior != "none"),
            ("explore_guide", args.explore_guide > 0),
        )
        if on
    ]
    if decoding and int(env.obs_size) != OBS_SIZE:
        raise ValueError(
            f"{', '.join(decoding)} decode the freeway observation layout (F = {OBS_SIZE}, "
            f"cavshield.env.sensing.observation), this environment has F = {env.obs_size}; switch them off"
        )
