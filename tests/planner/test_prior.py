"""The learner's prior rule (cavshield.planner.prior): warm-up, the change margin of the greedy target, the
MOBIL and speed-gain priors on the observation, their thresholds and the prior bonus."""

import dataclasses

import numpy as np
import pytest
import torch

from cavshield.planner.learner import Learner
from cavshield.planner.losses import loss_weights
from cavshield.planner.train_maddpg import Args, main
from tests.planner.fake_env import factory
from tests.planner.training_helpers import (
    PLAIN_LEARNER,
    PRIOR_RUN,
    assert_prior_called_per_step_and_update,
    tiny,
)


def test_prior_warmup_uses_an_infinite_margin_for_the_first_steps(tmp_path, monkeypatch):
    """Updates at decision steps <= prior_warmup · total steps get κ = ∞ (imitate the prior), later ones None
    (``Args.change_margin``)."""
    import math

    seen = []
    original = Learner.update

    def spy(self, batch, change_margin=None):
        seen.append(change_margin)
        return original(self, batch, change_margin)

    monkeypatch.setattr(Learner, "update", spy)
    args = tiny(tmp_path, actor_update="greedy", prior_warmup=0.5, change_margin=0.3)
    main(args, factory())
    total, first = args.total_steps, args.learning_starts + 1
    want = [math.inf if step <= 0.5 * total else None for step in range(first, total + 1)]
    assert seen == want and math.inf in seen and None in seen


def test_greedy_target_keeps_the_prior_action_unless_the_critic_beats_it_by_the_margin():
    """With a reference (prior) action r the target is argmax Q only where Q(argmax) > Q(r) + κ, else r."""
    from cavshield.planner.losses import greedy_cross_entropy

    q = torch.tensor(
        [
            [0.0, 0.1, 0.5],  # prior CL; CR beats it by 0.4 > κ: target CR
            [0.3, 0.1, 0.0],  # prior CL; KL beats it by 0.2 ≤ κ: target stays CL
            [0.0, 0.2, 0.1],
        ]
    )  # prior CR; CL beats it by 0.1 ≤ κ: target CR
    prior = torch.tensor([1, 1, 2])
    onehot = torch.nn.functional.one_hot(torch.tensor([2, 1, 2]), 3).float() * 20.0
    assert torch.all(greedy_cross_entropy(onehot, q, 0.25, prior) < 1e-6)
    for wrong in ([0, 1, 2], [2, 0, 2], [2, 1, 1]):
        logits = torch.nn.functional.one_hot(torch.tensor(wrong), 3).float() * 20.0
        assert float(greedy_cross_entropy(logits, q, 0.25, prior).max()) > 10.0
    # κ = 0 with a prior: the plain argmax wherever it is strictly better
    assert torch.equal(
        greedy_cross_entropy(torch.zeros(3, 3), q, 0.0, prior), greedy_cross_entropy(torch.zeros(3, 3), q)
    )


def test_policy_prior_sets_the_actor_targets_to_mobil_on_the_observation(tmp_path):
    """With prior MOBIL and a huge κ the greedy actor loss is the cross-entropy towards
    ``mobil_proposals`` of the window's observations (checked on an actor with constant logits, where the
    loss is a closed form of the targets), at the prior's threshold Δa_th, and without a prior the same batch
    gives the loss towards KL."""
    from cavshield.env.sensing.observation_layout import OBS_SIZE
    from cavshield.planner.buffer import SequenceReplayBuffer, add_rollout
    from cavshield.planner.environments import make_env
    from cavshield.planner.incentive_features import INCENTIVE_SIZE, mobil_proposals, policy_features

    base = Args(
        out=str(tmp_path),
        **{
            **PLAIN_LEARNER,
            **dict(
                actor_update="greedy",
                change_margin=1e6,
                critic_action="executed",
                critic_head="per-action",
                incentive_features=True,
                prior_bonus=0.0,
            ),
        },
        hidden_size=16,
    )
    env = make_env(dataclasses.replace(base, num_envs=4, seed=5))
    size = env.obs_size + INCENTIVE_SIZE
    buffer = SequenceReplayBuffer(10_000, 4, env.n_agents, size)
    add_rollout(
        buffer,
        env,
        env.reset(seed=5),
        30,
        lambda obs, t, start: mobil_proposals(obs.features),
        lambda obs, t: policy_features(obs.features, None, True, None),
    )
    batch = buffer.sample(4, 30, np.random.default_rng(1))
    observation = batch.features[:-1][..., :OBS_SIZE]  # the rule reads the observation part of the networks' input
    targets = torch.from_numpy(mobil_proposals(observation))
    weights = loss_weights(
        torch.from_numpy(batch.mask),
        30,
        base.burn_in,
        torch.from_numpy(batch.truncated),
        torch.from_numpy(batch.terminated),
    )
    assert float((weights * (targets != 0)).sum()) >= 10  # the prior changes lane in the loss's steps
    bias = torch.tensor([2.0, 0.0, 0.0])
    log_p = torch.log_softmax(bias, -1)
    strict = torch.from_numpy(mobil_proposals(observation, threshold=1.5))  # Args.prior_threshold
    assert float((weights * (strict != targets)).sum()) >= 1  # the threshold removes some of those changes
    for prior, threshold, want_targets in (
        ("mobil", 0.5, targets),
        ("mobil", 1.5, strict),
        ("none", 0.5, torch.zeros_like(targets)),
    ):
        args = dataclasses.replace(base, policy_prior=prior, prior_threshold=threshold)
        args.n_agents, args.obs_size = env.n_agents, size
        learner = Learner(args, size)
        with torch.no_grad():
            learner.actor.head.weight.zero_()
            learner.actor.head.bias.copy_(bias)
        expected = float((-log_p[want_targets] * weights).sum() / weights.sum()) + args.actor_logit_penalty * float(
            (bias**2).mean()
        )
        assert learner.update(batch)["losses/actor_loss"] == pytest.approx(expected, rel=1e-5), (prior, threshold)


