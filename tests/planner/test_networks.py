"""Shapes, masks, permutation invariance and recurrent-state resets of cavshield.planner.networks."""

import pytest
import torch

from cavshield.planner.networks import (
    NUM_EXECUTABLE,
    CentralisedCritic,
    RecurrentActor,
    mask_hidden,
    masked_mean_of_others,
    one_hot_or_zero,
    pad_proposal,
    unroll_lstm,
)

F, H = 5, 16


def _inputs(T=4, B=3, C=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    features = torch.randn(T, B, C, F, generator=g)
    mask = torch.rand(T, B, C, generator=g) > 0.3
    start = torch.zeros(T, B, dtype=torch.bool)
    prev = torch.randint(-1, 4, (T, B, C), generator=g)
    action = one_hot_or_zero(torch.randint(0, 4, (T, B, C), generator=g), NUM_EXECUTABLE)
    return features, mask, start, prev, action


@pytest.mark.parametrize("C", [0, 1, 4, 30])
def test_shapes_for_any_number_of_cavs(C):
    """Actor logits are (T, B, C, 3) and critic values (T, B, C) for 0, 1, 4 and 30 CAVs (parameter sharing)."""
    torch.manual_seed(0)
    actor, critic = RecurrentActor(F, H), CentralisedCritic(F, H)
    features, mask, start, prev, action = _inputs(C=C)
    logits, (h, c) = actor(features, prev, start)
    assert logits.shape == (4, 3, C, 3) and h.shape == (3, C, H) and c.shape == (3, C, H)
    assert critic(features, mask, start, action).shape == (4, 3, C)


def test_masked_mean_of_others_matches_loop():
    """The O(C) pooled mean equals the explicit mean over the other valid agents (0 when none)."""
    values = torch.randn(2, 5, 3)
    mask = torch.tensor([[True, False, True, True, False], [False, False, True, False, False]])
    out = masked_mean_of_others(values, mask)
    for b in range(2):
        for i in range(5):
            others = [values[b, j] for j in range(5) if j != i and mask[b, j]]
            expected = torch.stack(others).mean(0) if others else torch.zeros(3)
            assert torch.allclose(out[b, i], expected, atol=1e-6)


def test_critic_is_permutation_equivariant_and_ignores_masked_agents():
    """Permuting the CAV slots permutes Q; changing a masked-out agent's inputs leaves valid agents' Q unchanged."""
    torch.manual_seed(1)
    critic = CentralisedCritic(F, H)
    features, mask, start, _, action = _inputs()
    q = critic(features, mask, start, action)
    perm = torch.tensor([2, 0, 3, 1])
    q_perm = critic(features[:, :, perm], mask[:, :, perm], start, action[:, :, perm])
    assert torch.allclose(q_perm, q[:, :, perm], atol=1e-5)
    mask = mask.clone()
    mask[:, :, 1] = False
    q1 = critic(features, mask, start, action)
    features2, action2 = features.clone(), action.clone()
    features2[:, :, 1] += 100.0
    action2[:, :, 1] = torch.tensor([0.0, 0.0, 0.0, 1.0])
    q2 = critic(features2, mask, start, action2)
    assert torch.allclose(q1[:, :, [0, 2, 3]], q2[:, :, [0, 2, 3]], atol=1e-5)


def test_critic_sees_other_agents():
    """Centralised: agent 0's Q changes when only agent 1's observation changes (both valid)."""
    torch.manual_seed(2)
    critic = CentralisedCritic(F, H)
    features, _, start, _, action = _inputs()
    mask = torch.ones(features.shape[:3], dtype=torch.bool)
    q1 = critic(features, mask, start, action)
    features2 = features.clone()
    features2[:, :, 1] += 3.0
    assert not torch.allclose(q1[:, :, 0], critic(features2, mask, start, action)[:, :, 0])


def test_mask_hidden_is_one_minus_done_times_h():
    """mask_hidden(h, start) = (1 - start) * h."""
    h = torch.randn(3, 2, 4)
    start = torch.tensor([[True, False], [False, False], [False, True]])
    assert torch.equal(mask_hidden(h, start), (1.0 - start.float()).unsqueeze(-1) * h)


@pytest.mark.parametrize("seed", range(4))
def test_unroll_lstm_equals_masking_every_step(seed):
    """unroll_lstm skips the state masks at steps without a reset; bit for bit the loop that applies
    h, c <- (1 - start_t) h, (1 - start_t) c before every LSTMCell step (starts at random steps and envs)."""
    g = torch.Generator().manual_seed(seed)
    T, B, C = 7, 3, 4
    cell = torch.nn.LSTMCell(H, H)
    x = torch.randn(T, B, C, H, generator=g)
    start = torch.rand(T, B, generator=g) < 0.2
    state = (torch.randn(B, C, H, generator=g), torch.randn(B, C, H, generator=g))
    hidden, (h_end, c_end) = unroll_lstm(cell, x, start, state)
    h, c = state
    for t in range(T):
        keep = (1.0 - start[t].float())[:, None, None]
        h, c = cell(x[t].reshape(B * C, H), ((keep * h).reshape(B * C, H), (keep * c).reshape(B * C, H)))
        h, c = h.reshape(B, C, H), c.reshape(B, C, H)
        assert torch.equal(hidden[t], h)
    assert torch.equal(h_end, h) and torch.equal(c_end, c)


@pytest.mark.parametrize("network", ["actor", "critic"])
def test_state_reset_at_episode_start(network):
    """After a start flag at t=2 the outputs equal those of a fresh run from t=2 (no leakage across episodes)."""
    torch.manual_seed(3)
    features, mask, start, prev, action = _inputs(T=5)
    start = start.clone()
    start[2, 1] = True  # env 1 starts a new episode at t = 2
    if network == "actor":
        net = RecurrentActor(F, H)
        full = net(features, prev, start)[0]
        fresh = net(features[2:], prev[2:], start[2:])[0]
    else:
        net = CentralisedCritic(F, H)
        full = net(features, mask, start, action)
        fresh = net(features[2:], mask[2:], start[2:], action[2:])
    assert torch.allclose(full[2:, 1], fresh[:, 1], atol=1e-6)
    assert not torch.allclose(full[2:, 0], fresh[:, 0], atol=1e-6)  # env 0 carries its history


def test_actor_gradient_flows_through_critic_action():
    """∂Q/∂a^i is non-zero, so the actor can be trained through the critic."""
    torch.manual_seed(4)
    critic = CentralisedCritic(F, H)
    features, mask, start, _, action = _inputs()
    own = pad_proposal(torch.softmax(torch.randn(4, 3, 4, 3), -1)).requires_grad_(True)
    hidden, embed, _ = critic.recurrent(features, mask, start)
    critic.head(hidden, embed, own, action, mask).sum().backward()
    assert own.grad is not None and own.grad[..., :3].abs().sum() > 0


def test_wrong_observation_size_raises():
    """Feeding F+1 features names the mismatch."""
    actor = RecurrentActor(F, H)
    features, _, start, prev, _ = _inputs()
    with pytest.raises(ValueError, match="features"):
        actor(torch.randn(4, 3, 4, F + 1), prev, start)


def test_per_action_head_is_linear_in_the_action():
    """With ``per_action_head`` Q(o, u) = <Q(o, ·), u>: a one-hot u picks one value, a mixture mixes them."""
    torch.manual_seed(1)
    critic = CentralisedCritic(F, H, per_action_head=True)
    features, mask, start, _, action = _inputs()
    hidden, embed, _ = critic.recurrent(features, mask, start)
    per_action = [
        critic.head(hidden, embed, one_hot_or_zero(torch.full(mask.shape, a), NUM_EXECUTABLE), action, mask)
        for a in range(NUM_EXECUTABLE)
    ]
    mix = torch.tensor([0.1, 0.2, 0.3, 0.4])
    mixed = critic.head(hidden, embed, mix.expand(*mask.shape, NUM_EXECUTABLE), action, mask)
    assert torch.allclose(mixed, sum(w * q for w, q in zip(mix, per_action)), atol=1e-6)
    assert not torch.allclose(per_action[0], per_action[1])
