"""The learner: actor, critic, their targets and optimisers, and one gradient step on a minibatch.

``Learner.update`` is the Bellman step of the centralised recurrent critic against the target networks
(``cavshield.planner.losses``) followed by one actor step through the critic, on a window of consecutive
steps of ``K`` environments (``cavshield.planner.buffer.SequenceBatch``), the first ``burn_in`` steps only
warming up the recurrent state.
"""

from __future__ import annotations

from typing import Any

from cavshield.planner.losses import (
    action_values,
    action_vectors,
    actor_action_vector,
    greedy_cross_entropy,
    loss_weights,
    masked_mean,
    n_step_targets,
    policy_entropy,
    soft_update,
    task_end_flags,
    td_target,
)
from cavshield.planner.prior import prior_logit_bias, prior_proposals


class Learner:
    """Actor, critic, their targets and optimisers; ``update`` is one gradient step on a minibatch."""

    def __init__(self, args: Any, obs_size: int) -> None:
        import torch

        from cavshield.planner.networks import CentralisedCritic, RecurrentActor

        self.args = args
        self.actor = RecurrentActor(obs_size, args.hidden_size)
        per_action = args.critic_head == "per-action"
        self.critic = CentralisedCritic(obs_size, args.hidden_size, per_action)
        self.target_actor = RecurrentActor(obs_size, args.hidden_size)
        self.target_critic = CentralisedCritic(obs_size, args.hidden_size, per_action)
        self.target_actor.load_state_dict(self.actor.state_dict())
        self.target_critic.load_state_dict(self.critic.state_dict())
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=args.learning_rate)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=args.learning_rate)
        self.updates = 0
        self.reward_offset = 0.0
        """Baseline subtracted from every training reward (``Args.reward_centering``)."""

    def update(self, batch, change_margin: float | None = None) -> dict[str, float]:
        """One critic and one actor step on a :class:`cavshield.planner.buffer.SequenceBatch`; returns the losses.

        ``change_margin``: κ of this step's greedy actor targets (None: ``args.change_margin``; ``inf``
        during ``Args.prior_warmup``, so the actor imitates the prior)."""
        import torch

        from cavshield.planner.networks import pad_proposal

        args = self.args
        features = torch.from_numpy(batch.features)
        mask = torch.from_numpy(batch.mask)
        start = torch.from_numpy(batch.start).clone()
        start[0] = True  # the window begins from a zero state
        prev_action = torch.from_numpy(batch.prev_action)
        reward = torch.from_numpy(batch.reward) - self.reward_offset
        terminated, truncated = task_end_flags(
            torch.from_numpy(batch.terminated), torch.from_numpy(batch.truncated), args.time_feature
        )
        stored = batch.proposed if args.critic_action == "proposed" else batch.executed
        stored_action = action_vectors(torch.from_numpy(stored))
        length = features.shape[0]
        weights = loss_weights(mask, length, args.burn_in, truncated, terminated)
        prior_action = prior_proposals(args, batch.features) if args.policy_prior != "none" else None
        bias = prior_logit_bias(args, batch.features, prior_action)  # the residual policy's term (Args.prior_bonus)
        bias = None if bias is None else torch.from_numpy(bias)

        # ---- critic: Bellman loss against the target networks ------------------------------------------
        with torch.no_grad():
            if args.target_action == "stored":  # SARSA: the action the buffer holds for the next step
                next_action = stored_action
            else:
                next_logits, _ = self.target_actor(features, prev_action, start)
                if bias is not None:
                    next_logits = next_logits + bias
                next_action = pad_proposal(torch.nn.functional.one_hot(next_logits.argmax(-1), 3).float())
            t_hidden, t_embed, _ = self.target_critic.recurrent(features, mask, start)
            next_q = self.target_critic.head(t_hidden, t_embed, next_action, next_action, mask)
            if args.n_step == 1:
                target = td_target(reward[:-1], terminated[:-1], next_q[1:], args.gamma)
            else:
                target, usable = n_step_targets(
                    reward[:-1], terminated[:-1], truncated[:-1], next_q[1:], args.gamma, args.n_step
                )
        if args.n_step > 1:  # a step whose n-step return hits a time limit has no valid target
            weights = weights * usable.unsqueeze(-1).to(weights.dtype)
        hidden, embed, _ = self.critic.recurrent(features, mask, start)
        q = self.critic.head(hidden, embed, stored_action, stored_action, mask)
        critic_loss = masked_mean((q[:-1] - target) ** 2, weights)
        self.critic_optimizer.zero_grad()
        critic_loss.backward()
        torch.nn.utils.clip_grad_norm_(self.critic.parameters(), args.max_grad_norm)
        self.critic_optimizer.step()

        # ---- actor: through the critic with a Gumbel-softmax action, others' actions from the buffer -----
        raw_logits, _ = self.actor(features, prev_action, start)
        logits = raw_logits if bias is None else raw_logits + bias
        actor_weights = weights  # same steps as the critic: after burn-in, valid agent, not truncated
        if args.actor_update == "greedy":
            with torch.no_grad():
                q_each = action_values(self.critic, hidden, embed, stored_action, mask)
            reference = None
            if args.policy_prior != "none":
                reference = torch.from_numpy(prior_action[:-1])
            margin = args.change_margin if change_margin is None else change_margin
            actor_loss = masked_mean(greedy_cross_entropy(logits[:-1], q_each[:-1], margin, reference), actor_weights)
        else:
            own_action = pad_proposal(actor_action_vector(logits, args.actor_update, args.gumbel_temperature))
            q_pi = self.critic.head(hidden.detach(), embed.detach(), own_action, stored_action, mask)
            actor_loss = -masked_mean(q_pi[:-1], actor_weights)
        if args.actor_entropy > 0:
            actor_loss = actor_loss - args.actor_entropy * masked_mean(policy_entropy(logits[:-1]), actor_weights)
        actor_loss = actor_loss + args.actor_logit_penalty * masked_mean((raw_logits[:-1] ** 2).mean(-1), actor_weights)
        self.actor_optimizer.zero_grad()
        actor_loss.backward()
        torch.nn.utils.clip_grad_norm_(self.actor.parameters(), args.max_grad_norm)
        self.actor_optimizer.step()
        self.critic_optimizer.zero_grad()  # the actor loss also reached the critic head; discard that

        self.updates += 1
        if self.updates % args.target_update_frequency == 0:
            soft_update(self.target_actor, self.actor, args.tau)
            soft_update(self.target_critic, self.critic, args.tau)
        return {
            "losses/critic_loss": float(critic_loss.detach()),
            "losses/actor_loss": float(actor_loss.detach()),
            "losses/q_values": float(masked_mean(q[:-1].detach(), weights)),
        }

    def state_dict(self) -> dict:
        """Weights and optimiser states."""
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "target_actor": self.target_actor.state_dict(),
            "target_critic": self.target_critic.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "updates": self.updates,
            "reward_offset": self.reward_offset,
        }

    def load_state_dict(self, state: dict) -> None:
        """Inverse of :meth:`state_dict`."""
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.target_actor.load_state_dict(state["target_actor"])
        self.target_critic.load_state_dict(state["target_critic"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.updates = int(state["updates"])
        self.reward_offset = float(state.get("reward_offset", 0.0))


def windows_per_batch(batch_size: int, n_agents: int) -> int:
    """Windows (environments) sampled per minibatch so that it holds >= ``batch_size`` agent sequences.

    Algorithm 1 samples a minibatch of K transitions *for each agent*; with parameter sharing one
    window of one environment yields a sequence for each of its C CAVs, so ⌈K / C⌉ windows suffice.

    >>> windows_per_batch(64, 18)
    4
    """
    return max(1, -(-batch_size // max(1, n_agents)))


def reward_baseline(buffer) -> float:
    """Mean stored per-CAV training reward over the valid agent slots of the filled rows."""
    rewards = buffer.data["reward"][: buffer.size]
    mask = buffer.data["mask"][: buffer.size]
    return float(rewards[mask].mean()) if mask.any() else 0.0
