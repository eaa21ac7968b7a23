"""Shared configurations and assertions of the training tests (test_train_maddpg, test_prior, test_selection,
test_training_resume, test_losses)."""

from cavshield.planner.evaluate import EvalConfig, evaluate
from cavshield.planner.train_maddpg import main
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
