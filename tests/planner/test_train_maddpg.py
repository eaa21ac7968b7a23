"""Training (cavshield.planner.train_maddpg and its learner, losses, prior, rewards, selection): pure math,
target updates, checkpoints, exact resume and learning.

The training-loop tests run on ``fake_env.SlowLeaderEnv`` (a decision task with the BatchedEnv interface
whose optimum is known); ``test_env_integration.py`` runs the same loop on the real simulator.
"""

import copy
import dataclasses
import os

import numpy as np
import pytest
import torch

from cavshield.planner.checkpoint import CheckpointError, load_checkpoint, save_atomic
from cavshield.planner.evaluate import EvalConfig, evaluate
from cavshield.planner.exploration import linear_schedule
from cavshield.planner.learner import Learner
from cavshield.planner.losses import gumbel_softmax_action, loss_weights, soft_update, td_target
from cavshield.planner.train_maddpg import Args, main
from tests.planner.configs import tiny_args
from tests.planner.fake_env import FAST, factory

#: The plain learner these unit tests exercise on the 4-feature fixture env (whose observation is not the
#: freeway layout that the incentive features, the MOBIL prior and the guide decode): Algorithm 1 with the
#: Gumbel-softmax actor, one-step targets, no validation; each tuning option is switched on by its own test.
PLAIN_LEARNER = dict(
    learning_rate=0.01,
    actor_update="gumbel",
    critic_head="concat",
    critic_action="proposed",
    n_step=1,
    reward_weight=0.5,
    reward_mix=0.5,
    reward_politeness=0.0,
    reward_centering=False,
    incentive_features=False,
    time_feature=False,
    explore_guide=0.0,
    policy_prior="none",
    change_margin=0.0,
    prior_warmup=0.0,
    updates_per_train=1,
    eval_every=0,
    eval_episodes=16,
    selection="score",
)


def tiny(tmp_path, name="run", **overrides):
    """A configuration small enough for a unit test (seconds): the plain learner on :data:`configs.TINY`."""
    return tiny_args(
        tmp_path, name, **{"checkpoint_every": 10, "target_update_frequency": 7, **PLAIN_LEARNER, **overrides}
    )


#: The slow-leader learning runs (40 episodes over 8 envs): enough for the greedy policy to find the optimum.
OVERTAKE = dict(
    episodes=40,
    steps=10,
    num_envs=8,
    hidden_size=32,
    batch_size=64,
    sequence_length=8,
    burn_in=2,
    learning_starts=20,
    checkpoint_every=1000,
    seed=3,
    target_update_frequency=50,
)


def assert_learns_to_overtake(tmp_path, **options):
    """Train on the slow-leader task with :data:`OVERTAKE` and ``options``; the greedy policy reaches >= 95 % of
    the free-lane speed with no unsafe action."""
    args = tiny(tmp_path, **OVERTAKE, **options)
    main(args, factory())
    metrics = evaluate(EvalConfig(policy=args.out, episodes=16, steps=10, num_envs=8, seed=99), factory())
    # optimum: agents starting in lane 1 drive 20 m/s from step 1, those in lane 0 after their first change
    assert metrics["average_velocity_mps"] >= 0.95 * FAST
    assert metrics["unsafe_actions"] == 0


#: The prior / guide runs on the real simulator (``main(args)`` without a factory): greedy update, per-action
#: critic on executed actions, the incentive features, a change margin and the guide; 2 episodes, 10 vehicles.
PRIOR_RUN = dict(
    actor_update="greedy",
    critic_head="per-action",
    critic_action="executed",
    change_margin=0.5,
    explore_guide=0.5,
    incentive_features=True,
    n_vehicles=10,
    episodes=2,
)


def assert_prior_called_per_step_and_update(args, thresholds, threshold):
    """The prior ran once per step (the guide and the actor's prior bonus share it) and once per update (targets
    and bonus), always with ``threshold``."""
    main(args)
    updates = args.total_steps - args.learning_starts
    assert len(thresholds) == args.total_steps + updates
    assert set(thresholds) == {threshold}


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


