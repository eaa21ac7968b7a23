"""The learner's pure math (cavshield.planner.losses, learner, rewards): TD and n-step targets against closed
forms and loop references, schedules, soft updates, loss masks, the actor updates' gradients, rewards."""

import copy

import numpy as np
import pytest
import torch

from cavshield.planner.exploration import linear_schedule
from cavshield.planner.losses import gumbel_softmax_action, loss_weights, soft_update, td_target


def test_td_target_closed_form():
    """y = r + γ (1 - terminated) Q': 1 + 0.9·2 = 2.8 when running, 1 after a collision."""
    r = torch.tensor([1.0, 1.0])
    term = torch.tensor([False, True])
    next_q = torch.tensor([[2.0, 2.0], [2.0, 5.0]])
    assert torch.allclose(td_target(r, term, next_q, 0.9), torch.tensor([[2.8, 2.8], [1.0, 1.0]]))


def test_td_target_per_agent_rewards():
    """Per-agent rewards (..., C) are used as given: [1, 3] + 0.9·[2, 2] = [2.8, 4.8]."""
    y = td_target(torch.tensor([[1.0, 3.0]]), torch.tensor([False]), torch.tensor([[2.0, 2.0]]), 0.9)
    assert torch.allclose(y, torch.tensor([[2.8, 4.8]]))


def test_agent_rewards_mix_global_and_own_terms():
    """λ = 0.5 mixes r = 4 with w·v_i + c_i = 0.1·20 + 1 (a CAV changing lane) → 3.5; λ = 0 shares r."""
    from types import SimpleNamespace

    from cavshield.planner.rewards import agent_rewards

    state = SimpleNamespace(speed=np.array([[20.0, 10.0, 30.0]]), accel=np.zeros((1, 3)))
    env = SimpleNamespace(state=state, reward_weight=0.1)
    executed = np.array([[1, 0]])  # CAV 0 changes left (comfort 1), CAV 1 keeps lane smoothly (3)
    mixed = agent_rewards(np.array([4.0]), env, executed, 0.5)
    assert np.allclose(mixed, [[0.5 * 4 + 0.5 * (2 + 1), 0.5 * 4 + 0.5 * (1 + 3)]])
    assert np.allclose(agent_rewards(np.array([4.0]), env, executed, 0.0), [[4.0, 4.0]])


def test_linear_schedule():
    """ε goes 1 → 0.05 linearly over 100 steps (0.525 halfway) and stays at 0.05."""
    assert linear_schedule(1.0, 0.05, 100, 0) == 1.0
    assert linear_schedule(1.0, 0.05, 100, 50) == pytest.approx(0.525)
    assert linear_schedule(1.0, 0.05, 100, 500) == 0.05


def test_soft_update_rule():
    """θ' ← τθ + (1-τ)θ': τ = 0.5 averages, τ = 1 copies."""
    online, target = torch.nn.Linear(2, 2), torch.nn.Linear(2, 2)
    before = copy.deepcopy(target.state_dict())
    soft_update(target, online, 0.5)
    assert torch.allclose(target.weight, 0.5 * online.weight + 0.5 * before["weight"])
    soft_update(target, online, 1.0)
    assert torch.equal(target.weight, online.weight)


def test_loss_weights_mask_burn_in_truncation_and_absent_agents():
    """Steps before burn-in, truncated steps and absent agents get weight 0; a terminated step needs no successor."""
    L, K, C = 5, 1, 2
    mask = torch.ones(L, K, C, dtype=torch.bool)
    mask[3, 0, 1] = False  # agent 1 absent at t = 3 → its steps t = 2 (no successor) and 3 are dropped
    truncated = torch.zeros(L, K, dtype=torch.bool)
    truncated[1, 0] = True
    terminated = torch.zeros(L, K, dtype=torch.bool)
    w = loss_weights(mask, L, 1, truncated, terminated)
    assert w.shape == (4, 1, 2)
    assert w[:, 0, 0].tolist() == [0.0, 0.0, 1.0, 1.0]  # t=0 burn-in, t=1 truncated
    assert w[:, 0, 1].tolist() == [0.0, 0.0, 0.0, 0.0]
    terminated[2, 0] = True
    assert loss_weights(mask, L, 1, truncated, terminated)[2, 0, 1] == 1.0


def test_gumbel_softmax_is_one_hot_with_gradient():
    """The straight-through sample is one-hot in the forward pass and passes a gradient to the logits."""
    logits = torch.randn(6, 3, requires_grad=True)
    sample = gumbel_softmax_action(logits, 1.0)
    assert torch.all(sample.sum(-1) == 1) and set(sample.detach().unique().tolist()) <= {0.0, 1.0}
    (sample * torch.tensor([1.0, 2.0, 3.0])).sum().backward()
    assert logits.grad is not None and logits.grad.abs().sum() > 0