def test_speed_gain_prior_needs_the_time_feature():
    with pytest.raises(ValueError, match="time_feature"):
        Args(policy_prior="speed-gain", time_feature=False, out="/dev/null")


def test_prior_threshold_reaches_the_prior_and_the_exploration_guide(tmp_path, monkeypatch):
    """``Args.prior_threshold`` is the Δa_th of every MOBIL proposal training asks for: the actor's prior
    targets and bonus (inside ``Learner.update``), the ε-exploration guide and the acting actor's bonus (in the
    collection loop)."""
    import cavshield.planner.prior as prior_module

    thresholds, original = [], prior_module.mobil_proposals

    def spy(features, *args, **kwargs):
        thresholds.append(kwargs.get("threshold"))
        return original(features, *args, **kwargs)

    monkeypatch.setattr(prior_module, "mobil_proposals", spy)
    args = tiny(tmp_path, **PRIOR_RUN, policy_prior="mobil", prior_threshold=0.8)
    assert_prior_called_per_step_and_update(args, thresholds, 0.8)


def test_speed_gain_prior_reads_the_time_left_from_the_networks_input():
    """``prior_proposals`` on the networks' input (time column last) proposes what the rule policy
    ``SpeedGainPolicy`` proposes from its own episode clock, step by step along a roll-out that changes lanes."""
    from cavshield.planner.baselines import SpeedGainPolicy
    from cavshield.planner.environments import make_env
    from cavshield.planner.incentive_features import policy_features
    from cavshield.planner.prior import prior_proposals

    args = Args(out="/dev/null", num_envs=4, steps=20, seed=3, prior_gain_threshold=40.0)
    env = make_env(args)
    policy = SpeedGainPolicy(env.n_agents, args.n_lanes, horizon=args.steps, threshold=40.0)
    obs, start = env.reset(seed=3), np.ones(4, bool)
    policy.reset(4)
    changes = 0
    for t in range(args.steps):
        want = policy.act(env, obs, start)
        features = policy_features(obs.features, np.full(4, t), args.incentive_features, args.steps)
        np.testing.assert_array_equal(prior_proposals(args, features), want)
        changes += int((want != 0).sum())
        obs, *_ = env.step(want)
        start = np.zeros(4, bool)
    assert changes >= 5


def test_prior_gain_threshold_reaches_the_prior_and_the_exploration_guide(tmp_path, monkeypatch):
    """With ``policy_prior='speed-gain'`` every rule proposal training asks for — the actor's prior targets and
    the ε-exploration guide — is ``speed_gain_proposals`` at ``Args.prior_gain_threshold``."""
    import cavshield.planner.speed_gain as speed_gain

    thresholds, original = [], speed_gain.speed_gain_proposals

    def spy(features, remaining_time, *args, **kwargs):
        thresholds.append(kwargs.get("threshold"))
        assert np.all(np.asarray(remaining_time) >= 0)
        return original(features, remaining_time, *args, **kwargs)

    monkeypatch.setattr(speed_gain, "speed_gain_proposals", spy)
    args = tiny(tmp_path, **PRIOR_RUN, policy_prior="speed-gain", time_feature=True, prior_gain_threshold=75.0)
    assert_prior_called_per_step_and_update(args, thresholds, 75.0)