def test_args_validation():
    """Unknown algorithm, burn-in ≥ window and non-int counts raise ValueError naming the field."""
    with pytest.raises(ValueError, match="algo"):
        Args(algo="dqn")
    with pytest.raises(ValueError, match="burn_in"):
        Args(sequence_length=4, burn_in=3)
    with pytest.raises(ValueError, match="episodes"):
        Args(episodes=2.5)


def test_target_networks_update_every_n_steps(tmp_path):
    """Targets stay fixed for target_update_frequency - 1 gradient steps and equal the online nets after the n-th."""
    torch.manual_seed(0)
    args = tiny(tmp_path, target_update_frequency=3)
    from cavshield.planner.buffer import SequenceReplayBuffer
    from tests.planner.fake_env import SlowLeaderEnv

    env = SlowLeaderEnv(4)
    obs = env.reset(seed=0)
    buf = SequenceReplayBuffer(1000, 4, 2, env.obs_size)
    rng = np.random.default_rng(0)
    for t in range(12):
        a = rng.integers(0, 3, (4, 2))
        nxt, r, term, trunc, info = env.step(a)
        buf.add(
            features=obs.features,
            mask=obs.mask,
            proposed=a,
            executed=info["executed_action"],
            changed=info["shield_changed"],
            prev_action=np.full((4, 2), -1),
            start=np.full(4, t == 0),
            reward=np.repeat(r[:, None], 2, axis=1),
            terminated=term,
            truncated=trunc,
            unsafe=info["unsafe"],
        )
        obs = nxt
    learner = Learner(args, env.obs_size)
    initial = copy.deepcopy(learner.target_critic.state_dict())
    for _ in range(2):
        learner.update(buf.sample(8, 6, rng))
    assert all(torch.equal(initial[k], v) for k, v in learner.target_critic.state_dict().items())
    learner.update(buf.sample(8, 6, rng))
    online = learner.critic.state_dict()
    assert all(torch.equal(online[k], v) for k, v in learner.target_critic.state_dict().items())
    assert all(torch.equal(learner.actor.state_dict()[k], v) for k, v in learner.target_actor.state_dict().items())


def test_checkpoint_round_trip_and_corruption(tmp_path):
    """A training checkpoint reloads with weights_only=True to identical weights; corrupt/missing files raise."""
    args = tiny(tmp_path, episodes=1)
    main(args, factory())
    ckpt = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert ckpt["obs_size"] == 4 and ckpt["counters"]["global_step"] == 10
    assert not [p for p in os.listdir(tmp_path / "run") if p.endswith(".tmp")]  # atomic write left no temp file
    save_atomic({"format": "cavshield-planner-v1", "x": torch.ones(2)}, tmp_path / "a.pt")
    assert torch.equal(load_checkpoint(tmp_path / "a.pt")["x"], torch.ones(2))
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(bad)
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")


def test_resume_after_kill_equals_uninterrupted_run(tmp_path):
    """Stopping after 2 of 5 episodes and resuming gives the same weights, logs and buffer as one run."""
    full = tiny(tmp_path, "full", episodes=5)
    main(full, factory())
    part = tiny(tmp_path, "part", episodes=5, stop_after_episodes=2)
    main(part, factory())
    # a killed run may have logged past its checkpoint: simulate a stale tail that resume must drop
    with open(tmp_path / "part" / "scalars.csv", "a") as handle:
        handle.write("charts/episodic_return,999.0,35\n")
    main(tiny(tmp_path, "part", episodes=5, resume=True), factory())
    a = load_checkpoint(tmp_path / "full" / "checkpoint.pt")
    b = load_checkpoint(tmp_path / "part" / "checkpoint.pt")
    assert a["counters"]["global_step"] == b["counters"]["global_step"] == 50
    for name in ("actor", "critic", "target_actor", "target_critic"):
        for key, value in a["learner"][name].items():
            assert torch.equal(value, b["learner"][name][key]), (name, key)
    assert (tmp_path / "full" / "episodes.csv").read_text() == (tmp_path / "part" / "episodes.csv").read_text()

    def deterministic_rows(run):  # perf/ keys are wall-clock rates, everything else must match exactly
        text = (tmp_path / run / "scalars.csv").read_text().splitlines()
        return [line for line in text if not line.startswith("perf/")]

    assert deterministic_rows("full") == deterministic_rows("part")
    ba = load_checkpoint(tmp_path / "full" / "buffer.pt")["buffer"]
    bb = load_checkpoint(tmp_path / "part" / "buffer.pt")["buffer"]
    assert all(torch.equal(ba[k], bb[k]) for k in ba)


