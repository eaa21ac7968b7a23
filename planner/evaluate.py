"""Evaluate a behaviour planner — a trained checkpoint or a rule-based baseline — on the batched freeway.

Every policy is run on the same scenarios (same reset seeds), ``episodes`` episodes of ``steps``
decisions, stepped ``num_envs`` at a time. A trained policy acts greedily (argmax of π); a checkpoint
trained with ``safe-ac`` runs shielded, one trained with ``maddpg`` unshielded (as it was trained);
baselines run shielded by default (their lane choices pass Φ like the learner's, so all policies share
the same shielded longitudinal controller) — ``shielded`` overrides either.

Metrics (names as in the paper, DESIGN.md "Metrics"): average velocity (m/s and mph), comfort, reward,
traffic flow ρ·v̄ (and in vehicles / hour), unsafe actions executed (ground-truth audit), minimum
headway, collisions (any and CAV at fault), lane changes started by CAVs, emergency stops (CAV decision
periods in which Φ applied ES), time lost against free flow (seconds per vehicle and episode) and jam
(vehicle-seconds below 5 m/s per episode, :mod:`cavshield.env.metrics`); and, for paired comparisons between policies on the same scenarios
(``cavshield.planner.frontier``), each episode's mean velocity and comfort (``per_episode_velocity_mps``,
``per_episode_comfort``, in episode order).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from cavshield.planner.environments import episode_seed
from cavshield.planner.prior import prior_logit_bias, saved_prior_args

#: 1 mph in m/s (DESIGN.md).
MPH = 0.44704  # [m/s]


class PlannerPolicy:
    """Greedy recurrent actor from a training checkpoint."""

    def __init__(
        self,
        actor,
        algo: str,
        time_horizon: int | None = None,
        incentives: bool = False,
        prior_args=None,
        shared_leaders: bool = False,
    ) -> None:
        """``time_horizon``: the training episode length T of a policy trained with ``--time-feature``
        (its observation ends with the remaining fraction of the episode), else None; ``incentives``:
        trained with ``--incentive-features`` (``cavshield.planner.incentive_features``); ``prior_args``: the
        training fields whose ``prior_bonus`` β and ``policy_prior`` make the actor a residual policy on the
        prior (:func:`cavshield.planner.prior.prior_logit_bias`, :func:`cavshield.planner.prior.saved_prior_args`;
        None or β = 0: the actor alone); ``shared_leaders``: trained with ``--shared-leaders``
        (:func:`cavshield.planner.incentive_features.with_shared_leaders`)."""
        self.actor, self.algo, self.name = actor, algo, f"checkpoint:{algo}"
        from cavshield.planner.incentive_features import EpisodeClock

        self.time_horizon, self.incentives, self.prior_args = time_horizon, bool(incentives), prior_args
        self.shared_leaders = bool(shared_leaders)
        self.state = None
        self.clock = EpisodeClock()

    def reset(self, batch_size: int) -> None:
        """Zero recurrent state and episode clocks."""
        self.state = None
        self.clock.reset(batch_size)

    def act(self, env, obs, start, prev_action) -> np.ndarray:
        """Greedy proposals ``(B, C)``."""
        import torch

        from cavshield.planner.incentive_features import policy_features

        features = policy_features(
            obs.features, self.clock.tick(start), self.incentives, self.time_horizon, self.shared_leaders
        )
        with torch.inference_mode():
            logits, self.state = self.actor(
                torch.from_numpy(np.ascontiguousarray(features))[None],
                torch.from_numpy(prev_action)[None],
                torch.from_numpy(start)[None],
                self.state,
            )
        logits = logits[0]
        if self.prior_args is not None:
            bias = prior_logit_bias(self.prior_args, features)
            logits = logits if bias is None else logits + torch.from_numpy(bias)
        return logits.argmax(-1).numpy().astype(np.int64)


class BaselinePolicy:
    """Adapter giving a baseline of ``cavshield.planner.baselines`` the evaluation interface."""

    def __init__(self, baseline) -> None:
        self.baseline, self.name = baseline, baseline.name

    def reset(self, batch_size: int) -> None:
        self.baseline.reset(batch_size)

    def act(self, env, obs, start, prev_action) -> np.ndarray:
        return self.baseline.act(env, obs, start)


def load_policy(path: str):
    """``(PlannerPolicy, saved_args dict)`` from a checkpoint file or a run directory — its ``best_policy.pt``
    (the best validated policy, ``Args.eval_every``) when the run kept one, else its final ``checkpoint.pt``
    (``CheckpointError`` if missing or unreadable)."""
    from cavshield.planner.checkpoint import BEST_POLICY_FILE, CHECKPOINT_FILE, CheckpointError, load_checkpoint
    from cavshield.planner.networks import RecurrentActor

    p = Path(path)
    file = p if not p.is_dir() else (p / BEST_POLICY_FILE if (p / BEST_POLICY_FILE).exists() else p / CHECKPOINT_FILE)
    saved = load_checkpoint(file)
    try:
        actor = RecurrentActor(int(saved["obs_size"]), int(saved["hidden_size"]))
        actor.load_state_dict(saved["learner"]["actor"])
    except (KeyError, RuntimeError, TypeError) as error:
        raise CheckpointError(f"checkpoint {file} has no usable actor: {error}") from error
    actor.eval()
    horizon = int(saved["args"]["steps"]) if saved["args"].get("time_feature", False) else None
    policy = PlannerPolicy(
        actor,
        saved["args"]["algo"],
        horizon,
        saved["args"].get("incentive_features", False),
        prior_args=saved_prior_args(saved["args"]),
        shared_leaders=bool(saved["args"].get("shared_leaders", False)),
    )
    policy.name = f"{file.name}:{saved['args']['algo']}"
    return policy, saved


@dataclasses.dataclass
class EvalConfig:
    """What to evaluate and where."""

    policy: str = "idm-mobil"
    """Run directory / checkpoint file of a trained policy, or ``idm-gap`` / ``idm-mobil`` / ``keep-lane``."""
    cav_ratio: float | None = None
    """CAV fraction; None = the checkpoint's (0.6 for baselines)."""
    cav_controller: str | None = None
    """CAV car following, ``cooperative`` or ``idm`` (``Args.cav_controller``); None = the checkpoint's (runs that
    do not record it: ``idm``), or ``cooperative`` for a baseline."""
    density: float | None = None
    """ρ [vehicles / 10 m]; None = the checkpoint's (0.3 for baselines)."""
    scenario: str | None = None
    """Scenario name (``cavshield.env.scenarios.registry``); None = the checkpoint's (freeway for baselines)."""
    v2v: str | None = None
    """Shared vision (``on`` / ``off``, :class:`cavshield.env.agents.batched.BatchedEnv` ``shared_vision``); None =
    the checkpoint's (no occlusion for the baselines)."""
    episodes: int = 8
    """Evaluation episodes."""
    steps: int = 60
    """Decision steps per episode."""
    num_envs: int = 8
    """Environments stepped together."""
    seed: int = 12345
    """Scenario seed (the same for every policy, so comparisons are paired)."""
    shielded: bool | None = None
    """Override: run with / without Φ (None: safe-ac and baselines shielded, maddpg not)."""
    video: str | None = None
    """Write the top-down view of the first episode here (``.gif`` / ``.mp4``, one frame per control step)."""
    shield_config: str | None = None
    """Shield configuration (a preset or a file, :mod:`cavshield.shield.config`); None = the checkpoint's
    (``paper`` for the baselines and for checkpoints that predate stored configurations)."""
    allow_shield_config_mismatch: bool = False
    """Evaluate a checkpoint under a ``shield_config`` that differs from the one it was trained with."""

    def __post_init__(self) -> None:
        for name in ("episodes", "steps", "num_envs"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"EvalConfig.{name} must be a positive int, got {value!r}")
        if self.cav_ratio is not None and not 0.0 <= self.cav_ratio <= 1.0:
            raise ValueError(f"EvalConfig.cav_ratio must be in [0, 1], got {self.cav_ratio}")
        if self.density is not None and not (math.isfinite(self.density) and self.density > 0):
            raise ValueError(f"EvalConfig.density must be a finite number > 0, got {self.density}")
        if self.cav_controller not in (None, "cooperative", "idm"):
            raise ValueError(
                f"EvalConfig.cav_controller must be 'cooperative', 'idm' or None, got {self.cav_controller!r}"
            )
        if self.v2v not in (None, "on", "off"):
            raise ValueError(f"EvalConfig.v2v must be 'on', 'off' or None, got {self.v2v!r}")


