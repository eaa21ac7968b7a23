"""The learner's loss terms and target-network rule, as pure tensor functions (imported by the tests).

Shapes: a window of ``T`` consecutive decision steps of ``K`` environments with ``C`` CAV slots; actions are
the proposable behaviours A = {KL, CL, CR} (3) or the executable ones A ∪ {ES} (4,
``cavshield.planner.networks``).

- Bellman target ``y = r + γ (1 - terminated) Q'(o', π'(o'))`` (:func:`td_target`) and its n-step form
  (:func:`n_step_targets`).
- Target networks ``θ' ← τ θ + (1 - τ) θ'`` (:func:`soft_update`).
- Actor objectives: ``-Q(o, u)`` with u a straight-through Gumbel-softmax sample or the probabilities
  π(·|o) (:func:`actor_action_vector`), or the cross-entropy towards the critic's best action kept at a
  reference action within a margin κ (:func:`greedy_cross_entropy`); entropy H(π) (:func:`policy_entropy`).
- Masks: which steps of a window carry a loss (:func:`loss_weights`, :func:`task_end_flags`).
"""

from __future__ import annotations


def td_target(reward, terminated, next_q, gamma: float):
    """Bellman target ``y = r + γ (1 - terminated) Q'(o', π'(o'))`` (no bootstrap after a collision).

    Args:
        reward: ``(..., C)`` per-agent step reward, or ``(...)`` shared by all agents.
        terminated: ``(...)`` bool, the step ended the episode by a collision.
        next_q: ``(..., C)`` target critic at the next observation with the target actor's actions.
        gamma: discount factor.

    Returns:
        ``(..., C)`` targets.
    """
    not_done = 1.0 - terminated.to(next_q.dtype)
    if reward.dim() < next_q.dim():
        reward = reward.unsqueeze(-1)
    return reward + gamma * (not_done.unsqueeze(-1) * next_q)


def n_step_targets(reward, terminated, truncated, next_q, gamma: float, n: int):
    """n-step Bellman targets along a window (as R2D2, Kapturowski et al. 2019, with recurrent replay):
    ``y_t = Σ_{k<m} γ^k r_{t+k} + γ^m Q'(o_{t+m}, π'(o_{t+m}))`` with m = n, or fewer steps where the
    window or the episode ends first: a terminal step ends the sum without a bootstrap, a truncated one
    (time limit, not terminal) leaves the step without a valid target.

    Args:
        reward: ``(T, K, C)`` reward of transition t (per agent); terminated, truncated: ``(T, K)`` bool.
        next_q: ``(T, K, C)`` target critic at o_{t+1} with the target actor's actions.
        gamma: discount; n: steps, >= 1 (n = 1 is :func:`td_target`).

    Returns:
        ``(targets (T, K, C), usable (T, K) bool)``.
    """
    import torch

    length = reward.shape[0]
    target = torch.zeros_like(next_q)
    usable = torch.ones(terminated.shape, dtype=torch.bool)
    alive = torch.ones(terminated.shape, dtype=torch.bool)  # the sum from t has not ended yet
    for k in range(n):
        count = length - k  # steps t whose (t + k) lies inside the window
        if count <= 0:
            break
        live = alive[:count]
        target[:count] += reward[k:] * live.unsqueeze(-1) * (gamma**k)
        term, trunc = terminated[k:], truncated[k:]
        last = torch.zeros(count, dtype=torch.bool)
        last[-1] = True  # t + k is the window's last transition
        last = last.unsqueeze(-1) | (k == n - 1)
        bootstrap = live & ~term & ~trunc & last
        target[:count] += next_q[k:] * bootstrap.unsqueeze(-1) * (gamma ** (k + 1))
        usable[:count] &= ~(live & trunc & ~term)
        alive[:count] = live & ~term & ~trunc & ~last
    return target, usable


def soft_update(target, online, tau: float) -> None:
    """``θ' ← τ θ + (1 - τ) θ'`` in place for every parameter and buffer (τ = 1: hard copy)."""
    import torch

    with torch.no_grad():
        for t_param, param in zip(target.parameters(), online.parameters()):
            t_param.mul_(1.0 - tau).add_(param, alpha=tau)
        for t_buf, buf in zip(target.buffers(), online.buffers()):
            t_buf.copy_(buf)


def gumbel_softmax_action(logits, temperature: float):
    """Straight-through Gumbel-softmax sample: a one-hot forward value with the relaxed gradient."""
    import torch.nn.functional as F

    return F.gumbel_softmax(logits, tau=temperature, hard=True, dim=-1)


def actor_action_vector(logits, mode: str, temperature: float):
    """Agent i's action vector ``(..., 3)`` in the actor loss: a relaxation of the discrete action.

    ``gumbel``: a straight-through Gumbel-softmax sample (MADDPG for discrete actions). ``expected``: the
    probabilities π(·|o) themselves; with a critic that is linear in the action (``critic_head =
    per-action``) Q(o, π) = Σ_a π(a|o) Q(o, a) is then the exact expected value of the policy, and its
    gradient w.r.t. the logits is π(a) (Q(o, a) - Σ_b π(b) Q(o, b)) with no sampling noise.
    """
    import torch

    if mode == "expected":
        return torch.softmax(logits, dim=-1)
    return gumbel_softmax_action(logits, temperature)