def test_a_start_killed_before_its_first_checkpoint_leaves_nothing_behind(tmp_path):
    """A run killed before it wrote a checkpoint starts afresh in the same directory: its logs and its best
    policy are those of one uninterrupted run, not the killed start's rows with a second header."""
    main(tiny(tmp_path, "full", episodes=3), factory())
    main(tiny(tmp_path, "part", episodes=3, stop_after_episodes=2), factory())
    for name in ("checkpoint.pt", "buffer.pt"):  # as if killed before the first checkpoint was written
        (tmp_path / "part" / name).unlink()
    (tmp_path / "part" / "best_policy.pt").write_bytes(b"stale")
    main(tiny(tmp_path, "part", episodes=3), factory())
    full, part = ((tmp_path / run / "episodes.csv").read_text() for run in ("full", "part"))
    assert part == full and part.count("episode,") == 1
    assert (tmp_path / "part" / "best_policy.pt").exists() == (tmp_path / "full" / "best_policy.pt").exists()
    if (tmp_path / "part" / "best_policy.pt").exists():
        assert (tmp_path / "part" / "best_policy.pt").read_bytes() != b"stale"


def test_resume_refuses_a_different_configuration(tmp_path):
    """Resuming with another learning rate is refused with the field named; a fresh run never overwrites."""
    main(tiny(tmp_path, episodes=1), factory())
    with pytest.raises(CheckpointError, match="learning_rate"):
        main(tiny(tmp_path, episodes=1, resume=True, learning_rate=0.5), factory())
    with pytest.raises(CheckpointError, match="selection"):  # the best policy's score would change meaning
        main(tiny(tmp_path, episodes=1, resume=True, selection="comfort-constrained"), factory())
    with pytest.raises(ValueError, match="--resume"):
        main(tiny(tmp_path, episodes=1), factory())


def test_buffer_audit_safe_ac_stores_no_unsafe_action_maddpg_does(tmp_path):
    """With the shield every stored executed action passed Φ (0 unsafe); without it unsafe actions are stored."""
    main(tiny(tmp_path, "safe", episodes=2), factory())
    main(tiny(tmp_path, "mad", episodes=2, algo="maddpg"), factory())
    safe = load_checkpoint(tmp_path / "safe" / "buffer.pt")["buffer"]
    mad = load_checkpoint(tmp_path / "mad" / "buffer.pt")["buffer"]
    assert int(safe["unsafe"].sum()) == 0 and bool(safe["changed"].any())
    assert int(mad["unsafe"].sum()) > 0 and bool(mad["terminated"].any())
    # executed differs from proposed exactly where Φ changed it
    assert torch.equal(safe["executed"] != safe["proposed"], safe["changed"])


def test_learns_to_overtake_the_slow_leader(tmp_path):
    """On the slow-leader task (optimum: change to the free lane, then keep it) the greedy policy reaches ≥ 95 % of the free-lane speed."""
    assert_learns_to_overtake(tmp_path)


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


def test_greedy_actor_update_learns_to_overtake(tmp_path):
    """The slow-leader task (known optimum) with the per-action critic and the greedy actor update."""
    assert_learns_to_overtake(tmp_path, critic_head="per-action", actor_update="greedy")