def evaluate(config: EvalConfig, env_factory=None, rule_policy=None) -> dict[str, Any]:
    """Run the policy and return the metrics dict (module docstring).

    ``rule_policy``: instead of ``config.policy``, a rule-based planner built for this environment —
    a callable ``(n_agents, n_lanes) -> policy`` with the interface of :mod:`cavshield.planner.baselines`
    (``name``, ``reset(batch_size)``, ``act(env, obs, start)``); it runs shielded like the baselines.
    """
    import torch

    from cavshield.planner.baselines import BASELINES
    from cavshield.planner.checkpoint import CheckpointError
    from cavshield.planner.environments import extra_features, make_env, task_args

    torch.set_num_threads(1)
    if rule_policy is not None or config.policy in BASELINES:
        saved_args: dict[str, Any] = {}
        algo = "rule" if rule_policy is not None else config.policy
        policy = None
    else:
        if not Path(config.policy).exists():
            raise ValueError(
                f"unknown policy {config.policy!r}: not a run directory or checkpoint, and not one "
                f"of the baselines {sorted(BASELINES)}"
            )
        policy, saved = load_policy(config.policy)
        saved_args = dict(saved["args"])
        algo = saved_args["algo"]
    overrides: dict[str, Any] = dict(num_envs=config.num_envs, steps=config.steps)
    if config.cav_ratio is not None:
        overrides["cav_ratio"] = config.cav_ratio
    if config.cav_controller is not None:
        overrides["cav_controller"] = config.cav_controller
    if config.density is not None:
        overrides["density"] = config.density
    if config.scenario is not None:
        overrides["scenario"] = config.scenario
    if config.v2v is not None:
        overrides["v2v"] = config.v2v
    if algo in BASELINES or algo == "rule":
        overrides["algo"] = "safe-ac"
    shielded = config.shielded if config.shielded is not None else algo != "maddpg"
    if config.shield_config is not None:
        from cavshield.planner.environments import resolved_shield_config
        from cavshield.shield.config import load_shield_config

        wanted = load_shield_config(config.shield_config, flag="--shield-config")
        if policy is not None:
            trained = resolved_shield_config(task_args(saved_args))
            differences = wanted.differences(trained)
            if differences and not config.allow_shield_config_mismatch:
                raise ValueError(
                    f"EvalConfig.shield_config: {config.shield_config!r} differs from the shield configuration "
                    f"checkpoint {config.policy!r} was trained with ({'; '.join(differences)}; --shield-config "
                    "first, the checkpoint's second); pass --allow-shield-config-mismatch to evaluate anyway"
                )
        overrides["shield_config_values"] = json.dumps(wanted.to_dict(), sort_keys=True)
    args = task_args(saved_args, **overrides, shielded=shielded)
    env = (env_factory or make_env)(args, batch_size=config.num_envs, seed=config.seed, shielded=shielded)
    n_agents, obs_size = int(env.n_agents), int(env.obs_size)
    if policy is None:
        from cavshield.planner.baselines import build_baseline

        policy = BaselinePolicy(
            rule_policy(n_agents, args.n_lanes)
            if rule_policy is not None
            else build_baseline(config.policy, n_agents, args.n_lanes, config.steps, args.decision_period)
        )
    else:
        expected = obs_size + extra_features(args)
        if expected != int(saved["obs_size"]):
            raise CheckpointError(
                f"incompatible checkpoint: it was trained on observations of {saved['obs_size']} "
                f"features per CAV, this environment gives {expected}"
            )

    if config.video:
        video = record_first_episode(env, config.video, config.steps)
    metrics = rollout(env, policy, config.episodes, config.steps, config.num_envs, config.seed, args.density)
    if config.video:
        video.close()
        env.control_step_callback = None
    return {
        "policy": policy.name,
        "algo": algo,
        "shielded": bool(shielded),
        "scenario": args.scenario,
        "v2v": args.v2v,
        "cav_ratio": args.cav_ratio,
        "cav_controller": args.cav_controller,
        "density": args.density,
        **metrics,
    }


