"""Safe actor-critic (Han et al., AAAI-23, Algorithm 1) and MADDPG, for CAV lane-behaviour planning.

One file, read top to bottom (CleanRL ``dqn.py`` style): ``Args`` → pure math → ``main(args)``.

Algorithm 1 made practical:
- ``E`` environments (``cavshield.env.agents.batched.BatchedEnv``) are stepped as one batch; one step is one decision
  period. Every CAV proposes a behaviour in A = {KL, CL, CR}: with probability ε a uniformly random one,
  else the greedy action of the shared recurrent actor π(o^i). With ``--algo safe-ac`` the environment
  passes *every* proposal, random or not, through the safe action mapping Φ (``shielded=True``), and the
  replay buffer stores the proposed action, the executed action Φ(a) and whether Φ changed it.
  ``--algo maddpg`` is the same learner without the shield (``shielded=False``): a collision is penalised
  and ends the episode (as in the paper's MADDPG baseline).
- Critic: centralised recurrent Q^i(o, a) (``cavshield.planner.networks``), Bellman loss with target networks,
  ``y = r + γ (1 - terminated) Q'(o', π'(o'))`` with the target actor's greedy actions.
- Actor: decentralised recurrent π(o^i), updated through the critic with a straight-through
  Gumbel-softmax relaxation of its discrete action (Lowe et al. 2017, MADDPG for discrete actions),
  the other CAVs' actions taken from the buffer (``--preset paper``); by default with the greedy update
  instead: cross-entropy towards the critic's best action, kept at a prior's action (the time-weighted
  speed-gain rule on the CAV's own observation, ``cavshield.planner.speed_gain``) unless the critic's best beats it by
  more than κ (``policy_prior``), with the actor a residual policy on that prior (``prior_bonus``).
- Sequences: minibatches are windows of consecutive steps of one environment (``cavshield.planner.buffer``),
  burn-in without loss, recurrent state reset as ``(1 - start) * h`` at episode boundaries.
- Target networks: ``θ' ← τ θ + (1 - τ) θ'`` every ``target_update_frequency`` gradient steps
  (paper: every 100; τ = 1 is the hard copy).

Where this departs from the paper is listed in ``planner/LOGGING.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from cavshield.planner.incentive_features import mobil_proposals, policy_features
from cavshield.planner.speed_gain import DEFAULT_THRESHOLD as DEFAULT_GAIN_THRESHOLD


@dataclasses.dataclass
class Args:
    """Training configuration. The defaults are the configuration that trained best here; ``PAPER_TABLE``
    (``cavshield train --preset paper``) holds the paper's Table "Safe Actor-Critic Hyperparameters" and
    Algorithm 1 where they differ (README "Defaults": each departure and its measured effect)."""

    algo: str = "safe-ac"
    """``safe-ac`` (every executed action passes the shield Φ) or ``maddpg`` (no shield)."""
    seed: int = 1
    """Seed of the environments, the exploration and the network initialisation."""
    out: str | None = None
    """Run directory (None: ``runs/<algo>-seed<seed>``): checkpoint, replay buffer, CSV logs,
    hyper-parameter table, reward-curve PNG."""
    resume: bool = False
    """Continue from ``out/checkpoint.pt`` exactly where the run that wrote it stopped."""
    torch_threads: int = 1
    """``torch.set_num_threads`` for the run (the CPU is shared; 1 leaves a core to the simulator)."""

    # --- scenario (freeway ring road, cavshield.env.scenarios.freeway) -------------------------------------
    cav_ratio: float = 0.6
    """Fraction of the vehicles that are CAVs."""
    density: float = 0.3
    """Traffic density ρ [vehicles / 10 m of road, all lanes] (DESIGN.md)."""
    n_vehicles: int = 30
    """Vehicles per environment (CAVs + HDVs)."""
    n_lanes: int = 3
    """Lanes of the freeway."""
    decision_period: float = 1.0  # [s]
    """Time between behaviour decisions (the shield runs every 0.1 s control step inside it)."""
    reward_weight: float | None = 1.0
    """w in r = w·v̄ + c̄ [s/m]; None keeps the environment's default (0.1). With 0.1 a lane change's comfort
    cost outweighs any speed gain within γ = 0.9's horizon, so training collapses to always-KL."""
    reward_mix: float = 1.0
    """λ in [0, 1]: each CAV learns from (1 - λ)·r + λ·(w·v_i + c_i), its own speed and comfort at the end of
    the period mixed into the global reward r (credit assignment); 0 = the paper's global reward."""
    reward_politeness: float = 10.0
    """p >= 0 (with λ > 0): the local part of CAV i's reward also adds ``p · w · Σ_j a_j · 1 s``, the speed the
    vehicles j within ``politeness_range`` metres behind i (any lane) gain or lose in the next second
    (:func:`follower_speed_gains`): MOBIL's politeness factor (Kesting et al. 2007) as credit assignment — a
    cut-in that makes the new follower brake costs the CAV that cuts in."""
    politeness_range: float = 50.0  # [m]
    """How far behind a CAV (ring distance between positions, any lane) the vehicles of ``reward_politeness`` count."""
    collision_penalty: float = 10.0
    """Subtracted (by the environment) from the reward of a period with a collision (both algorithms)."""
    terminate_on_collision: bool = True
    """A collision ends the episode (the paper's MADDPG baseline); the environment auto-resets."""
    incentive_features: bool = True
    """Append MOBIL's incentive quantities, computed from the CAV's own observation (``cavshield.planner.incentive_features``: the
    IDM acceleration behind the leader of the own, left and right lane, the braking a cut-in would ask of
    the left and right followers, and MOBIL's politeness terms, the acceleration changes of those followers
    and of the own lane's follower), to the input of both networks (F + 8 features)."""
    time_feature: bool = True
    """Append the remaining fraction of the episode, (T - t) / T with t decisions taken of T = ``steps``, to every
    CAV's observation (actor and critic), and treat the time limit as the end of the task (the last step's
    target is its reward, no bootstrap). The objective is a T-step episode: how much a lane change is worth
    depends on the time left to profit from it, which a time-free observation cannot tell (Pardo et al.,
    ICML 2018, "Time Limits in Reinforcement Learning"). The policy then needs the same T at evaluation."""

    # --- length -------------------------------------------------------------------------------------
    episodes: int = 60
    """Training episodes; each steps all ``num_envs`` environments for ``steps`` decisions from a reset."""
    steps: int = 60
    """Decision steps per episode (60 × 1 s = one simulated minute)."""
    num_envs: int = 16
    """Environments stepped as one batch."""

    # --- algorithm (the paper's value in each docstring) ------------------------------------------------
    learning_rate: float = 1e-3
    """Adam learning rate of actor and critic (paper: 0.01)."""
    gamma: float = 0.9
    """Discount factor (paper: 0.9)."""
    n_step: int = 5
    """Steps of the critic's Bellman target (:func:`n_step_targets`; 1 = the paper's one-step target). A
    lane change pays its comfort cost at once and its speed gain over the following seconds; with n > 1
    that gain reaches the target directly instead of through n successive bootstraps (R2D2 uses 5)."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions (one decision step of one environment; paper: 10^6)."""
    hidden_size: int = 64
    """Width of the FC and LSTM layers (paper: 128; 64 makes a gradient step ~3-4x cheaper on CPU, see README)."""
    batch_size: int = 64
    """Minibatch size in agent sequences (paper: 64): ⌈batch_size / C⌉ windows, all C CAVs of each."""
    target_update_frequency: int = 100
    """Gradient steps between target-network updates (paper: 100)."""
    tau: float = 1.0
    """Target update rate θ' ← τθ + (1-τ)θ'; 1.0 = hard copy every ``target_update_frequency`` steps."""
    sequence_length: int = 12
    """Steps per sampled window, burn-in included."""
    burn_in: int = 4
    """Leading steps of each window used only to warm up the recurrent state (no loss)."""
    max_grad_norm: float = 10.0
    """Gradient-norm clip of both networks."""
    gumbel_temperature: float = 1.0
    """Temperature of the straight-through Gumbel-softmax relaxation in the actor update."""
    actor_update: str = "greedy"
    """Action vector the actor loss feeds to the critic: ``gumbel`` (straight-through Gumbel-softmax
    sample, MADDPG) or ``expected`` (the softmax probabilities π(·|o): with ``critic_head=per-action``
    the loss is then the exact expectation -Σ_a π(a|o) Q(o, a), no sampling noise) or ``greedy`` (cross-entropy
    of π towards the critic's best action argmax_a Q(o, a): a gradient that does not vanish when π saturates)."""
    change_margin: float = 2.0
    """κ ≥ 0 (``greedy`` actor update only): the actor's target is the critic's best action only if its Q
    exceeds Q of the reference action (KL, or the ``policy_prior``'s action) by more than κ, else the
    reference action — conservative improvement over a baseline (as SPIBB, Laroche et al. 2019, keeps the
    baseline action where the estimated advantage is within the noise; MOBIL's Δa_th and gap acceptance's
    speed-gain threshold play the same role). In the critic's reward units (``reward_weight`` w)."""
    policy_prior: str = "speed-gain"
    """Reference action of the ``greedy`` actor update and of ``change_margin``: ``none`` (KL), ``mobil``
    (:func:`cavshield.planner.incentive_features.mobil_proposals`, MOBIL with politeness 1 and Δa_th ``prior_threshold`` on the
    CAV's own observation) or ``speed-gain`` (:func:`cavshield.planner.speed_gain.speed_gain_proposals`: a change must
    gain more than ``prior_gain_threshold`` metres in the time left, the followers' speeds counted; needs
    ``time_feature``): the actor imitates the prior's action unless the critic's best action beats it by more
    than κ. Safe policy improvement over a baseline policy (SPIBB, Laroche et al. 2019; the same as a
    KL-regularised update towards a behaviour prior, π ∝ π_prior exp(Q/β), evaluated greedily): the critic
    need only be right about the states where it departs from the prior, not about every lane change."""
    prior_threshold: float = 0.5  # [m/s^2]
    """MOBIL's incentive threshold Δa_th of the ``mobil`` prior and guide (politeness 1 on the CAV's own
    observation, :func:`cavshield.planner.incentive_features.mobil_proposals`): a larger one proposes fewer, more profitable lane
    changes."""
    prior_gain_threshold: float = DEFAULT_GAIN_THRESHOLD  # [m]
    """θ of the ``speed-gain`` prior and guide: the distance a lane change must gain in the time left of the
    episode (:func:`cavshield.planner.speed_gain.speed_gain_proposals`). Chosen on the validation seeds (README "Seventh
    round"): at 120 m the rule alone is 0.021–0.035 m/s faster than MOBIL there, at −0.0001 to +0.0008 of gap
    acceptance's comfort."""
    prior_bonus: float = 4.0
    """β ≥ 0: the actor acts on ``logits + β · onehot(prior action)`` (``policy_prior``'s rule on the same input,
    :func:`prior_logit_bias`), in training, in its loss and at evaluation — a residual policy on the prior
    (Silver et al. 2018, "Residual Policy Learning"): the untrained actor is the prior exactly, and the network
    learns only where to depart from it. 0 = the actor alone, which imitates the prior's rare lane changes only
    in part (README "Seventh round"). Ignored with ``policy_prior='none'``."""
    prior_warmup: float = 0.3
    """Fraction of all decision steps at the start of training during which the ``greedy`` actor imitates the
    prior outright (κ = ∞), so that the critic first learns from the prior's own lane changes: an
    off-policy critic trained on keep-lane-heavy data undervalues the changes it has rarely seen executed,
    and a finite κ from the start can lock the actor into keep-lane (SPIBB improves on a baseline with
    data the baseline collected)."""
    actor_entropy: float = 0.0
    """Weight α of an entropy bonus -α H(π(·|o)) in the actor loss: keeps the softmax from saturating on
    the action that looked best early (its policy gradient p (Q - V) vanishes there), as in discrete SAC.
    The evaluation is greedy (argmax), so α only shapes learning."""
    actor_logit_penalty: float = 1e-3
    """Weight of the mean squared logit penalty in the actor loss (MADDPG's regulariser)."""
    reward_centering: bool = True
    """Subtract a constant baseline b from every training reward, b = the mean per-CAV reward of the
    transitions collected before the first gradient update (fixed from then on, saved in the checkpoint).
    Policy-invariant here (no terminal states under the shield; truncated steps are not bootstrapped),
    but Q then learns values around 0 instead of r / (1 - γ) ≈ 10 r, so the small differences between
    actions are not buried in the regression of a large common level."""
    critic_head: str = "per-action"
    """How the critic scores agent i's action u: ``concat`` (u is an input of the head's hidden layer) or
    ``per-action`` (the head outputs Q(o, ·) for the 4 executable actions, Q = <Q(o, ·), u>)."""
    target_action: str = "policy"
    """Action of the bootstrap Q'(o', a'): ``policy`` (the target actor's greedy proposal, as MADDPG) or
    ``stored`` (the action the buffer holds for the next step, in the critic's action semantics: SARSA).
    With ``critic_action=executed`` the target actor's proposal may be one Φ would refuse, so Q'(o', a')
    scores a lane change that cannot happen; the stored executed action is what did happen."""
    critic_action: str = "executed"
    """Action the critic scores: ``proposed`` (Φ is part of the environment) or ``executed`` (after Φ)."""

    # --- exploration and update schedule --------------------------------------------------------------
    explore_guide: float = 0.5
    """Fraction of the ε-exploration proposals taken from the incentive guide (the ``policy_prior``'s rule,
    :func:`prior_proposals`; MOBIL on the CAV's own observation when the prior is ``none``) instead of
    uniformly from A: uniform proposals are mostly lane changes where none pays, so the replay buffer holds few of the changes whose value
    the critic must learn. The greedy actions and the targets are unchanged (off-policy)."""
    start_e: float = 1.0
    """ε at the start of training."""
    end_e: float = 0.05
    """Final ε."""
    exploration_fraction: float = 0.3
    """Fraction of all decision steps over which ε decays linearly from ``start_e`` to ``end_e``."""
    learning_starts: int = 60
    """Batch decision steps collected before the first gradient update."""
    train_frequency: int = 1
    """Batch decision steps between gradient updates."""
    updates_per_train: int = 2
    """Gradient updates each time training is due."""

    # --- validation and model selection -------------------------------------------------------------------
    eval_every: int = 3
    """Every this many training episodes (and after the last one), run the greedy policy on ``eval_episodes``
    fixed validation scenarios (seed ``eval_seed``, not the scenarios of ``cavshield evaluate``) and keep
    the best as ``best_policy.pt``, which ``cavshield evaluate --policy DIR`` then evaluates (model
    selection on held-out scenarios, as stable-baselines3's ``EvalCallback``); 0 = never."""
    eval_episodes: int = 96
    """Validation episodes per evaluation (``eval_every``)."""
    eval_seed: int = 777
    """Seed of the validation scenarios."""
    selection: str = "comfort-constrained"
    """How ``best_policy.pt`` is chosen among the validated policies (:func:`selection_score`): ``score``, the
    highest w·v̄ + c̄ (w = ``selection_weight``), or ``comfort-constrained``, the fastest policy whose c̄ is at
    least the comfort c_ref of the rule policy ``selection_reference`` on the same validation scenarios plus
    ``selection_margin`` (the task's own objective: more speed at no less comfort). Along the
    velocity–comfort frontier of this scenario c̄ falls by ~0.09 per m/s gained, so w = 0.1 scores the
    validated policies almost equally and picks among them by validation noise."""
    selection_weight: float = 0.1
    """w of the ``score`` selection w·v̄ + c̄ (the paper's reward, Eq. 6, with the environment's default
    weight 0.1 s/m, independent of the training ``reward_weight``)."""
    selection_reference: str = "idm-gap"
    """Rule policy (``cavshield.planner.baselines.BASELINES``) whose validation comfort c_ref the ``comfort-constrained``
    selection requires."""
    selection_margin: float = 0.0
    """δ of the ``comfort-constrained`` selection, c̄ ≥ c_ref + δ. Picking the fastest of ~20 policies that
    pass favours those whose validation comfort came out high by chance (the standard error of a paired
    comfort difference over 96 episodes is ~0.0005). Measured on 256 test scenarios, every pick with δ = 0
    still kept the reference's comfort, and δ = 0.0005 made seed 1's pick 0.013 m/s slower (README)."""

    # --- checkpoints and logging ------------------------------------------------------------------------
    checkpoint_every: int = 600
    """Checkpoint at the first episode end after this many batch decision steps since the last one."""
    save_buffer: bool = True
    """Store the replay buffer with each checkpoint (needed for an exact ``--resume``)."""
    progress: bool = True
    """Show a tqdm progress bar."""
    tensorboard: bool = False
    """Also write the scalars as TensorBoard events under ``RUN_DIR/tensorboard`` (needs the tensorboard package)."""
    stop_after_episodes: int | None = None
    """Stop after this many episodes of this invocation (checkpoint first), as if killed; for tests."""

    # computed at runtime
    n_agents: int = 0
    """Number of CAV slots C (from the environment)."""
    obs_size: int = 0
    """Observation features per CAV F (from the environment)."""

    def __post_init__(self) -> None:
        if self.algo not in ALGORITHMS:
            raise ValueError(f"Args.algo must be one of {ALGORITHMS}, got {self.algo!r}")
        if self.actor_update not in ("gumbel", "expected", "greedy"):
            raise ValueError(f"Args.actor_update must be 'gumbel', 'expected' or 'greedy', got {self.actor_update!r}")
        if self.critic_head not in ("concat", "per-action"):
            raise ValueError(f"Args.critic_head must be 'concat' or 'per-action', got {self.critic_head!r}")
        if self.target_action not in ("policy", "stored"):
            raise ValueError(f"Args.target_action must be 'policy' or 'stored', got {self.target_action!r}")
        if self.policy_prior not in POLICY_PRIORS:
            raise ValueError(f"Args.policy_prior must be one of {POLICY_PRIORS}, got {self.policy_prior!r}")
        if not (self.prior_threshold >= 0 and math.isfinite(self.prior_threshold)):
            raise ValueError(f"Args.prior_threshold must be a finite number >= 0 [m/s^2], got {self.prior_threshold}")
        if not (self.prior_gain_threshold >= 0 and math.isfinite(self.prior_gain_threshold)):
            raise ValueError(
                f"Args.prior_gain_threshold must be a finite number >= 0 [m], got {self.prior_gain_threshold}"
            )
        if self.policy_prior == "speed-gain" and not self.time_feature:
            raise ValueError(
                "Args.policy_prior='speed-gain' needs time_feature=True (the rule weighs a lane change "
                "by the time left in the episode)"
            )
        if not (self.prior_bonus >= 0 and math.isfinite(self.prior_bonus)):
            raise ValueError(f"Args.prior_bonus must be a finite number >= 0, got {self.prior_bonus}")
        if not 0.0 <= self.prior_warmup <= 1.0:
            raise ValueError(f"Args.prior_warmup must be in [0, 1], got {self.prior_warmup}")
        if self.policy_prior != "none" and self.actor_update != "greedy":
            raise ValueError(
                f"Args.policy_prior={self.policy_prior!r} needs actor_update='greedy', got {self.actor_update!r}"
            )
        if self.critic_action not in ("proposed", "executed"):
            raise ValueError(f"Args.critic_action must be 'proposed' or 'executed', got {self.critic_action!r}")
        if not 0.0 <= self.cav_ratio <= 1.0:
            raise ValueError(f"Args.cav_ratio must be in [0, 1], got {self.cav_ratio}")
        if not self.density > 0:
            raise ValueError(f"Args.density must be > 0, got {self.density}")
        for name in (
            "episodes",
            "steps",
            "num_envs",
            "buffer_size",
            "hidden_size",
            "batch_size",
            "n_step",
            "target_update_frequency",
            "sequence_length",
            "train_frequency",
            "updates_per_train",
            "checkpoint_every",
            "n_vehicles",
            "n_lanes",
            "torch_threads",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"Args.{name} must be a positive int, got {value!r}")
        for name in ("eval_every", "eval_seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"Args.{name} must be an int >= 0, got {value!r}")
        if isinstance(self.eval_episodes, bool) or not isinstance(self.eval_episodes, int) or self.eval_episodes < 1:
            raise ValueError(f"Args.eval_episodes must be a positive int, got {self.eval_episodes!r}")
        if self.selection not in SELECTIONS:
            raise ValueError(f"Args.selection must be one of {SELECTIONS}, got {self.selection!r}")
        from cavshield.planner.baselines import BASELINES

        if self.selection_reference not in BASELINES:
            raise ValueError(
                f"Args.selection_reference must be one of {sorted(BASELINES)}, got {self.selection_reference!r}"
            )
        if not math.isfinite(self.selection_margin):
            raise ValueError(f"Args.selection_margin must be a finite number, got {self.selection_margin}")
        if not (math.isfinite(self.selection_weight) and self.selection_weight >= 0):
            raise ValueError(f"Args.selection_weight must be a finite number >= 0, got {self.selection_weight}")
        if not 0 <= self.burn_in < self.sequence_length - 1:
            raise ValueError(f"Args.burn_in must be in [0, sequence_length - 1), got {self.burn_in}")
        if not 0 < self.gamma < 1:
            raise ValueError(f"Args.gamma must be in (0, 1), got {self.gamma}")
        if not 0 < self.tau <= 1:
            raise ValueError(f"Args.tau must be in (0, 1], got {self.tau}")
        if not (self.change_margin >= 0 and math.isfinite(self.change_margin)):
            raise ValueError(f"Args.change_margin must be a finite number >= 0, got {self.change_margin}")
        if self.actor_entropy < 0:
            raise ValueError(f"Args.actor_entropy must be >= 0, got {self.actor_entropy}")
        if not self.learning_rate > 0:
            raise ValueError(f"Args.learning_rate must be > 0, got {self.learning_rate}")
        if not 0 <= self.end_e <= self.start_e <= 1:
            raise ValueError(f"Args needs 0 <= end_e <= start_e <= 1, got {self.end_e}, {self.start_e}")
        if not 0 < self.exploration_fraction <= 1:
            raise ValueError(f"Args.exploration_fraction must be in (0, 1], got {self.exploration_fraction}")
        if self.learning_starts < 0:
            raise ValueError(f"Args.learning_starts must be >= 0, got {self.learning_starts}")
        for name in ("reward_politeness", "politeness_range"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not (math.isfinite(value) and value >= 0)
            ):
                raise ValueError(f"Args.{name} must be a finite number >= 0, got {value!r}")
        if not 0.0 <= self.explore_guide <= 1.0:
            raise ValueError(f"Args.explore_guide must be in [0, 1], got {self.explore_guide}")
        if not 0.0 <= self.reward_mix <= 1.0:
            raise ValueError(f"Args.reward_mix must be in [0, 1], got {self.reward_mix}")
        if self.decision_period <= 0:
            raise ValueError(f"Args.decision_period must be > 0, got {self.decision_period}")
        if self.collision_penalty < 0:
            raise ValueError(f"Args.collision_penalty must be >= 0, got {self.collision_penalty}")
        if self.out is None:
            self.out = f"runs/{self.algo}-seed{self.seed}"
        if self.buffer_size < self.num_envs * self.sequence_length:
            raise ValueError(
                f"Args.buffer_size must hold at least one window per environment "
                f"({self.num_envs * self.sequence_length}), got {self.buffer_size}"
            )

    @property
    def total_steps(self) -> int:
        """Batch decision steps of the whole run."""
        return self.episodes * self.steps

    @property
    def shielded(self) -> bool:
        """Whether Φ filters every executed action."""
        return self.algo == "safe-ac"


#: Algorithms ``--algo`` accepts.
ALGORITHMS = ("safe-ac", "maddpg")
#: Model-selection rules of ``Args.selection``.
SELECTIONS = ("score", "comfort-constrained")
#: Penalty [m/s per unit of comfort] of :func:`selection_score` for a comfort shortfall: 0.001 below the
#: required comfort costs 1 m/s, more than the velocity spread of the validated policies of a run.
COMFORT_SHORTFALL_PENALTY = 1000.0
#: Reference policies of ``Args.policy_prior``.
POLICY_PRIORS = ("none", "mobil", "speed-gain")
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
#: Fields that must agree between a checkpoint and the run that resumes it.
RESUME_FIXED_FIELDS = (
    "algo",
    "seed",
    "cav_ratio",
    "density",
    "n_vehicles",
    "n_lanes",
    "decision_period",
    "reward_weight",
    "reward_mix",
    "collision_penalty",
    "terminate_on_collision",
    "episodes",
    "steps",
    "num_envs",
    "buffer_size",
    "hidden_size",
    "batch_size",
    "sequence_length",
    "burn_in",
    "critic_action",
    "critic_head",
    "actor_update",
    "actor_entropy",
    "reward_centering",
    "change_margin",
    "reward_politeness",
    "politeness_range",
    "time_feature",
    "n_step",
    "incentive_features",
    "explore_guide",
    "target_action",
    "policy_prior",
    "prior_warmup",
    "prior_threshold",
    "prior_gain_threshold",
    "prior_bonus",
    "eval_episodes",
    "eval_seed",
    "selection",
    "selection_weight",
    "selection_reference",
    "selection_margin",
    "learning_rate",
    "gamma",
    "tau",
    "target_update_frequency",
)
CHECKPOINT_FILE = "checkpoint.pt"
#: The best validated policy of a run (``Args.eval_every``); ``cavshield evaluate --policy DIR`` prefers it.
BEST_POLICY_FILE = "best_policy.pt"
#: Validation episodes stepped together (the batched simulator's cost per episode falls with the batch: 96
#: episodes take 4.9 s with 48 environments against 20.9 s with 8, measured 2026-12-13).
EVAL_NUM_ENVS = 48
BUFFER_FILE = "buffer.pt"
EPISODES_FILE = "episodes.csv"


# ================================== pure math (imported by the tests) ===================================
def linear_schedule(start_e: float, end_e: float, duration: int, t: int) -> float:
    """ε decaying linearly from ``start_e`` to ``end_e`` over ``duration`` steps, then constant.

    >>> linear_schedule(1.0, 0.0, 10, 5)
    0.5
    """
    slope = (end_e - start_e) / max(1, duration)
    return max(slope * t + start_e, end_e)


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
    """Q(o, a) ``(..., C, 3)`` of each proposable action a ∈ {KL, CL, CR} for agent i, the others' fixed."""
    import torch

    from cavshield.planner.networks import NUM_EXECUTABLE, NUM_PROPOSABLE, one_hot_or_zero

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

    >>> import torch
    >>> round(float(policy_entropy(torch.zeros(3))), 6) == round(float(np.log(3)), 6)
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


def windows_per_batch(batch_size: int, n_agents: int) -> int:
    """Windows (environments) sampled per minibatch so that it holds >= ``batch_size`` agent sequences.

    Algorithm 1 samples a minibatch of K transitions *for each agent*; with parameter sharing one
    window of one environment yields a sequence for each of its C CAVs, so ⌈K / C⌉ windows suffice.

    >>> windows_per_batch(64, 18)
    4
    """
    return max(1, -(-batch_size // max(1, n_agents)))


def agent_rewards(
    reward: np.ndarray,
    env,
    executed: np.ndarray,
    reward_mix: float,
    politeness: float = 0.0,
    politeness_range: float = 50.0,
) -> np.ndarray:
    """Per-CAV training reward ``(E, C)``: ``(1 - λ) r + λ (w v_i + c_i + p G_i)``.

    ``v_i`` is CAV i's speed and ``c_i`` its comfort (``cavshield.env.metrics.comfort`` of its executed action and
    last acceleration) at the end of the period, read from ``env.state``; ``w = env.reward_weight``;
    ``G_i`` is :func:`follower_speed_gains` within ``politeness_range`` (only computed when ``p > 0``).
    With λ = 0, or an environment without ``state``, every CAV gets the global reward ``r``. Rows that
    were auto-reset hold the new episode's state: those steps end an episode (truncated steps are
    masked out of the loss, terminated ones are not bootstrapped), so only collision steps are affected.
    """
    shared = np.repeat(np.asarray(reward, dtype=np.float32)[:, None], executed.shape[1], axis=1)
    state = getattr(env, "state", None)
    if reward_mix == 0.0 or state is None:
        return shared
    from cavshield.env.metrics import comfort

    c = executed.shape[1]
    own_speed = np.asarray(state.speed)[:, :c]
    own_comfort = comfort(executed, np.asarray(state.accel)[:, :c])
    local = env.reward_weight * own_speed + own_comfort
    if politeness > 0:
        local = local + politeness * follower_speed_gains(state, c, env.reward_weight, politeness_range)
    return ((1.0 - reward_mix) * shared + reward_mix * local).astype(np.float32)


def follower_speed_gains(state, n_agents: int, weight: float, distance: float) -> np.ndarray:
    """``(B, C)``: ``w · Σ_j a_j · 1 s`` over the valid vehicles j ≠ i, any lane, whose position lies within
    ``distance`` metres behind CAV slot i on the ring (0 < s_i - s_j <= distance, wrapped); ``a_j`` [m/s²]
    is j's current acceleration, so each term is the speed j gains (or, braking, loses) in one second,
    weighted like a speed in the reward. It is MOBIL's politeness term (Kesting et al. 2007: the
    acceleration changes of the new and the old follower) as a reward: a cut-in that makes the new follower
    brake costs the CAV that cuts in, leaving a lane to a faster follower that then accelerates pays.
    Accelerations, not speed deficits: a queue that a CAV has just overtaken is behind it and slow, but it
    does not brake because of it (a deficit-based term charged the overtaking CAV for that queue).
    ``weight`` w [s/m], ``distance`` [m].

    >>> from cavshield.env.scenarios.freeway import FreewayConfig, initial_state
    >>> s = initial_state(FreewayConfig(n_vehicles=6, cav_ratio=0.5, density=0.3), 1, np.random.default_rng(0))
    >>> follower_speed_gains(s, 3, 0.5, 0.0).tolist()   # nobody within 0 m
    [[0.0, 0.0, 0.0]]
    """
    s = np.asarray(state.s, dtype=np.float64)
    length = np.asarray(state.road_length, dtype=np.float64).reshape(-1, 1, 1)
    behind = np.mod(s[:, :n_agents, None] - s[:, None, :], length)  # (B, C, N) ring distance of j behind i
    counted = (behind > 0) & (behind <= distance) & np.asarray(state.valid, dtype=bool)[:, None, :]
    gain = weight * np.asarray(state.accel, dtype=np.float64) * 1.0  # [s/m] × [m/s²] × 1 s
    return np.where(counted, gain[:, None, :], 0.0).sum(axis=-1)


def extra_features(args: Args) -> int:
    """Features the planner appends to the environment's observation (``policy_features``)."""
    from cavshield.planner.incentive_features import INCENTIVE_SIZE

    return INCENTIVE_SIZE * int(args.incentive_features) + int(args.time_feature)


def reward_baseline(buffer) -> float:
    """Mean stored per-CAV training reward over the valid agent slots of the filled rows."""
    rewards = buffer.data["reward"][: buffer.size]
    mask = buffer.data["mask"][: buffer.size]
    return float(rewards[mask].mean()) if mask.any() else 0.0


def prior_proposals(args: Args, features: np.ndarray) -> np.ndarray:
    """``(...)`` int64 actions of the rule of ``args.policy_prior`` (``mobil`` when ``none``: the exploration
    guide) on the networks' input ``features`` ``(..., F')`` (:func:`cavshield.planner.incentive_features.policy_features`: the
    observation first; with ``time_feature`` the remaining episode fraction last, from which ``speed-gain``
    reads the time left τ = (T - t) Δt)."""
    if args.policy_prior == "speed-gain":
        from cavshield.planner.speed_gain import speed_gain_proposals

        remaining = np.round(np.asarray(features[..., -1], dtype=np.float64) * args.steps) * args.decision_period
        return speed_gain_proposals(features, remaining, threshold=args.prior_gain_threshold)
    return mobil_proposals(features, threshold=args.prior_threshold)


def prior_logit_bias(args: Args, features: np.ndarray, prior_actions: np.ndarray | None = None) -> np.ndarray | None:
    """``(..., 3)`` float32 ``β · onehot(prior action)`` added to the actor's logits (``Args.prior_bonus``) for the
    networks' input ``features`` ``(..., F')`` (``prior_actions``: the prior's actions on them, if already
    computed); None when β = 0 or there is no prior."""
    if args.prior_bonus <= 0 or args.policy_prior == "none":
        return None
    actions = prior_proposals(args, features) if prior_actions is None else np.asarray(prior_actions)
    bias = np.zeros(actions.shape + (3,), dtype=np.float32)
    np.put_along_axis(bias, actions[..., None], np.float32(args.prior_bonus), axis=-1)
    return bias


def episode_seed(seed: int, episode: int) -> int:
    """Reset seed of training episode ``episode`` (independent streams per (seed, episode))."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


# ================================== environment =========================================================
def make_env(args: Args, batch_size: int | None = None, seed: int | None = None, shielded: bool | None = None):
    """The batched freeway environment of ``args`` (``cavshield.env.agents.batched.BatchedEnv``, TEAM.md U1)."""
    from cavshield.env.agents.batched import BatchedEnv
    from cavshield.env.scenarios.freeway import FreewayConfig
    from cavshield.env.sensing.observation import ObservationConfig
    from cavshield.env.simulator import SimConfig

    freeway = FreewayConfig(
        n_vehicles=args.n_vehicles, cav_ratio=args.cav_ratio, density=args.density, n_lanes=args.n_lanes
    )
    sim = SimConfig(decision_period=args.decision_period, n_lanes=args.n_lanes)
    kwargs: dict[str, Any] = dict(
        freeway=freeway,
        sim=sim,
        batch_size=batch_size or args.num_envs,
        seed=args.seed if seed is None else seed,
        shielded=args.shielded if shielded is None else shielded,
        observation=ObservationConfig(),
        episode_steps=args.steps,
        terminate_on_collision=args.terminate_on_collision,
        collision_penalty=args.collision_penalty,
    )
    if args.reward_weight is not None:
        kwargs["reward_weight"] = args.reward_weight
    return BatchedEnv(**kwargs)


# ================================== training ============================================================
class Learner:
    """Actor, critic, their targets and optimisers; ``update`` is one gradient step on a minibatch."""

    def __init__(self, args: Args, obs_size: int) -> None:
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


def select_actions(
    actor,
    obs_features,
    prev_action,
    start,
    state,
    epsilon: float,
    rng: np.random.Generator,
    guide: np.ndarray | None = None,
    guide_fraction: float = 0.0,
    logit_bias: np.ndarray | None = None,
):
    """ε-greedy proposals ``(E, C)`` int64 and the actor's next recurrent state.

    The greedy action is ``argmax π(o^i)`` of the shared actor after its state was reset where
    ``start``; with probability ε (independently per CAV) an exploratory action replaces it: with
    probability ``guide_fraction`` the ``guide`` action ``(E, C)`` (``Args.explore_guide``), else a uniform
    one of A. All kinds are *proposals*: the shielded environment maps every one through Φ before
    executing it. ``logit_bias`` ``(E, C, 3)`` is added to the logits before the argmax (``Args.prior_bonus``).
    """
    import torch

    with torch.no_grad():
        logits, state = actor(
            torch.from_numpy(obs_features)[None],
            torch.from_numpy(prev_action)[None],
            torch.from_numpy(start)[None],
            state,
        )
    logits = logits[0] if logit_bias is None else logits[0] + torch.from_numpy(logit_bias)
    greedy = logits.argmax(-1).numpy().astype(np.int64)
    random_action = rng.integers(0, 3, size=greedy.shape)
    explore = rng.random(greedy.shape) < epsilon
    if guide is not None and guide_fraction > 0:
        random_action = np.where(rng.random(greedy.shape) < guide_fraction, guide, random_action)
    return np.where(explore, random_action, greedy), state


def checkpoint_payload(args: Args, learner: Learner, counters: dict, rng: np.random.Generator) -> dict:
    """Everything an exact resume needs except the replay buffer (stored next to it)."""
    import torch

    from cavshield.planner.checkpoint import CHECKPOINT_FORMAT

    return {
        "format": CHECKPOINT_FORMAT,
        "kind": "train",
        "args": dataclasses.asdict(args),
        "obs_size": args.obs_size,
        "n_agents": args.n_agents,
        "hidden_size": args.hidden_size,
        "learner": learner.state_dict(),
        "counters": dict(counters),
        "numpy_rng": json.dumps(rng.bit_generator.state),
        "torch_rng": torch.get_rng_state(),
    }


def save_checkpoint(
    run_dir: Path, args: Args, learner: Learner, buffer, counters: dict, rng: np.random.Generator
) -> None:
    """Write ``buffer.pt`` then ``checkpoint.pt`` atomically; both carry the step they belong to."""
    from cavshield.planner.checkpoint import CHECKPOINT_FORMAT, save_atomic, to_tensor_tree

    if args.save_buffer:
        save_atomic(
            {
                "format": CHECKPOINT_FORMAT,
                "kind": "buffer",
                "global_step": counters["global_step"],
                "buffer": to_tensor_tree(buffer.state_dict()),
            },
            run_dir / BUFFER_FILE,
        )
    save_atomic(checkpoint_payload(args, learner, counters, rng), run_dir / CHECKPOINT_FILE)


def selection_score(
    args: Args, velocity: float, comfort: float, comfort_required: float | None, unsafe: int = 0
) -> float:
    """The validation score that ``best_policy.pt`` maximises (``Args.selection``): ``score``: w·v̄ + c̄;
    ``comfort-constrained``: v̄ - P·max(0, c_req - c̄) - P·u [m/s], an exact penalty (P =
    :data:`COMFORT_SHORTFALL_PENALTY`) that ranks the policies meeting c_req by their speed and those short
    of it below them, by their shortfall; u unsafe actions executed on validation (possible only without
    the shield, MADDPG) rank a policy below every safe one.

    >>> a = Args(out="/dev/null")
    >>> selection_score(a, 22.40, 2.9840, 2.9835), round(selection_score(a, 22.45, 2.9830, 2.9835), 6)
    (22.4, 21.95)
    """
    if args.selection == "score":
        return args.selection_weight * velocity + comfort
    if comfort_required is None:
        raise ValueError("the comfort-constrained selection needs the required comfort")
    return velocity - COMFORT_SHORTFALL_PENALTY * (max(0.0, comfort_required - comfort) + unsafe)


def validation_env(args: Args, env_factory: Callable[..., Any] | None = None, shielded: bool | None = None):
    """``(env, num_envs)``: the validation scenarios' environment (``eval_seed``; shielded as in training
    unless ``shielded`` says otherwise)."""
    num_envs = min(EVAL_NUM_ENVS, args.eval_episodes)
    return (env_factory or make_env)(args, batch_size=num_envs, seed=args.eval_seed, shielded=shielded), num_envs


def required_comfort(args: Args, env_factory: Callable[..., Any] | None = None) -> float | None:
    """c_req of the ``comfort-constrained`` selection: the comfort of ``selection_reference`` on the
    validation scenarios plus ``selection_margin``; None for the ``score`` selection. The reference runs
    shielded, as ``cavshield evaluate`` runs the baselines, also when the validated policy does not
    (MADDPG: unshielded gap acceptance collides and brakes hard, which would set the bar at 2.94)."""
    if args.selection != "comfort-constrained":
        return None
    from cavshield.planner.baselines import build_baseline
    from cavshield.planner.evaluate import BaselinePolicy, rollout

    env, num_envs = validation_env(args, env_factory, shielded=True)
    reference = BaselinePolicy(
        build_baseline(args.selection_reference, int(env.n_agents), args.n_lanes, args.steps, args.decision_period)
    )
    metrics = rollout(env, reference, args.eval_episodes, args.steps, num_envs, args.eval_seed, args.density)
    return float(metrics["comfort"]) + args.selection_margin


def validate(
    args: Args, actor, env_factory: Callable[..., Any] | None = None, comfort_required: float | None = None
) -> dict[str, Any]:
    """Metrics of the greedy ``actor`` on the validation scenarios (``Args.eval_episodes``, ``eval_seed``,
    shielded as in training) plus its :func:`selection_score` ``score``. ``comfort_required``: the bar of
    :func:`required_comfort`, computed here when not given (``main`` computes it once per run)."""
    from cavshield.planner.evaluate import PlannerPolicy, rollout

    if comfort_required is None:
        comfort_required = required_comfort(args, env_factory)

    env, num_envs = validation_env(args, env_factory)
    policy = PlannerPolicy(
        actor, args.algo, args.steps if args.time_feature else None, args.incentive_features, prior_args=args
    )
    metrics = rollout(env, policy, args.eval_episodes, args.steps, num_envs, args.eval_seed, args.density)
    metrics["score"] = selection_score(
        args, metrics["average_velocity_mps"], metrics["comfort"], comfort_required, int(metrics["unsafe_actions"])
    )
    return metrics


def save_best_policy(run_dir: Path, args: Args, learner: Learner, metrics: dict, episode: int) -> None:
    """Write the actor as ``best_policy.pt`` (atomically), in the layout ``cavshield.planner.evaluate.load_policy`` reads."""
    from cavshield.planner.checkpoint import CHECKPOINT_FORMAT, save_atomic

    save_atomic(
        {
            "format": CHECKPOINT_FORMAT,
            "kind": "policy",
            "args": dataclasses.asdict(args),
            "obs_size": args.obs_size,
            "n_agents": args.n_agents,
            "hidden_size": args.hidden_size,
            "learner": {"actor": learner.actor.state_dict()},
            "episode": episode,
            "validation": {k: float(v) for k, v in metrics.items() if isinstance(v, (int, float))},
        },
        run_dir / BEST_POLICY_FILE,
    )


def check_resume_compatible(saved: dict, args: Args) -> None:
    """Raise ``CheckpointError`` naming the first field on which a resumed run would differ."""
    from cavshield.planner.checkpoint import CheckpointError

    for name in RESUME_FIXED_FIELDS:
        if saved.get(name) != getattr(args, name):
            raise CheckpointError(
                f"cannot resume: checkpoint has {name}={saved.get(name)!r}, this run has {name}={getattr(args, name)!r}"
            )


def main(args: Args, env_factory: Callable[[Args], Any] | None = None) -> dict:
    """Train; returns a summary dict (also written to ``out/summary.json``)."""
    import torch
    from tqdm import tqdm

    from cavshield.planner.buffer import SequenceReplayBuffer
    from cavshield.planner.checkpoint import CheckpointError, load_checkpoint, to_numpy_tree
    from cavshield.planner.logger import ScalarLogger, plot_reward_curve, truncate_scalars
    from cavshield.shield.files import write_text_atomic

    torch.set_num_threads(args.torch_threads)
    run_dir = Path(args.out)
    if not args.resume and (run_dir / CHECKPOINT_FILE).exists():
        raise ValueError(f"{run_dir} already holds a checkpoint; pass --resume or choose another --out")
    run_dir.mkdir(parents=True, exist_ok=True)

    # ---- seeding -----------------------------------------------------------------------------------------
    rng = np.random.default_rng(args.seed)
    torch.manual_seed(args.seed)

    # ---- environment -------------------------------------------------------------------------------------
    env = (env_factory or make_env)(args)
    args.n_agents, args.obs_size = int(env.n_agents), int(env.obs_size) + extra_features(args)
    if args.n_agents == 0:
        raise ValueError(
            f"the scenario has no CAV (cav_ratio={args.cav_ratio}, n_vehicles={args.n_vehicles}): nothing to train"
        )
    decoding = [
        name
        for name, on in (
            ("incentive_features", args.incentive_features),
            ("policy_prior", args.policy_prior != "none"),
            ("explore_guide", args.explore_guide > 0),
        )
        if on
    ]
    from cavshield.env.sensing.observation import OBS_SIZE

    if decoding and int(env.obs_size) != OBS_SIZE:
        raise ValueError(
            f"{', '.join(decoding)} decode the freeway observation layout (F = {OBS_SIZE}, "
            f"cavshield.env.sensing.observation), this environment has F = {env.obs_size}; switch them off"
        )

    # ---- agent and replay buffer -------------------------------------------------------------------------
    learner = Learner(args, args.obs_size)
    buffer = SequenceReplayBuffer(args.buffer_size, args.num_envs, args.n_agents, args.obs_size)
    counters = {
        "global_step": 0,
        "episode": 0,
        "wall_time": 0.0,
        "cpu_time": 0.0,
        "unsafe_total": 0,
        "collisions_total": 0,
        "best_score": -math.inf,
        "best_episode": 0,
    }

    if args.resume:
        saved = load_checkpoint(run_dir / CHECKPOINT_FILE)
        check_resume_compatible(saved["args"], args)
        if saved["obs_size"] != args.obs_size or saved["n_agents"] != args.n_agents:
            raise CheckpointError(
                f"cannot resume: checkpoint has obs_size={saved['obs_size']}, "
                f"n_agents={saved['n_agents']}, the environment {args.obs_size}, {args.n_agents}"
            )
        learner.load_state_dict(saved["learner"])
        counters = dict(saved["counters"])
        rng.bit_generator.state = json.loads(saved["numpy_rng"])
        torch.set_rng_state(saved["torch_rng"])
        if args.save_buffer:
            stored = load_checkpoint(run_dir / BUFFER_FILE)
            if stored["global_step"] != counters["global_step"]:
                raise CheckpointError("cannot resume: buffer.pt and checkpoint.pt belong to different steps")
            buffer.load_state_dict(to_numpy_tree(stored["buffer"]))
        truncate_scalars(run_dir, counters["global_step"])
        truncate_episodes_csv(run_dir / EPISODES_FILE, counters["episode"])

    logger = ScalarLogger(run_dir, tensorboard=args.tensorboard)
    if counters["global_step"] == 0:
        logger.hyperparameters(dataclasses.asdict(args))
    episodes_csv = open(run_dir / EPISODES_FILE, "a", encoding="utf-8")
    if counters["episode"] == 0:
        episodes_csv.write(",".join(EPISODE_COLUMNS) + "\n")

    exploration_steps = int(args.exploration_fraction * args.total_steps)
    last_checkpoint = counters["global_step"]
    episodes_this_run = 0
    t_started = time.perf_counter() - counters["wall_time"]
    cpu_started = time.process_time() - counters.get("cpu_time", 0.0)  # CPU seconds of this process (all threads)
    # the selection's comfort bar, from the reference policy on the validation scenarios (deterministic, so a
    # resumed run computes the same value)
    comfort_required = required_comfort(args, env_factory) if args.eval_every else None
    bar = tqdm(
        total=args.episodes,
        initial=counters["episode"],
        disable=not args.progress,
        desc=f"train {args.algo}",
        unit="ep",
        dynamic_ncols=True,
    )
    losses: dict[str, float] = {}
    while counters["episode"] < args.episodes:
        episode = counters["episode"]
        # ---- one training episode: every environment from a reset, `steps` decisions -----------------------
        obs = env.reset(seed=episode_seed(args.seed, episode))
        episode_step = np.zeros(args.num_envs, dtype=np.int64)  # decisions taken in each env's episode
        state = learner.actor.initial_state(args.num_envs, args.n_agents)
        prev_action = np.full((args.num_envs, args.n_agents), -1, dtype=np.int64)
        start = np.ones(args.num_envs, dtype=bool)
        running_return = np.zeros(args.num_envs)
        finished_returns: list[float] = []
        sums = {
            "speed": 0.0,
            "comfort": 0.0,
            "unsafe": 0,
            "changed": 0,
            "proposals": 0,
            "collisions": 0,
            "emergency": 0,
            "min_headway": math.inf,
        }
        for t in range(args.steps):
            epsilon = linear_schedule(args.start_e, args.end_e, exploration_steps, counters["global_step"])
            features = policy_features(
                obs.features, episode_step, args.incentive_features, args.steps if args.time_feature else None
            )
            prior_action = (
                prior_proposals(args, features)
                if args.explore_guide > 0 or (args.prior_bonus > 0 and args.policy_prior != "none")
                else None
            )
            guide = prior_action if args.explore_guide > 0 else None
            proposed, state = select_actions(
                learner.actor,
                features,
                prev_action,
                start,
                state,
                epsilon,
                rng,
                guide,
                args.explore_guide,
                prior_logit_bias(args, features, prior_action),
            )
            next_obs, reward, terminated, truncated, info = env.step(proposed)
            collision = np.asarray(info["collision"], dtype=bool)
            reward = np.asarray(reward, dtype=np.float64)  # the env subtracts collision_penalty
            terminated = np.asarray(terminated, dtype=bool)
            truncated = np.asarray(truncated, dtype=bool) | (t == args.steps - 1)
            executed = np.asarray(info["executed_action"], dtype=np.int64)
            changed = np.asarray(info["shield_changed"], dtype=bool)
            unsafe = np.asarray(info["unsafe"], dtype=np.int64)
            buffer.add(
                features=features,
                mask=obs.mask,
                proposed=proposed,
                executed=executed,
                changed=changed,
                prev_action=prev_action,
                start=start,
                reward=agent_rewards(
                    reward, env, executed, args.reward_mix, args.reward_politeness, args.politeness_range
                ),
                terminated=terminated,
                truncated=truncated,
                unsafe=unsafe,
            )
            done = terminated | truncated
            # ---- statistics ------------------------------------------------------------------------------
            valid = np.asarray(obs.mask, dtype=bool)
            running_return += reward
            finished_returns += running_return[done].tolist()
            running_return[done] = 0.0
            sums["speed"] += float(np.mean(info["mean_speed"]))
            sums["comfort"] += float(np.mean(info["comfort"]))
            sums["unsafe"] += int(unsafe[valid].sum())
            sums["changed"] += int(changed[valid].sum())
            sums["proposals"] += int(valid.sum())
            sums["collisions"] += int(collision.sum())
            sums["emergency"] += int(np.asarray(info["emergency"], dtype=bool)[valid].sum())
            sums["min_headway"] = min(sums["min_headway"], float(np.min(info["min_headway"])))
            # ---- next step: recurrent state reset where an episode ended ---------------------------------
            prev_action = np.where(done[:, None], -1, executed)
            start = done.copy()
            episode_step = np.where(done, 0, episode_step + 1)
            obs = next_obs
            counters["global_step"] += 1
            # ---- learning --------------------------------------------------------------------------------
            if (
                counters["global_step"] > args.learning_starts
                and counters["global_step"] % args.train_frequency == 0
                and buffer.can_sample(args.sequence_length)
            ):
                if args.reward_centering and learner.updates == 0:
                    learner.reward_offset = reward_baseline(buffer)
                warming_up = counters["global_step"] <= args.prior_warmup * args.total_steps
                margin = math.inf if warming_up else None
                for _ in range(args.updates_per_train):
                    losses = learner.update(
                        buffer.sample(windows_per_batch(args.batch_size, args.n_agents), args.sequence_length, rng),
                        margin,
                    )
                if learner.updates % 10 == 0:
                    for key, value in losses.items():
                        logger.scalar(key, value, counters["global_step"])
        # ---- end of episode: log, checkpoint ---------------------------------------------------------------
        counters["episode"] += 1
        counters["unsafe_total"] += sums["unsafe"]
        counters["collisions_total"] += sums["collisions"]
        step = counters["global_step"]
        row = {
            "episode": counters["episode"],
            "global_step": step,
            "episodic_return": float(np.mean(finished_returns)) if finished_returns else float("nan"),
            "mean_speed": sums["speed"] / args.steps,
            "comfort": sums["comfort"] / args.steps,
            "unsafe": sums["unsafe"],
            "intervention_rate": sums["changed"] / max(1, sums["proposals"]),
            "collisions": sums["collisions"],
            "emergency": sums["emergency"],
            "min_headway": sums["min_headway"],
            "epsilon": epsilon,
        }
        logger.scalar("charts/episodic_return", row["episodic_return"], step)
        logger.scalar("charts/mean_speed", row["mean_speed"], step)
        logger.scalar("charts/comfort", row["comfort"], step)
        logger.scalar("charts/epsilon", epsilon, step)
        logger.scalar("shield/intervention_rate", row["intervention_rate"], step)
        logger.scalar("shield/unsafe_actions", row["unsafe"], step)
        logger.scalar("shield/emergency_stops", row["emergency"], step)
        logger.scalar("safety/collisions", row["collisions"], step)
        logger.scalar("safety/min_headway", row["min_headway"], step)
        episodes_csv.write(
            ",".join(repr(row[c]) if isinstance(row[c], float) else str(row[c]) for c in EPISODE_COLUMNS) + "\n"
        )
        episodes_csv.flush()
        counters["wall_time"] = time.perf_counter() - t_started
        counters["cpu_time"] = time.process_time() - cpu_started
        logger.scalar("perf/steps_per_second", step * args.num_envs / max(1e-9, counters["wall_time"]), step)
        bar.update(1)
        bar.set_postfix(
            R=f"{row['episodic_return']:.2f}",
            v=f"{row['mean_speed']:.2f}",
            c=f"{row['comfort']:.2f}",
            unsafe=row["unsafe"],
            eps=f"{epsilon:.2f}",
        )
        episodes_this_run += 1
        if args.eval_every and (counters["episode"] % args.eval_every == 0 or counters["episode"] == args.episodes):
            validation = validate(args, learner.actor, env_factory, comfort_required)
            for key in ("average_velocity_mps", "comfort", "lane_changes", "unsafe_actions", "score"):
                logger.scalar(f"eval/{key}", float(validation[key]), step)
            if comfort_required is not None:
                logger.scalar("eval/comfort_required", comfort_required, step)
            if validation["score"] > counters.get("best_score", -math.inf):
                counters["best_score"], counters["best_episode"] = float(validation["score"]), counters["episode"]
                save_best_policy(run_dir, args, learner, validation, counters["episode"])
        stopping = args.stop_after_episodes is not None and episodes_this_run >= args.stop_after_episodes
        if step - last_checkpoint >= args.checkpoint_every or counters["episode"] == args.episodes or stopping:
            logger.flush()
            save_checkpoint(run_dir, args, learner, buffer, counters, rng)
            last_checkpoint = step
        if stopping:
            break
    bar.close()
    logger.close()
    episodes_csv.close()
    summary = {
        "algo": args.algo,
        "episodes": counters["episode"],
        "global_step": counters["global_step"],
        "transitions": counters["global_step"] * args.num_envs,
        "updates": learner.updates,
        "unsafe_total": counters["unsafe_total"],
        "collisions_total": counters["collisions_total"],
        "wall_time_s": counters["wall_time"],
        "cpu_time_s": counters["cpu_time"],
        "obs_size": args.obs_size,
        "n_agents": args.n_agents,
    }
    if args.eval_every:
        summary.update(best_validation_score=counters["best_score"], best_episode=counters["best_episode"])
    plot_reward_curve(run_dir, title=f"{args.algo}: ρ={args.density}, CAV ratio {args.cav_ratio}")
    write_text_atomic(run_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary


#: Columns of ``episodes.csv`` (one row per training episode).
EPISODE_COLUMNS = (
    "episode",
    "global_step",
    "episodic_return",
    "mean_speed",
    "comfort",
    "unsafe",
    "intervention_rate",
    "collisions",
    "emergency",
    "min_headway",
    "epsilon",
)


def truncate_episodes_csv(path: Path, episodes: int) -> None:
    """Keep the header and the first ``episodes`` rows (drop a killed run's tail past its checkpoint)."""
    from cavshield.shield.files import write_text_atomic

    if not path.exists():
        return
    lines = path.read_text(encoding="utf-8").splitlines()
    write_text_atomic(path, "\n".join(lines[: 1 + episodes]) + "\n")


# ================================== command line =========================================================
def _recording(action_class):
    """``action_class`` that also records its ``dest`` in ``namespace.explicit_fields`` (flags given on the
    command line, which a ``--preset`` must not override)."""

    class Recording(action_class):
        def __call__(self, parser, namespace, values, option_string=None):
            super().__call__(parser, namespace, values, option_string)
            namespace.explicit_fields = set(getattr(namespace, "explicit_fields", set())) | {self.dest}

    return Recording


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """One ``--flag`` per ``Args`` field (``--cav-ratio`` for ``cav_ratio``), help from the docstrings, and
    ``--preset`` (:data:`PRESETS`)."""
    docs = field_docs()
    parser.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default="default",
        help="start from a named configuration, then apply the other flags: 'default' (the Args "
        "defaults) or 'paper' (the paper's hyper-parameter table and Algorithm 1 as written: "
        + ", ".join(f"{k}={v}" for k, v in PRESETS["paper"].items())
        + ")",
    )
    for field in dataclasses.fields(Args):
        if field.name in ("n_agents", "obs_size"):
            continue
        flag = "--" + field.name.replace("_", "-")
        default = field.default
        help_text = docs.get(field.name, "") + f" (default: {default})"
        store = _recording(argparse._StoreAction)
        if field.type in ("bool", bool):
            parser.add_argument(
                flag, default=default, action=_recording(argparse.BooleanOptionalAction), help=help_text
            )
        elif field.type in ("int", int):
            parser.add_argument(flag, type=int, default=default, action=store, help=help_text)
        elif field.type in ("float", float):
            parser.add_argument(flag, type=float, default=default, action=store, help=help_text)
        elif field.type in ("Optional[float]",):
            parser.add_argument(flag, type=float, default=default, action=store, help=help_text)
        elif field.type in ("Optional[str]",):
            parser.add_argument(flag, type=str, default=default, action=store, help=help_text)
        elif field.type in ("Optional[int]",):
            parser.add_argument(flag, type=int, default=default, action=store, help=help_text)
        else:
            parser.add_argument(flag, type=str, default=default, action=store, help=help_text)


def args_from_namespace(namespace: argparse.Namespace) -> Args:
    """``Args`` from a parsed namespace (unknown attributes such as ``func`` are ignored): the ``--preset``'s
    values for the fields not given on the command line, the flags' values for the others."""
    names = {f.name for f in dataclasses.fields(Args)} - {"n_agents", "obs_size"}
    values = {name: getattr(namespace, name) for name in names if hasattr(namespace, name)}
    preset = getattr(namespace, "preset", "default")
    if preset not in PRESETS:
        raise ValueError(f"--preset must be one of {sorted(PRESETS)}, got {preset!r}")
    explicit = getattr(namespace, "explicit_fields", set())
    values.update({name: value for name, value in PRESETS[preset].items() if name not in explicit})
    return Args(**values)


def field_docs() -> dict[str, str]:
    """Docstring under each ``Args`` field, read from this file's source."""
    import ast
    import inspect

    tree = ast.parse(inspect.getsource(Args))
    docs: dict[str, str] = {}
    body = tree.body[0].body  # type: ignore[attr-defined]
    for node, following in zip(body, body[1:]):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(following, ast.Expr)
            and isinstance(following.value, ast.Constant)
            and isinstance(following.value.value, str)
        ):
            docs[node.target.id] = " ".join(following.value.value.split())  # type: ignore[union-attr]
    return docs


if __name__ == "__main__":
    cli = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(cli)
    result = main(args_from_namespace(cli.parse_args()))
    print(json.dumps(result, indent=2))