def test_tuning_options_train_and_resume(tmp_path):
    """per-action head + expected update + entropy + reward centring: trains, stores the offset, resumes exactly."""
    options = dict(critic_head="per-action", actor_update="expected", actor_entropy=0.05, reward_centering=True)
    whole = main(tiny(tmp_path, "whole", **options), factory())
    saved = load_checkpoint(tmp_path / "whole" / "checkpoint.pt")
    stored = load_checkpoint(tmp_path / "whole" / "buffer.pt")["buffer"]
    offset = saved["learner"]["reward_offset"]
    # the offset is the mean per-CAV reward of the rows collected before the first update
    first = tiny(tmp_path).learning_starts + 1
    rewards, mask = stored["reward"][:first], stored["mask"][:first]
    assert offset == pytest.approx(float(rewards[mask].mean()), rel=1e-6) and offset != 0.0
    main(tiny(tmp_path, "split", stop_after_episodes=2, **options), factory())
    main(tiny(tmp_path, "split", resume=True, **options), factory())
    again = load_checkpoint(tmp_path / "split" / "checkpoint.pt")
    assert again["learner"]["reward_offset"] == offset and whole["updates"] == again["learner"]["updates"]
    for key, value in saved["learner"]["actor"].items():
        assert torch.equal(value, again["learner"]["actor"][key]), key


@pytest.mark.parametrize(
    "field,value",
    [
        ("critic_head", "dueling"),
        ("actor_update", "sampled"),
        ("actor_entropy", -0.1),
        ("change_margin", -1.0),
        ("change_margin", float("nan")),
        ("policy_prior", "gap"),
        ("prior_warmup", -0.1),
        ("prior_warmup", 1.5),
        ("prior_threshold", -0.5),
        ("prior_threshold", float("inf")),
        ("prior_gain_threshold", -1.0),
        ("prior_gain_threshold", float("nan")),
    ],
)
def test_tuning_option_validation(field, value):
    with pytest.raises(ValueError, match=field):
        Args(**{field: value}, out="/dev/null")


def test_speed_gain_prior_needs_the_time_feature():
    with pytest.raises(ValueError, match="time_feature"):
        Args(policy_prior="speed-gain", time_feature=False, out="/dev/null")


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


def test_time_feature_is_appended_and_the_time_limit_ends_the_task(tmp_path):
    """--time-feature: F + 1 features, the last one (T - t) / T in the buffer; the policy evaluates; the time
    limit becomes terminal for the Bellman update (no bootstrap) while a plain run masks it out."""
    from cavshield.planner.losses import task_end_flags

    args = tiny(tmp_path, episodes=2, time_feature=True)
    main(args, factory())
    saved = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert saved["obs_size"] == 5  # the fake environment's 4 features + the remaining fraction
    stored = load_checkpoint(tmp_path / "run" / "buffer.pt")["buffer"]
    column = stored["features"][:20, 0, 0, -1].float().numpy()  # env 0, agent 0, rows = decisions
    assert np.allclose(column, np.tile((10 - np.arange(10)) / 10, 2), atol=1e-3)  # float16 storage
    metrics = evaluate(EvalConfig(policy=args.out, episodes=4, steps=10, num_envs=4, seed=5), factory())
    assert metrics["unsafe_actions"] == 0
    term, trunc = torch.tensor([False, False, True]), torch.tensor([False, True, False])
    assert [t.tolist() for t in task_end_flags(term, trunc, True)] == [[False, True, True], [False, False, False]]
    assert [t.tolist() for t in task_end_flags(term, trunc, False)] == [term.tolist(), trunc.tolist()]


def test_planner_policy_clock_restarts_with_each_episode():
    """The evaluated policy's time feature counts decisions since its episode's start, per environment."""
    from cavshield.planner.evaluate import PlannerPolicy
    from cavshield.planner.networks import RecurrentActor

    seen = []

    class Spy(RecurrentActor):
        def forward(self, features, prev_action, start, state=None):
            seen.append(features[0, :, 0, -1].tolist())
            return super().forward(features, prev_action, start, state)

    policy = PlannerPolicy(Spy(3, 8), "safe-ac", time_horizon=4)
    policy.reset(2)
    obs = type("Obs", (), {"features": np.zeros((2, 1, 2), np.float32)})()
    prev = np.full((2, 1), -1, dtype=np.int64)
    for start in ([True, True], [False, False], [False, True], [False, False]):
        policy.act(None, obs, np.array(start), prev)
    assert np.allclose(seen, [[1.0, 1.0], [0.75, 0.75], [0.5, 1.0], [0.25, 0.75]])