def record_first_episode(env, path: str, steps: int):
    """A :class:`cavshield.env.render.VideoWriter` fed with episode 0 of ``env`` (a ``BatchedEnv``) at every
    control step of its first ``steps`` decisions, ES and shield overrides marked."""
    from cavshield.env.render import VideoWriter, renderer_for

    video = VideoWriter(path, fps=1.0 / env.sim.dt)
    renderer = renderer_for(env.layer.road if env.layer.road is not None else env.freeway.road)
    limit = steps * env.sim.decision_steps

    def record(state, info) -> None:
        if video.frames < limit:
            out = info.shield_output
            video.append(renderer.render(state, emergency=out.emergency[0], override=out.changed[0]))

    env.control_step_callback = record
    return video


def rollout(env, policy, episodes: int, steps: int, num_envs: int, seed: int, density: float) -> dict[str, Any]:
    """Run ``policy`` for ``episodes`` episodes of ``steps`` decisions on ``env`` (a ``BatchedEnv`` of
    ``num_envs`` episodes stepped together, reset with seeds drawn from ``seed``; ρ = ``density`` for the
    flow) and return the metrics of :func:`evaluate` without the policy and scenario names. ``policy`` has
    ``name``, ``reset(batch_size)`` and ``act(env, obs, start, prev_action)`` (:class:`PlannerPolicy`,
    :class:`BaselinePolicy`)."""
    n_agents = int(env.n_agents)
    totals = {
        "reward": 0.0,
        "unsafe": 0,
        "collisions": 0,
        "cav_at_fault": 0,
        "lane_changes": 0,
        "emergency": 0,
        "min_headway": math.inf,
        "intervention": 0,
        "proposals": 0,
        "time_lost": 0.0,
        "jam": 0.0,
    }
    returns: list[float] = []
    per_scenario: dict[str, list[float]] = {"velocity": [], "comfort": []}  # means over each episode's steps
    samples = 0
    rounds = math.ceil(episodes / num_envs)
    for round_index in range(rounds):
        active = min(num_envs, episodes - round_index * num_envs)  # envs that count
        obs = env.reset(seed=episode_seed(seed, 1_000_000 + round_index))
        policy.reset(num_envs)
        prev_action = np.full((num_envs, n_agents), -1, dtype=np.int64)
        start = np.ones(num_envs, dtype=bool)
        running = np.zeros(num_envs)
        scenario_speed, scenario_comfort = np.zeros(active), np.zeros(active)
        for t in range(steps):
            actions = np.asarray(policy.act(env, obs, start, prev_action), dtype=np.int64)
            obs_next, reward, terminated, truncated, info = env.step(actions)
            done = np.asarray(terminated, bool) | np.asarray(truncated, bool)
            rows = slice(0, active)
            valid = np.asarray(obs.mask, bool)[rows]
            scenario_speed += np.asarray(info["mean_speed"], dtype=np.float64)[rows]
            scenario_comfort += np.asarray(info["comfort"], dtype=np.float64)[rows]
            totals["reward"] += float(np.sum(np.asarray(reward)[rows]))
            totals["unsafe"] += int(np.asarray(info["unsafe"])[rows][valid].sum())
            totals["collisions"] += int(np.asarray(info["collision"])[rows].sum())
            totals["cav_at_fault"] += int(np.asarray(info["cav_at_fault_collision"])[rows].sum())
            totals["emergency"] += int(np.asarray(info["emergency"])[rows][valid].sum())
            totals["intervention"] += int(np.asarray(info["shield_changed"])[rows][valid].sum())
            totals["proposals"] += int(valid.sum())
            totals["min_headway"] = min(totals["min_headway"], float(np.min(np.asarray(info["min_headway"])[rows])))
            totals["lane_changes"] += int(np.asarray(info["lane_changes"])[rows].sum())
            if "time_lost" in info:  # cavshield.env's BatchedEnv (a stand-in env may not report them)
                totals["time_lost"] += float(np.sum(np.asarray(info["time_lost"])[rows]))
                totals["jam"] += float(np.sum(np.asarray(info["jam"])[rows]))
            running += np.asarray(reward, dtype=np.float64)
            finished = done | (t == steps - 1)
            returns += running[:active][finished[:active]].tolist()
            running[finished] = 0.0
            executed = np.asarray(info["executed_action"], dtype=np.int64)
            prev_action = np.where(done[:, None], -1, executed)
            start = done.copy()
            obs = obs_next
            samples += active
        per_scenario["velocity"] += (scenario_speed / steps).tolist()
        per_scenario["comfort"] += (scenario_comfort / steps).tolist()
    v = float(np.mean(per_scenario["velocity"]))
    return {
        "episodes": episodes,
        "steps": steps,
        "n_agents": n_agents,
        "average_velocity_mps": v,
        "average_velocity_mph": v / MPH,
        "comfort": float(np.mean(per_scenario["comfort"])),
        "reward": totals["reward"] / samples,
        "episodic_return": float(np.mean(returns)) if returns else float("nan"),
        "flow": density * v,
        "flow_veh_per_hour": density / 10.0 * v * 3600.0,
        "unsafe_actions": totals["unsafe"],
        "min_headway_m": totals["min_headway"],
        "collisions": totals["collisions"],
        "cav_at_fault_collisions": totals["cav_at_fault"],
        "lane_changes": totals["lane_changes"],
        "emergency_stops": totals["emergency"],
        "time_lost_per_vehicle_s": totals["time_lost"]
        / episodes
        / getattr(getattr(env, "freeway", None), "n_vehicles", 1),
        "jam_vehicle_seconds": totals["jam"] / episodes,
        "intervention_rate": totals["intervention"] / max(1, totals["proposals"]),
        "per_episode_velocity_mps": per_scenario["velocity"],
        "per_episode_comfort": per_scenario["comfort"],
    }


