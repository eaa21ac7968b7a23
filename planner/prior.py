"""The policy prior: a rule on the CAV's own observation that the actor improves on.

The rule is ``policy_prior``: ``mobil`` (:func:`cavshield.planner.incentive_features.mobil_proposals`, MOBIL
with politeness 1 and incentive threshold Δa_th) or ``speed-gain``
(:func:`cavshield.planner.speed_gain.speed_gain_proposals`: a lane change must gain more than θ metres in
the time left of the episode). It serves three roles:

- reference action of the greedy actor update (kept unless the critic's best action beats it by κ);
- ε-exploration guide (:func:`prior_proposals`; MOBIL when the prior is ``none``);
- residual policy: the actor acts on ``logits + β · onehot(prior action)`` (:func:`prior_logit_bias`), so
  an untrained actor is the prior exactly (Silver et al. 2018, "Residual Policy Learning").
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np

from cavshield.planner.incentive_features import mobil_proposals

#: Rules ``policy_prior`` accepts (``none``: no prior, the actor alone).
POLICY_PRIORS = ("none", "mobil", "speed-gain")


def prior_proposals(args: Any, features: np.ndarray) -> np.ndarray:
    """``(...)`` int64 actions of the rule of ``args.policy_prior`` (``mobil`` when ``none``: the exploration
    guide) on the networks' input ``features`` ``(..., F')`` (:func:`cavshield.planner.incentive_features.policy_features`: the
    observation first; with ``time_feature`` the remaining episode fraction last, from which ``speed-gain``
    reads the time left τ = (T - t) Δt). ``args``: an ``Args`` or :func:`saved_prior_args`, with ``policy_prior``,
    ``prior_threshold`` Δa_th [m/s²], ``prior_gain_threshold`` θ [m], ``steps`` T and ``decision_period`` Δt [s]."""
    from cavshield.env.sensing.observation_layout import OBS_SIZE

    observation = features[..., :OBS_SIZE]  # the rules decode the observation alone (ObservationLayout)
    if args.policy_prior == "speed-gain":
        from cavshield.planner.speed_gain import speed_gain_proposals

        remaining = np.round(np.asarray(features[..., -1], dtype=np.float64) * args.steps) * args.decision_period
        return speed_gain_proposals(observation, remaining, threshold=args.prior_gain_threshold)
    return mobil_proposals(observation, threshold=args.prior_threshold)


def prior_logit_bias(args: Any, features: np.ndarray, prior_actions: np.ndarray | None = None) -> np.ndarray | None:
    """``(..., 3)`` float32 ``β · onehot(prior action)`` added to the actor's logits (``Args.prior_bonus``) for the
    networks' input ``features`` ``(..., F')`` (``prior_actions``: the prior's actions on them, if already
    computed); None when β = 0 or there is no prior."""
    if args.prior_bonus <= 0 or args.policy_prior == "none":
        return None
    actions = prior_proposals(args, features) if prior_actions is None else np.asarray(prior_actions)
    bias = np.zeros(actions.shape + (3,), dtype=np.float32)
    np.put_along_axis(bias, actions[..., None], np.float32(args.prior_bonus), axis=-1)
    return bias


def saved_prior_args(saved_args: dict[str, Any]) -> SimpleNamespace:
    """The fields :func:`prior_proposals` and :func:`prior_logit_bias` read, from the ``args`` dict of a
    checkpoint. A field the checkpoint does not record takes the value that leaves the actor alone
    (β = 0, prior ``none``) or the rule's default threshold."""
    from cavshield.planner.speed_gain import DEFAULT_THRESHOLD

    return SimpleNamespace(
        prior_bonus=float(saved_args.get("prior_bonus", 0.0)),
        policy_prior=saved_args.get("policy_prior", "none"),
        prior_threshold=float(saved_args.get("prior_threshold", 0.5)),
        prior_gain_threshold=float(saved_args.get("prior_gain_threshold", DEFAULT_THRESHOLD)),
        steps=int(saved_args["steps"]),
        decision_period=float(saved_args.get("decision_period", 1.0)),
    )