def test_validation_keeps_the_best_policy_which_evaluate_prefers(tmp_path):
    """eval_every=2: best_policy.pt holds the highest validation score logged; evaluate(DIR) uses it; a killed
    and resumed run keeps the same best policy as an uninterrupted one."""
    from cavshield.planner.selection import validate

    options = dict(episodes=6, eval_every=2, eval_episodes=4)
    summary = main(tiny(tmp_path, "whole", **options), factory())
    rows = [line.split(",") for line in (tmp_path / "whole" / "scalars.csv").read_text().splitlines()]
    scores = [float(value) for key, value, _ in rows if key == "eval/score"]
    assert len(scores) == 3 and summary["best_validation_score"] == max(scores)
    best = load_checkpoint(tmp_path / "whole" / "best_policy.pt")
    assert best["validation"]["score"] == max(scores) and best["episode"] == 2 * (1 + scores.index(max(scores)))
    # the stored actor reproduces its validation score
    from cavshield.planner.evaluate import load_policy

    policy, _ = load_policy(str(tmp_path / "whole" / "best_policy.pt"))
    again = validate(tiny(tmp_path, "whole", **options), policy.actor, factory())
    assert again["score"] == pytest.approx(max(scores))
    config = EvalConfig(episodes=4, steps=10, num_envs=4, seed=5)
    by_dir = evaluate(dataclasses.replace(config, policy=str(tmp_path / "whole")), factory())
    by_file = evaluate(dataclasses.replace(config, policy=str(tmp_path / "whole" / "best_policy.pt")), factory())
    assert (
        by_dir["policy"].startswith("best_policy.pt")
        and by_dir["average_velocity_mps"] == by_file["average_velocity_mps"]
    )
    main(tiny(tmp_path, "split", stop_after_episodes=3, **options), factory())
    main(tiny(tmp_path, "split", resume=True, **options), factory())
    split = load_checkpoint(tmp_path / "split" / "best_policy.pt")
    assert split["validation"]["score"] == best["validation"]["score"]
    for key, value in best["learner"]["actor"].items():
        assert torch.equal(value, split["learner"]["actor"][key]), key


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


def test_n_step_option_trains_and_resumes(tmp_path):
    """--n-step 4 with --time-feature on the slow-leader task: trains, and a killed run resumes exactly."""
    options = dict(n_step=4, time_feature=True)
    main(tiny(tmp_path, "whole", **options), factory())
    main(tiny(tmp_path, "split", stop_after_episodes=2, **options), factory())
    main(tiny(tmp_path, "split", resume=True, **options), factory())
    a = load_checkpoint(tmp_path / "whole" / "checkpoint.pt")["learner"]["critic"]
    b = load_checkpoint(tmp_path / "split" / "checkpoint.pt")["learner"]["critic"]
    assert all(torch.equal(value, b[key]) for key, value in a.items())
    with pytest.raises(ValueError, match="n_step"):
        Args(n_step=0, out="/dev/null")