#: Rows of :func:`format_v2v_comparison`: (label, metrics key).
V2V_ROWS = (
    ("v̄ [m/s]", "average_velocity_mps"),
    ("comfort [0-3]", "comfort"),
    ("jam [veh-s per episode]", "jam_vehicle_seconds"),
    ("time lost [s/veh]", "time_lost_per_vehicle_s"),
    ("lane changes", "lane_changes"),
    ("ES steps", "emergency_stops"),
    ("unsafe actions", "unsafe_actions"),
    ("CAV-at-fault collisions", "cav_at_fault_collisions"),
)


def compare_v2v(config: EvalConfig) -> dict[str, Any]:
    """``config`` evaluated with shared vision off and on, same seeds: ``{"off": metrics, "on": metrics,
    "velocity_gain": Δv̄ / v̄_off, "velocity_gain_se": its paired standard error, "jam_cut": 1 - jam_on /
    jam_off}`` (the paired difference of each scenario's v̄, divided by v̄_off)."""
    results = {v2v: evaluate(dataclasses.replace(config, v2v=v2v)) for v2v in ("off", "on")}
    off, on = results["off"], results["on"]
    diff = np.asarray(on["per_episode_velocity_mps"]) - np.asarray(off["per_episode_velocity_mps"])
    v_off = off["average_velocity_mps"]
    se = float(np.std(diff, ddof=1) / np.sqrt(diff.size)) if diff.size > 1 else float("nan")
    jam_off = off["jam_vehicle_seconds"]
    return {
        **results,
        "velocity_gain": float(np.mean(diff)) / v_off,
        "velocity_gain_se": se / v_off,
        "jam_cut": 1 - on["jam_vehicle_seconds"] / jam_off if jam_off > 0 else float("nan"),
    }


