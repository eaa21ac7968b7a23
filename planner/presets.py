"""Named sets of :class:`cavshield.planner.train_maddpg.Args` field values (``cavshield train --preset NAME``)."""

#: The paper's Table "Safe Actor-Critic Hyperparameters" and Algorithm 1 as written: the fields where ``Args``'
#: defaults depart from them (README "Defaults" says why and by how much each departure trains better).
PAPER_TABLE = {
    "learning_rate": 0.01,
    "hidden_size": 128,
    "actor_update": "gumbel",
    "critic_head": "concat",
    "critic_action": "proposed",
    "target_action": "policy",
    "n_step": 1,
    "reward_weight": None,
    "reward_mix": 0.0,
    "reward_politeness": 0.0,
    "reward_centering": False,
    "incentive_features": False,
    "time_feature": False,
    "explore_guide": 0.0,
    "policy_prior": "none",
    "change_margin": 0.0,
    "prior_warmup": 0.0,
    "updates_per_train": 1,
    "eval_every": 0,
}

#: ``cavshield train --preset NAME``: field values applied before the explicit flags.
PRESETS = {"default": {}, "paper": PAPER_TABLE}