def test_stored_target_action_bootstraps_on_the_buffers_next_action(tmp_path):
    """--target-action stored: the critic loss equals the TD loss with Q'(o_{t+1}, a_{t+1}) of the stored
    (here executed) actions, recomputed by hand; with the default the target actor's proposal is used."""
    from cavshield.planner.buffer import SequenceReplayBuffer
    from cavshield.planner.losses import action_vectors, loss_weights, masked_mean

    args = tiny(tmp_path, critic_action="executed", target_action="stored", critic_head="per-action")
    main(args, factory())
    saved = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    stored = load_checkpoint(tmp_path / "run" / "buffer.pt")["buffer"]
    buffer = SequenceReplayBuffer(args.buffer_size, args.num_envs, 2, 4)
    from cavshield.planner.checkpoint import to_numpy_tree

    buffer.load_state_dict(to_numpy_tree(stored))
    batch = buffer.sample(3, args.sequence_length, np.random.default_rng(0))
    # other stored actions than the policy's greedy ones, so that the two bootstraps differ
    batch = dataclasses.replace(batch, executed=np.random.default_rng(1).integers(0, 3, batch.executed.shape))
    args.n_agents, args.obs_size = 2, 4

    def loss_of(target_action):
        learner = Learner(dataclasses.replace(args, target_action=target_action), 4)
        learner.load_state_dict(saved["learner"])
        return learner, learner.update(batch)["losses/critic_loss"]

    learner, got = loss_of("stored")
    fresh = Learner(args, 4)
    fresh.load_state_dict(saved["learner"])
    with torch.no_grad():
        features, mask = torch.from_numpy(batch.features), torch.from_numpy(batch.mask)
        start = torch.from_numpy(batch.start).clone()
        start[0] = True
        action = action_vectors(torch.from_numpy(batch.executed))
        th, te, _ = fresh.target_critic.recurrent(features, mask, start)
        next_q = fresh.target_critic.head(th, te, action, action, mask)
        y = td_target(
            torch.from_numpy(batch.reward)[:-1] - fresh.reward_offset,
            torch.from_numpy(batch.terminated)[:-1],
            next_q[1:],
            args.gamma,
        )
        h, e, _ = fresh.critic.recurrent(features, mask, start)
        q = fresh.critic.head(h, e, action, action, mask)
        w = loss_weights(
            mask, features.shape[0], args.burn_in, torch.from_numpy(batch.truncated), torch.from_numpy(batch.terminated)
        )
        want = float(masked_mean((q[:-1] - y) ** 2, w))
    assert got == pytest.approx(want, rel=1e-5)
    _, policy_loss = loss_of("policy")
    assert policy_loss != pytest.approx(want, rel=1e-5)
    with pytest.raises(ValueError, match="target_action"):
        Args(target_action="sampled", out="/dev/null")


def test_preset_paper_sets_the_table_and_explicit_flags_win():
    """``--preset paper`` gives the paper's table for every field not on the command line, even where a flag
    would restate a default; without a preset the Args defaults hold; an unknown preset is rejected."""
    import argparse

    from cavshield.planner.cli import add_arguments, args_from_namespace
    from cavshield.planner.presets import PAPER_TABLE

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    default = Args(out="/dev/null")
    lr_default = str(default.learning_rate)
    paper = args_from_namespace(parser.parse_args(["--preset", "paper", "--out", "/dev/null"]))
    for name, value in PAPER_TABLE.items():
        assert getattr(paper, name) == value, name
    mixed = args_from_namespace(
        parser.parse_args(
            ["--learning-rate", lr_default, "--preset", "paper", "--out", "/dev/null", "--no-time-feature"]
        )
    )
    assert mixed.learning_rate == default.learning_rate and mixed.hidden_size == PAPER_TABLE["hidden_size"]
    plain = args_from_namespace(parser.parse_args(["--out", "/dev/null"]))
    assert dataclasses.asdict(plain) == dataclasses.asdict(default)
    assert set(PAPER_TABLE) <= {f.name for f in dataclasses.fields(Args)}
    with pytest.raises(SystemExit):
        parser.parse_args(["--preset", "fast"])


def test_options_that_decode_the_observation_refuse_another_layout(tmp_path):
    """The prior, the guide and the incentive features read the freeway layout: the 4-feature fixture env
    is refused with an error that names the options, before anything is trained."""
    with pytest.raises(ValueError, match="policy_prior.*F = 215"):
        main(tiny(tmp_path, actor_update="greedy", policy_prior="mobil"), factory())
    with pytest.raises(ValueError, match="incentive_features, explore_guide"):
        main(tiny(tmp_path, "b", incentive_features=True, explore_guide=0.5), factory())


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