def action_values(critic, hidden, embed, others_action, mask):
    """Q(o, a) ``(..., C, 3)`` of each proposable action a ∈ {KL, CL, CR} for agent i, the others' fixed.

    A ``per_action_head`` critic gives all of them from one head evaluation (``<Q(o, ·), onehot(a)>`` is the
    a-th entry: the other terms are exact zeros); any other head is evaluated once per action."""
    import torch

    from cavshield.planner.networks import NUM_EXECUTABLE, NUM_PROPOSABLE, one_hot_or_zero

    if getattr(critic, "per_action_head", False):
        return critic.action_head(hidden, embed, others_action, mask)[..., :NUM_PROPOSABLE]
    shape = mask.shape
    return torch.stack(
        [
            critic.head(hidden, embed, one_hot_or_zero(torch.full(shape, a), NUM_EXECUTABLE), others_action, mask)
            for a in range(NUM_PROPOSABLE)
        ],
        dim=-1,
    )


def greedy_cross_entropy(logits, q_each, change_margin: float = 0.0, reference=None):
    """-log π(a*|o) with a* = argmax_a Q(o, a) (``(...)``): the actor imitates the critic's greedy action.

    With ``change_margin`` κ > 0, a* is the critic's best action only where it beats the reference action
    by more than κ, the reference action otherwise (``Args.change_margin``). The reference is KL, or
    ``reference`` ``(...)`` int64 where given (``Args.policy_prior``: the prior's action).

    Unlike -Σ_a π(a) Q(o, a), whose gradient π(a) (Q(a) - V) vanishes once the softmax has saturated on one
    action, this gradient π - onehot(a*) stays O(1) until π agrees with the critic (policy iteration with
    the critic as the evaluator; the greedy target of the Bellman update uses the same argmax).
    """
    import torch

    target = q_each.argmax(-1)
    reference = torch.zeros_like(target) if reference is None else reference
    best = q_each.gather(-1, target.unsqueeze(-1)).squeeze(-1)
    baseline = q_each.gather(-1, reference.unsqueeze(-1)).squeeze(-1)
    target = torch.where(best <= baseline + change_margin, reference, target)
    return torch.nn.functional.cross_entropy(
        logits.reshape(-1, logits.shape[-1]), target.reshape(-1), reduction="none"
    ).reshape(target.shape)


def policy_entropy(logits):
    """H(π(·|o)) = -Σ_a π(a) log π(a) [nats] of the softmax policy, ``(...)``.

    >>> import math, torch
    >>> round(float(policy_entropy(torch.zeros(3))), 6) == round(math.log(3), 6)
    True
    """
    import torch

    log_p = torch.log_softmax(logits, dim=-1)
    return -(log_p.exp() * log_p).sum(-1)


def task_end_flags(terminated, truncated, time_feature: bool):
    """``(terminated, truncated)`` as the Bellman update uses them: with ``Args.time_feature`` the time limit
    ends the task (the step is terminal: target r, no bootstrap, and it is trained on), otherwise a
    truncated step is masked out of the loss (:func:`loss_weights`) and only a collision is terminal.

    >>> import torch
    >>> [t.tolist() for t in task_end_flags(torch.tensor([True, False, False]), torch.tensor([False, True, False]), True)]
    [[True, True, False], [False, False, False]]
    """
    import torch

    if time_feature:
        return terminated | truncated, torch.zeros_like(truncated)
    return terminated, truncated


def loss_weights(mask, length: int, burn_in: int, truncated, terminated):
    """Weights ``(L-1, K, C)`` of the per-agent TD errors of a window of ``L`` steps.

    A step t contributes iff t >= ``burn_in`` (burn-in steps only warm up the LSTM), the agent slot is
    valid at t, and, unless the step terminated, also at t+1 (its bootstrap needs it), and the step is
    not truncated (its successor row belongs to the next episode, so Q'(o') would use the wrong o').
    """
    import torch

    steps = torch.arange(length - 1).view(-1, 1, 1)
    after_burn_in = steps >= burn_in
    valid_now = mask[:-1]
    valid_next = mask[1:] | terminated[:-1].unsqueeze(-1)
    keep = after_burn_in & valid_now & valid_next & ~truncated[:-1].unsqueeze(-1)
    return keep.to(torch.float32)


def masked_mean(values, weights):
    """``sum(w v) / max(1, sum(w))``."""
    return (values * weights).sum() / weights.sum().clamp(min=1.0)


def action_vectors(codes):
    """One-hot ``(..., 4)`` of executable action codes (0..3; negative → zeros)."""
    from cavshield.planner.networks import NUM_EXECUTABLE, one_hot_or_zero

    return one_hot_or_zero(codes, NUM_EXECUTABLE)