def test_expected_actor_update_has_the_closed_form_policy_gradient():
    """-Σ_a π(a) Q(a) through ``actor_action_vector('expected')``: ∂/∂logit_a = -π(a) (Q(a) - Σ_b π(b) Q(b))."""
    from cavshield.planner.losses import actor_action_vector, policy_entropy

    logits = torch.tensor([0.3, -1.0, 0.5], requires_grad=True)
    q = torch.tensor([1.0, 2.0, -0.5])
    loss = -(actor_action_vector(logits, "expected", 1.0) * q).sum()
    loss.backward()
    p = torch.softmax(logits.detach(), -1)
    assert torch.allclose(logits.grad, -p * (q - (p * q).sum()), atol=1e-6)
    uniform = policy_entropy(torch.zeros(2, 3))
    assert torch.allclose(uniform, torch.full((2,), float(np.log(3))))
    assert float(policy_entropy(torch.tensor([50.0, 0.0, 0.0]))) < 1e-12


def test_greedy_actor_loss_is_cross_entropy_to_the_critics_argmax():
    """-log π(argmax Q): its gradient w.r.t. the logits is softmax - onehot(a*), even when π is saturated."""
    from cavshield.planner.losses import greedy_cross_entropy

    logits = torch.tensor([[8.0, -4.0, -4.0], [0.0, 0.0, 1.0]], requires_grad=True)
    q = torch.tensor([[0.1, 0.3, 0.2], [5.0, 1.0, 1.0]])
    greedy_cross_entropy(logits, q).sum().backward()
    expected = torch.softmax(logits.detach(), -1) - torch.nn.functional.one_hot(torch.tensor([1, 0]), 3)
    assert torch.allclose(logits.grad, expected, atol=1e-6)
    assert float(logits.grad[0, 1]) < -0.99  # saturated on KL, pulled firmly towards the critic's CL
    # with a change margin κ the target is a change only where it beats KL by more than κ
    q = torch.tensor([[0.0, 0.1, 0.05], [0.0, 0.05, 0.3]])
    flat = torch.zeros(2, 3)
    ce = greedy_cross_entropy(flat, q, change_margin=0.2)  # row 0: KL (0.1 ≤ 0.2), row 1: CR (0.3 > 0.2)
    assert torch.allclose(ce, torch.full((2,), float(np.log(3))))
    logits = torch.tensor([[5.0, 0.0, 0.0], [0.0, 0.0, 5.0]])
    assert torch.all(greedy_cross_entropy(logits, q, change_margin=0.2) < 0.02)
    assert float(greedy_cross_entropy(logits, q, change_margin=0.0)[0]) > 4.0  # κ = 0: row 0's target is CL


@pytest.mark.parametrize("per_action", [True, False])
def test_action_values_score_each_proposable_action(per_action):
    """action_values(...)[..., a] equals the critic head evaluated at the one-hot of a, bit for bit (the
    per-action head's single evaluation included)."""
    from cavshield.planner.losses import action_values
    from cavshield.planner.networks import CentralisedCritic, one_hot_or_zero

    torch.manual_seed(0)
    critic = CentralisedCritic(5, 8, per_action_head=per_action)
    features, mask = torch.randn(3, 2, 4, 5), torch.ones(3, 2, 4, dtype=torch.bool)
    start = torch.zeros(3, 2, dtype=torch.bool)
    hidden, embed, _ = critic.recurrent(features, mask, start)
    others = one_hot_or_zero(torch.randint(0, 4, (3, 2, 4)), 4)
    values = action_values(critic, hidden, embed, others, mask)
    assert values.shape == (3, 2, 4, 3)
    for a in range(3):
        own = one_hot_or_zero(torch.full((3, 2, 4), a), 4)
        assert torch.equal(values[..., a], critic.head(hidden, embed, own, others, mask))


def _random_traffic(seed: int):
    """A freeway state with random behaviours and accelerations, some vehicles next to the ring's seam."""
    from cavshield.env.scenarios.freeway import FreewayConfig, initial_state

    rng = np.random.default_rng(seed)
    state = initial_state(FreewayConfig(n_vehicles=12, cav_ratio=0.5, density=0.3), 3, rng)
    s = state.s.copy()
    s[:, :2] = np.stack([rng.uniform(0, 5, 3), state.road_length - rng.uniform(0, 5, 3)], axis=1)
    valid = state.valid.copy()
    valid[0, 7] = False
    return state.__class__(
        **{
            **state.__dict__,
            "s": s,
            "valid": valid,
            "speed": rng.uniform(0, 32, state.shape),
            "accel": rng.uniform(-4, 4, state.shape),
            "behaviour": rng.integers(0, 4, state.shape),
        }
    )