def test_prior_bonus_makes_the_untrained_actor_the_prior_and_enters_the_loss(tmp_path):
    """β > 0: a fresh actor (logits of a few tenths) acts as the prior rule in training (``select_actions``
    with ε = 0), at validation and at evaluation, and the greedy loss is the cross-entropy of ``logits + β
    onehot(prior)`` (closed form on an actor with constant logits), while the logit penalty sees the raw logits."""
    from cavshield.planner.baselines import SpeedGainPolicy
    from cavshield.planner.environments import make_env
    from cavshield.planner.evaluate import PlannerPolicy
    from cavshield.planner.exploration import select_actions
    from cavshield.planner.incentive_features import INCENTIVE_SIZE, policy_features
    from cavshield.planner.prior import prior_logit_bias, prior_proposals, saved_prior_args

    args = Args(
        out=str(tmp_path), num_envs=4, steps=20, seed=3, prior_gain_threshold=40.0, prior_bonus=4.0, hidden_size=16
    )
    env = make_env(args)
    size = env.obs_size + INCENTIVE_SIZE + 1
    args.n_agents, args.obs_size = env.n_agents, size
    learner = Learner(args, size)
    rule = SpeedGainPolicy(env.n_agents, args.n_lanes, horizon=args.steps, threshold=40.0)
    evaluation = PlannerPolicy(
        learner.actor, "safe-ac", args.steps, True, prior_args=saved_prior_args(dataclasses.asdict(args))
    )
    obs, start = env.reset(seed=3), np.ones(4, bool)
    rule.reset(4), evaluation.reset(4)
    prev, state, rng, changes = np.full((4, env.n_agents), -1), None, np.random.default_rng(0), 0
    for t in range(args.steps):
        want = rule.act(env, obs, start)
        features = policy_features(obs.features, np.full(4, t), True, args.steps)
        proposed, state = select_actions(
            learner.actor, features, prev, start, state, 0.0, rng, logit_bias=prior_logit_bias(args, features)
        )
        np.testing.assert_array_equal(proposed, want)
        np.testing.assert_array_equal(evaluation.act(env, obs, start, prev), want)
        changes += int((want != 0).sum())
        obs, _, _, _, info = env.step(want)
        prev, start = info["executed_action"], np.zeros(4, bool)
    assert changes >= 5
    # Learner.update's loss: an actor with constant logits b and a critic that never beats the prior (huge κ),
    # so every target is the prior's action; the closed form is the mean of -log softmax(b + β onehot)[prior]
    from cavshield.planner.buffer import SequenceReplayBuffer, add_rollout

    update_args = dataclasses.replace(args, change_margin=1e6)
    update_args.n_agents, update_args.obs_size = env.n_agents, size
    buffer = SequenceReplayBuffer(10_000, 4, env.n_agents, size)
    rule.reset(4)
    add_rollout(
        buffer,
        env,
        env.reset(seed=4),
        args.steps,
        lambda obs, t, start: rule.act(env, obs, start),
        lambda obs, t: policy_features(obs.features, np.full(4, t), True, args.steps),
    )
    batch = buffer.sample(4, args.steps, np.random.default_rng(1))
    targets = torch.from_numpy(prior_proposals(args, batch.features[:-1]))
    weights = loss_weights(
        torch.from_numpy(batch.mask),
        args.steps,
        args.burn_in,
        torch.from_numpy(batch.truncated),
        torch.from_numpy(batch.terminated),
    )
    assert float((weights * (targets != 0)).sum()) >= 3  # the prior changes lane within the loss's steps
    raw = torch.tensor([0.5, -0.25, 0.0])
    for beta in (4.0, 0.0):
        learner = Learner(dataclasses.replace(update_args, prior_bonus=beta), size)
        with torch.no_grad():
            learner.actor.head.weight.zero_()
            learner.actor.head.bias.copy_(raw)
        logits = raw + beta * torch.nn.functional.one_hot(targets, 3).float()
        ce = -torch.log_softmax(logits, -1).gather(-1, targets.unsqueeze(-1)).squeeze(-1)
        expected = float((ce * weights).sum() / weights.sum()) + args.actor_logit_penalty * float((raw**2).mean())
        assert learner.update(batch)["losses/actor_loss"] == pytest.approx(expected, rel=1e-5), beta


def test_prior_bonus_validation():
    for value in (-1.0, float("inf")):
        with pytest.raises(ValueError, match="prior_bonus"):
            Args(prior_bonus=value, out="/dev/null")