def format_v2v_comparison(result: dict[str, Any]) -> str:
    """The table of :func:`compare_v2v`: off and on side by side, then the relative changes."""
    off, on = result["off"], result["on"]
    lines = [
        f"policy {off['policy']}, {off['scenario']}, ρ={off['density']}, CAV ratio {off['cav_ratio']}, "
        f"{off['episodes']} paired episodes × {off['steps']} steps; shared vision off vs on",
        f"  {'metric':<26} {'off':>10} {'on':>10}",
    ]
    for label, key in V2V_ROWS:
        a, b = off[key], on[key]
        shown = [f"{x:>10.3f}" if isinstance(x, float) else f"{x:>10}" for x in (a, b)]
        lines.append(f"  {label:<26} {shown[0]} {shown[1]}")
    lines.append(
        f"  v̄ with sharing: {100 * result['velocity_gain']:+.1f} % ± {100 * result['velocity_gain_se']:.1f} % (paired SE); "
        f"jam {-100 * result['jam_cut']:+.1f} %"
    )
    return "\n".join(lines)


def format_metrics(metrics: dict[str, Any]) -> str:
    """Human-readable table of :func:`evaluate`'s result."""
    lines = [
        f"policy {metrics['policy']} (shielded={metrics['shielded']}), {metrics.get('scenario', 'freeway')}, "
        f"ρ={metrics['density']}, "
        f"CAV ratio {metrics['cav_ratio']}, {metrics['episodes']} episodes × {metrics['steps']} steps"
    ]
    order = [
        "average_velocity_mps",
        "average_velocity_mph",
        "comfort",
        "reward",
        "episodic_return",
        "flow",
        "flow_veh_per_hour",
        "unsafe_actions",
        "min_headway_m",
        "collisions",
        "cav_at_fault_collisions",
        "lane_changes",
        "emergency_stops",
        "time_lost_per_vehicle_s",
        "jam_vehicle_seconds",
        "intervention_rate",
    ]
    for key in order:
        value = metrics[key]
        lines.append(f"  {key:<26} {value:.3f}" if isinstance(value, float) else f"  {key:<26} {value}")
    return "\n".join(lines)


def write_json(metrics: dict[str, Any], path: str) -> None:
    """Write the metrics atomically as JSON."""
    from cavshield.shield.files import write_text_atomic

    write_text_atomic(path, json.dumps(metrics, indent=2) + "\n")