@pytest.mark.parametrize("seed", range(5))
def test_follower_speed_gains_equal_a_loop_over_pairs(seed):
    """w Σ a_j · 1 s over vehicles within 40 m behind (any lane, across the ring's seam), pair by pair."""
    from cavshield.planner.rewards import follower_speed_gains

    state = _random_traffic(seed)
    got = follower_speed_gains(state, 6, 0.5, 40.0)
    expected = np.zeros((3, 6))
    for b in range(3):
        length = float(state.road_length[b])
        for i in range(6):
            for j in range(12):
                gap = (state.s[b, i] - state.s[b, j]) % length
                if j != i and state.valid[b, j] and 0 < gap <= 40.0:
                    expected[b, i] += 0.5 * state.accel[b, j]
    assert np.allclose(got, expected)
    assert (follower_speed_gains(state, 6, 0.5, 1000.0) != 0).any()


def test_agent_rewards_politeness_charges_the_followers_braking():
    """p = 2: CAV 0 at s = 100 gets its own w v + c plus 2 w a of the vehicle 20 m behind it (not of the one ahead)."""
    from types import SimpleNamespace

    from cavshield.planner.rewards import agent_rewards

    state = SimpleNamespace(
        s=np.array([[100.0, 80.0, 130.0]]),
        speed=np.array([[20.0, 15.0, 10.0]]),
        accel=np.array([[0.0, -3.0, 1.0]]),
        valid=np.ones((1, 3), dtype=bool),
        road_length=np.array([1000.0]),
    )
    env = SimpleNamespace(state=state, reward_weight=0.1)
    executed = np.array([[0]])
    polite = agent_rewards(np.array([4.0]), env, executed, 1.0, politeness=2.0, politeness_range=50.0)
    # own 0.1·20 + 3 (KL, |a| < Θ); the follower 20 m behind brakes at 3 m/s²: 2 · 0.1 · (-3)
    assert np.allclose(polite, [[2.0 + 3.0 - 0.6]])
    assert np.allclose(agent_rewards(np.array([4.0]), env, executed, 1.0), [[5.0]])


def _n_step_reference(reward, terminated, truncated, next_q, gamma, n):
    """Plain loops: sum up to n rewards, stop at the episode's end or the window's, bootstrap if still running."""
    length, batch, agents = reward.shape
    target = np.zeros((length, batch, agents))
    usable = np.ones((length, batch), dtype=bool)
    for t in range(length):
        for b in range(batch):
            total, k = 0.0, 0
            while True:
                total = total + gamma**k * reward[t + k, b]
                if terminated[t + k, b]:
                    break
                if truncated[t + k, b]:
                    usable[t, b] = False
                    break
                if k == n - 1 or t + k == length - 1:
                    total = total + gamma ** (k + 1) * next_q[t + k, b]
                    break
                k += 1
            target[t, b] = total
    return target, usable


@pytest.mark.parametrize("seed,n", [(0, 1), (1, 3), (2, 5), (3, 12)])
def test_n_step_targets_equal_a_loop_reference(seed, n):
    """Random rewards, collisions and time limits in 11-step windows: the vectorised targets equal plain loops;
    n = 1 is td_target with the truncated steps unusable."""
    from cavshield.planner.losses import n_step_targets

    rng = np.random.default_rng(seed)
    reward = rng.normal(size=(11, 6, 3))
    terminated = rng.random((11, 6)) < 0.1
    truncated = (rng.random((11, 6)) < 0.1) & ~terminated
    next_q = rng.normal(size=(11, 6, 3))
    got, usable = n_step_targets(*(torch.from_numpy(x) for x in (reward, terminated, truncated, next_q)), 0.9, n)
    want, want_usable = _n_step_reference(reward, terminated, truncated, next_q, 0.9, n)
    assert np.allclose(got.numpy(), want) and np.array_equal(usable.numpy(), want_usable)
    if n == 1:
        one = td_target(torch.from_numpy(reward), torch.from_numpy(terminated), torch.from_numpy(next_q), 0.9)
        assert np.array_equal(usable.numpy(), ~truncated)  # td_target's truncated steps are masked (loss_weights)
        assert torch.allclose(got[usable], one[usable])
