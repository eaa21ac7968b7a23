"""Training (cavshield.planner.train_maddpg and its learner): target updates, the buffer's audit, tuning
options, the time feature, learning.

The training-loop tests run on ``fake_env.SlowLeaderEnv`` (a decision task with the BatchedEnv interface
whose optimum is known); ``test_env_integration.py`` runs the same loop on the real simulator. The pure math is
in ``test_losses.py``, checkpoints and resume in ``test_training_resume.py``, the prior in ``test_prior.py``,
model selection in ``test_selection.py``.
"""

import copy
import dataclasses

import numpy as np
import pytest
import torch

from cavshield.planner.checkpoint import load_checkpoint
from cavshield.planner.evaluate import EvalConfig, evaluate
from cavshield.planner.learner import Learner
from cavshield.planner.losses import loss_weights, td_target
from cavshield.planner.train_maddpg import Args, main
from tests.planner.fake_env import factory
from tests.planner.training_helpers import (
    assert_learns_to_overtake,
    tiny,
)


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


def test_greedy_actor_update_learns_to_overtake(tmp_path):
    """The slow-leader task (known optimum) with the per-action critic and the greedy actor update."""
    assert_learns_to_overtake(tmp_path, critic_head="per-action", actor_update="greedy")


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


def test_stored_target_action_bootstraps_on_the_buffers_next_action(tmp_path):
    """--target-action stored: the critic loss equals the TD loss with Q'(o_{t+1}, a_{t+1}) of the stored
    (here executed) actions, recomputed by hand; with the default the target actor's proposal is used."""
    from cavshield.planner.buffer import SequenceReplayBuffer
    from cavshield.planner.losses import action_vectors, masked_mean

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