def test_comfort_constrained_selection_keeps_the_fastest_policy_at_the_required_comfort(tmp_path):
    """selection='comfort-constrained': c_req is the reference policy's validation comfort plus δ (keep-lane
    on the fixture: every CAV keeps comfort 3, so c_req = 3 + δ), every logged score is the exact-penalty
    closed form v̄ - 1000·max(0, c_req - c̄) of the logged v̄ and c̄, and best_policy.pt holds the maximum."""
    options = dict(
        episodes=6,
        eval_every=2,
        eval_episodes=4,
        selection="comfort-constrained",
        selection_reference="keep-lane",
        selection_margin=-0.5,
    )
    summary = main(tiny(tmp_path, "run", **options), factory())
    rows = [line.split(",") for line in (tmp_path / "run" / "scalars.csv").read_text().splitlines()]
    logged = {
        key: [float(v) for k, v, _ in rows if k == key]
        for key in ("eval/average_velocity_mps", "eval/comfort", "eval/score", "eval/comfort_required")
    }
    assert len(logged["eval/score"]) == 3 and logged["eval/comfort_required"] == [2.5] * 3
    want = [v - 1000.0 * max(0.0, 2.5 - c) for v, c in zip(logged["eval/average_velocity_mps"], logged["eval/comfort"])]
    assert logged["eval/score"] == pytest.approx(want)
    assert summary["best_validation_score"] == max(want)
    best = load_checkpoint(tmp_path / "run" / "best_policy.pt")
    assert best["validation"]["score"] == pytest.approx(max(want))
    # validate() on its own computes the same bar, so the stored actor reproduces its score
    from cavshield.planner.evaluate import load_policy
    from cavshield.planner.selection import validate

    policy, _ = load_policy(str(tmp_path / "run" / "best_policy.pt"))
    assert validate(tiny(tmp_path, "run", **options), policy.actor, factory())["score"] == pytest.approx(max(want))


def test_selection_score_ranks_unsafe_policies_below_safe_ones():
    """The exact penalty: a policy short of c_req by 0.001 loses 1 m/s; one unsafe action executed loses
    1000 m/s, so any safe policy beats any unsafe one; the score selection is w·v̄ + c̄."""
    from cavshield.planner.selection import selection_score

    args = Args(out="/dev/null")
    assert selection_score(args, 22.40, 2.9840, 2.9835) == pytest.approx(22.40)
    assert selection_score(args, 22.45, 2.9825, 2.9835) == pytest.approx(22.45 - 1.0)
    assert selection_score(args, 30.0, 2.99, 2.98, unsafe=1) < selection_score(args, 20.0, 2.90, 2.98)
    assert selection_score(dataclasses.replace(args, selection="score"), 22.0, 2.98, None) == pytest.approx(
        0.1 * 22.0 + 2.98
    )
    with pytest.raises(ValueError, match="required comfort"):
        selection_score(args, 22.0, 2.98, None)


def test_the_selection_reference_runs_shielded_for_an_unshielded_learner(tmp_path):
    """MADDPG validates unshielded, but the comfort bar comes from the reference as evaluate runs it."""
    from cavshield.planner.selection import required_comfort

    seen = []
    make = factory()

    def spy(args, batch_size=None, seed=None, shielded=None):
        seen.append(shielded)
        return make(args, batch_size, seed, shielded)

    args = tiny(
        tmp_path,
        algo="maddpg",
        selection="comfort-constrained",
        selection_reference="keep-lane",
        selection_margin=0.25,
        eval_every=1,
        eval_episodes=4,
    )
    assert required_comfort(args, spy) == pytest.approx(3.25) and seen == [True]


@pytest.mark.parametrize(
    "field,value", [("selection", "best"), ("selection_reference", "mpc"), ("selection_margin", float("nan"))]
)
def test_selection_option_validation(field, value):
    with pytest.raises(ValueError, match=field):
        Args(**{field: value}, out="/dev/null")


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
