"""Safe actor-critic (Han et al., AAAI-23, Algorithm 1) and MADDPG, for CAV lane-behaviour planning.

Read top to bottom (CleanRL style): ``Args``, then ``main(args)``. The parts have modules of their own, as
in Stable-Baselines3: ``learner`` (the gradient step), ``losses`` (its terms), ``prior`` (the policy prior),
``exploration`` (ε-greedy acting), ``rewards`` (per-CAV reward), ``selection`` (validation, model
selection), ``environments``, ``checkpoint`` and ``logger`` (the run's files), ``args_checks`` (the checks of
``Args``) and ``presets`` (``--preset``), all in ``cavshield.planner``.

Algorithm 1 made practical:
- ``E`` environments (``cavshield.env.agents.batched.BatchedEnv``) are stepped as one batch; one step is one
  decision period. Every CAV proposes a behaviour in A = {KL, CL, CR}: with probability ε a random one, else
  the greedy action of the shared recurrent actor π(o^i). With ``--algo safe-ac`` the environment passes
  *every* proposal through the safe action mapping Φ (``shielded=True``); the replay buffer stores the
  proposed action, the executed action Φ(a) and whether Φ changed it. ``--algo maddpg`` is the same learner
  without the shield: a collision is penalised and ends the episode (the paper's MADDPG baseline).
- Critic: centralised recurrent Q^i(o, a) (``cavshield.planner.networks``), Bellman loss with target networks,
  ``y = r + γ (1 - terminated) Q'(o', π'(o'))`` with the target actor's greedy actions.
- Actor: decentralised recurrent π(o^i), updated through the critic with a straight-through Gumbel-softmax
  relaxation of its discrete action (Lowe et al. 2017; ``--preset paper``), by default with the greedy
  update instead: cross-entropy towards the critic's best action, kept at the prior's action
  (``policy_prior``) unless the critic's best beats it by more than κ, the actor a residual policy on that
  prior (``prior_bonus``).
- Sequences: minibatches are windows of consecutive steps of one environment (``cavshield.planner.buffer``),
  burn-in without loss, recurrent state reset as ``(1 - start) * h`` at episode boundaries.
- Target networks: ``θ' ← τ θ + (1 - τ) θ'`` every ``target_update_frequency`` gradient steps (τ = 1: hard copy).

Where this departs from the paper is listed in ``planner/LOGGING.md``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from cavshield.planner.args_checks import check_args
from cavshield.planner.checkpoint import BEST_POLICY_FILE, CHECKPOINT_FILE, load_training_state, save_checkpoint
from cavshield.planner.environments import (
    SHIELD_CONFIG_FILE,
    check_task,
    episode_seed,
    extra_features,
    make_env,
    resolved_shield_config,
)
from cavshield.planner.exploration import linear_schedule, select_actions
from cavshield.planner.incentive_features import policy_features
from cavshield.planner.learner import Learner, reward_baseline, windows_per_batch
from cavshield.planner.logger import (
    EPISODE_COLUMNS,
    EPISODES_FILE,
    REWARD_CURVE_FILE,
    SCALARS_FILE,
    EpisodeStatistics,
    ScalarLogger,
    log_episode,
    plot_reward_curve,
    truncate_episodes_csv,
    truncate_scalars,
)
from cavshield.planner.prior import prior_logit_bias, prior_proposals
from cavshield.planner.rewards import agent_rewards
from cavshield.planner.selection import required_comfort, save_best_policy, validate
from cavshield.planner.speed_gain import DEFAULT_THRESHOLD as DEFAULT_GAIN_THRESHOLD


@dataclasses.dataclass
@dataclasses.dataclass
class Args:
    """Training configuration. The defaults are the configuration that trained best here; ``cavshield.planner.presets.PAPER_TABLE``
    (``cavshield train --preset paper``) holds the paper's Table "Safe Actor-Critic Hyperparameters" and
    Algorithm 1 where they differ (README "Defaults": each departure and its measured effect)."""

    # --- run ---------------------------------------------------------------------------------------------------------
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

    # --- scenario, reward and observation (freeway ring road, cavshield.env.scenarios.freeway) -----------------------
    scenario: str = "freeway"
    """Scenario name (cavshield.env.scenarios.registry: freeway, lane-drop, trucks, obstacle-corner)."""
    v2v: str | None = None
    """Shared vision on a road with curves (obstacle-corner): ``on`` (line-of-sight occlusion for the CAVs' sight
    and the shield, shared free-space and obstacle reports), ``off`` (occlusion, own sensors only); None: no
    occlusion (every road known free)."""
    share_vision: bool = True
    """Include the received shared vision (the leaders' processed detections over V2V) in the observation; False
    zeroes it (ObservationConfig.share_vision): the "no shared features" ablation."""
    shared_leaders: bool = False
    """Complete the own-sensor slots ahead (own, left and right lane) with the nearest vehicle the leaders'
    shared detections report there, where it is nearer than what the own sensors see
    (``cavshield.planner.incentive_features.with_shared_leaders``), before the incentive features and the prior
    rule read them: what the leaders share (a stalled car hidden behind a bend) reaches MOBIL's and speed-gain's
    quantities. Nothing changes where no shared detections are received (``share_vision`` False: the ablation)."""
    cav_ratio: float = 0.6
    """Fraction of the vehicles that are CAVs."""
    cav_controller: str = "cooperative"
    """CAV car following (``cavshield simulate --cav-controller``): ``cooperative`` (the shield-gap law with V2V
    feed-forward, :mod:`cavshield.env.vehicles.cooperative`) or ``idm`` (the HDVs' IDM, the control case)."""
    density: float = 0.3
    """Traffic density ρ [vehicles / 10 m of road, all lanes] (DESIGN.md)."""
    n_vehicles: int = 30
    """Vehicles per environment (CAVs + HDVs)."""
    n_lanes: int = 3
    """Lanes of the freeway."""
    decision_period: float = 1.0  # [s]
    """Time between behaviour decisions (the shield runs every 0.1 s control step inside it)."""
    shield_config: str | None = None
    """Shield configuration: a preset (``paper``, ``realistic``) or a .toml/.json file of ``cavshield verify``'s
    format (:mod:`cavshield.shield.config`); None = ``paper``. Resolved once, stored in the run directory
    (``shield_config.json``) and in every checkpoint; ``cavshield evaluate`` refuses a different one."""
    reward_weight: float | None = 1.0
    """w in r = w·v̄ + c̄ [s/m]; None keeps the environment's default (0.1). With 0.1 a lane change's comfort
    cost outweighs any speed gain within γ = 0.9's horizon, so training collapses to always-KL."""
    reward_mix: float = 1.0
    """λ in [0, 1]: each CAV learns from (1 - λ)·r + λ·(w·v_i + c_i), its own speed and comfort at the end of
    the period mixed into the global reward r (credit assignment); 0 = the paper's global reward."""
    reward_politeness: float = 10.0
    """p >= 0 (with λ > 0): the local part of CAV i's reward also adds ``p · w · Σ_j a_j · 1 s``, the speed the
    vehicles j within ``politeness_range`` metres behind i (any lane) gain or lose in the next second
    (:func:`cavshield.planner.rewards.follower_speed_gains`): MOBIL's politeness factor (Kesting et al. 2007) as credit assignment — a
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

    # --- length ------------------------------------------------------------------------------------------------------
    episodes: int = 60
    """Training episodes; each steps all ``num_envs`` environments for ``steps`` decisions from a reset."""
    steps: int = 60
    """Decision steps per episode (60 × 1 s = one simulated minute)."""
    num_envs: int = 16
    """Environments stepped as one batch."""

    # --- learner (the paper's value in each docstring) ---------------------------------------------------------------
    learning_rate: float = 1e-3
    """Adam learning rate of actor and critic (paper: 0.01)."""
    gamma: float = 0.9
    """Discount factor (paper: 0.9)."""
    n_step: int = 5
    """Steps of the critic's Bellman target (:func:`cavshield.planner.losses.n_step_targets`; 1 = the paper's one-step target). A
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

    # --- policy prior (cavshield.planner.prior) ----------------------------------------------------------------------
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
    episode (:func:`cavshield.planner.speed_gain.speed_gain_proposals`). Chosen on the validation seeds: at
    120 m the rule alone is 0.021–0.035 m/s faster than MOBIL there, at −0.0001 to +0.0008 of gap acceptance's
    comfort."""
    prior_bonus: float = 4.0
    """β ≥ 0: the actor acts on ``logits + β · onehot(prior action)`` (``policy_prior``'s rule on the same input,
    :func:`cavshield.planner.prior.prior_logit_bias`), in training, in its loss and at evaluation — a residual policy on the prior
    (Silver et al. 2018, "Residual Policy Learning"): the untrained actor is the prior exactly, and the network
    learns only where to depart from it. 0 = the actor alone, which imitates the prior's rare lane changes only
    in part. Ignored with ``policy_prior='none'``."""
    change_margin: float = 2.0
    """κ ≥ 0 (``greedy`` actor update only): the actor's target is the critic's best action only if its Q
    exceeds Q of the reference action (KL, or the ``policy_prior``'s action) by more than κ, else the
    reference action — conservative improvement over a baseline (as SPIBB, Laroche et al. 2019, keeps the
    baseline action where the estimated advantage is within the noise; MOBIL's Δa_th and gap acceptance's
    speed-gain threshold play the same role). In the critic's reward units (``reward_weight`` w)."""
    prior_warmup: float = 0.3
    """Fraction of all decision steps at the start of training during which the ``greedy`` actor imitates the
    prior outright (κ = ∞), so that the critic first learns from the prior's own lane changes: an
    off-policy critic trained on keep-lane-heavy data undervalues the changes it has rarely seen executed,
    and a finite κ from the start can lock the actor into keep-lane (SPIBB improves on a baseline with
    data the baseline collected)."""

    # --- exploration and update schedule -----------------------------------------------------------------------------
    explore_guide: float = 0.5
    """Fraction of the ε-exploration proposals taken from the incentive guide (the ``policy_prior``'s rule,
    :func:`cavshield.planner.prior.prior_proposals`; MOBIL on the CAV's own observation when the prior is ``none``) instead of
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

    # --- validation and model selection (cavshield.planner.selection) ------------------------------------------------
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
    """How ``best_policy.pt`` is chosen among the validated policies (:func:`cavshield.planner.selection.selection_score`): ``score``, the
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

    # --- checkpoints and logging -------------------------------------------------------------------------------------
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
    shield_config_values: str | None = None
    """The resolved shield configuration: JSON of ``ShieldConfig.to_dict()`` of ``shield_config`` (a string, so
    that a checkpoint's ``args`` hold plain values only)."""

    def __post_init__(self) -> None:
        """Check every field (:func:`cavshield.planner.args_checks.check_args`), then default ``out``."""
        check_args(self)
        if self.out is None:
            self.out = f"runs/{self.algo}-seed{self.seed}"

    @property
    def total_steps(self) -> int:
        """Batch decision steps of the whole run."""
        return self.episodes * self.steps

    @property
    def shielded(self) -> bool:
        """Whether Φ filters every executed action."""
        return self.algo == "safe-ac"


#: Summary of a finished run (JSON).
SUMMARY_FILE = "summary.json"
#: Files a run writes before its first checkpoint (logs, the best validated policy, the summary).
RUN_FILES = (EPISODES_FILE, SCALARS_FILE, BEST_POLICY_FILE, REWARD_CURVE_FILE, SUMMARY_FILE)


def discard_unfinished_start(run_dir: Path) -> None:
    """Delete the :data:`RUN_FILES` of ``run_dir``, which holds no checkpoint: they belong to a start that was
    killed before its first checkpoint, and a fresh start must not append to (or select from) them."""
    for name in RUN_FILES:
        (run_dir / name).unlink(missing_ok=True)


def main(args: Args, env_factory: Callable[[Args], Any] | None = None) -> dict:
    """Train; returns a summary dict (also written to ``out/summary.json``). A run directory without a
    checkpoint starts afresh (:func:`discard_unfinished_start`); one with a checkpoint needs ``resume``."""
    import torch
    from tqdm import tqdm

    from cavshield.planner.buffer import SequenceReplayBuffer
    from cavshield.shield.files import write_text_atomic

    torch.set_num_threads(args.torch_threads)
    run_dir = Path(args.out)
    if not args.resume and (run_dir / CHECKPOINT_FILE).exists():
        raise ValueError(f"{run_dir} already holds a checkpoint; pass --resume or choose another --out")
    run_dir.mkdir(parents=True, exist_ok=True)
    if not (run_dir / CHECKPOINT_FILE).exists():
        discard_unfinished_start(run_dir)

    # ---- seeding -----------------------------------------------------------------------------------------
    rng = np.random.default_rng(args.seed)
    torch.manual_seed(args.seed)

    # ---- environment -------------------------------------------------------------------------------------
    args.shield_config_values = json.dumps(resolved_shield_config(args).to_dict(), sort_keys=True)
    write_text_atomic(run_dir / SHIELD_CONFIG_FILE, json.dumps(json.loads(args.shield_config_values), indent=2) + "\n")
    env = (env_factory or make_env)(args)
    args.n_agents, args.obs_size = int(env.n_agents), int(env.obs_size) + extra_features(args)
    check_task(args, env)

    # ---- agent and replay buffer -------------------------------------------------------------------------
    learner = Learner(args, args.obs_size)
    buffer = SequenceReplayBuffer(args.buffer_size, args.num_envs, args.n_agents, args.obs_size)
    counters: dict[str, Any] = dict(global_step=0, episode=0, wall_time=0.0, cpu_time=0.0, unsafe_total=0)
    counters.update(collisions_total=0, best_score=-math.inf, best_episode=0)

    if args.resume:
        counters = load_training_state(run_dir, args, learner, buffer, rng)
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
    bar = tqdm(total=args.episodes, initial=counters["episode"], disable=not args.progress, unit="ep")
    bar.set_description(f"train {args.algo}")
    losses: dict[str, float] = {}
    while counters["episode"] < args.episodes:
        episode = counters["episode"]
        # ---- one training episode: every environment from a reset, `steps` decisions -----------------------
        obs = env.reset(seed=episode_seed(args.seed, episode))
        episode_step = np.zeros(args.num_envs, dtype=np.int64)  # decisions taken in each env's episode
        state = learner.actor.initial_state(args.num_envs, args.n_agents)
        prev_action = np.full((args.num_envs, args.n_agents), -1, dtype=np.int64)
        start = np.ones(args.num_envs, dtype=bool)
        statistics = EpisodeStatistics(args.num_envs)
        for t in range(args.steps):
            epsilon = linear_schedule(args.start_e, args.end_e, exploration_steps, counters["global_step"])
            features = policy_features(
                obs.features,
                episode_step,
                args.incentive_features,
                args.steps if args.time_feature else None,
                args.shared_leaders,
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
            statistics.add(obs.mask, reward, done, info, unsafe, changed, collision)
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
        row = statistics.row(counters["episode"], counters["global_step"], args.steps, epsilon)
        counters["unsafe_total"] += row["unsafe"]
        counters["collisions_total"] += row["collisions"]
        step = counters["global_step"]
        log_episode(logger, episodes_csv, row)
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
    write_text_atomic(run_dir / SUMMARY_FILE, json.dumps(summary, indent=2) + "\n")
    return summary
