"""Training-throughput benchmark: environment + shield + network steps/s and time per gradient update.

    python -m cavshield.planner.bench [--json PATH] [--num-envs E] [--repeats 5] [--threads 1]

Measured in one run, medians over ``repeats``:

* ``env_unshielded``: one ``BatchedEnv.step`` (one decision period = 10 control steps of the
  simulator, V2V and observations) without the shield — the baseline of the ratios;
* ``env_shielded``: the same with Φ and the ground-truth audit at every control step;
* ``act``: the networks' input features, the recurrent actor and the prior's logit bias choosing the
  proposals of all CAVs of the batch (ε-greedy);
* ``update``: one critic + actor gradient step on a minibatch (64 agent sequences; the prior's targets and
  logit bias included), at the default hidden size and at the other of 64 / 128;
* ``train_step``: env_shielded + act + buffer insert + one update = one iteration of the training loop.

Figures: seconds per call, decision steps per second (×``num_envs`` transitions), control steps per
second, and ratios to ``env_unshielded``. ``torch.set_num_threads`` is set explicitly (default 1).

``--train-profile EPISODES`` instead runs ``cavshield train``'s loop (:func:`cavshield.planner.train_maddpg.main`
on the default ``Args``, only ``episodes`` shortened; the validation and checkpoint cadence stay the defaults)
in a temporary directory and prints where its time goes (:func:`train_profile`): the env step (simulator,
sensors, V2V, observations), the shield hook, the ground-truth audit, acting (features, prior, actor),
the replay buffer, the gradient updates, and the phases validation (the comfort bar's reference run included)
and checkpointing, each as exclusive CPU and wall time and as a share of the run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import time

import numpy as np


def _median_time(fn, repeats: int, inner: int) -> float:
    """Median over ``repeats`` of the mean wall time of ``inner`` calls of ``fn`` [s]."""
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        samples.append((time.perf_counter() - t0) / inner)
    return statistics.median(samples)


def run(num_envs: int | None = None, repeats: int = 5, threads: int = 1, inner: int = 5) -> dict:
    """Run the benchmark on the training defaults (``num_envs`` None: ``Args().num_envs``); return the figures."""
    import torch

    from cavshield.planner.buffer import SequenceReplayBuffer, add_rollout
    from cavshield.planner.environments import extra_features, make_env
    from cavshield.planner.exploration import select_actions
    from cavshield.planner.incentive_features import policy_features
    from cavshield.planner.learner import Learner, windows_per_batch
    from cavshield.planner.prior import prior_logit_bias
    from cavshield.planner.train_maddpg import Args

    torch.set_num_threads(threads)
    args = Args(progress=False, out="/dev/null")
    num_envs = num_envs or args.num_envs
    args = dataclasses.replace(args, num_envs=num_envs)
    results: dict = {
        "num_envs": num_envs,
        "repeats": repeats,
        "torch_threads": threads,
        "cav_ratio": args.cav_ratio,
        "density": args.density,
        "n_vehicles": args.n_vehicles,
    }
    rng = np.random.default_rng(0)
    envs = {}
    for shielded in (False, True):
        env = make_env(args, shielded=shielded)
        env.reset(seed=0)
        envs[shielded] = env
        n_agents = env.n_agents

        def env_step(env=env, n_agents=n_agents):
            env.step(rng.integers(0, 3, size=(num_envs, n_agents)))

        env_step()  # warm-up
        results["env_shielded" if shielded else "env_unshielded"] = _median_time(env_step, repeats, inner)
    env = envs[True]
    size = env.obs_size + extra_features(args)  # the networks' input: observation + incentive and time features
    args.n_agents, args.obs_size = env.n_agents, size
    learner = Learner(args, size)
    obs = env.reset(seed=1)
    horizon = args.steps if args.time_feature else None

    def features_at(obs, t):
        return policy_features(
            obs.features, np.full(num_envs, t), args.incentive_features, horizon, args.shared_leaders
        )

    state = learner.actor.initial_state(num_envs, env.n_agents)
    prev = np.full((num_envs, env.n_agents), -1, dtype=np.int64)
    start = np.ones(num_envs, dtype=bool)

    def act():  # the input features, the actor, and the prior's logit bias (Args.prior_bonus)
        features = features_at(obs, 5)
        select_actions(
            learner.actor, features, prev, start, state, 0.1, rng, logit_bias=prior_logit_bias(args, features)
        )

    act()
    results["act"] = _median_time(act, repeats, inner)

    buffer = SequenceReplayBuffer(100_000, num_envs, env.n_agents, size)
    add_rollout(
        buffer,
        env,
        obs,
        args.sequence_length + 8,
        lambda obs, t, start: rng.integers(0, 3, size=(num_envs, env.n_agents)),
        features_at,
    )

    windows = windows_per_batch(args.batch_size, env.n_agents)

    def update():
        learner.update(buffer.sample(windows, args.sequence_length, rng))

    update()
    results["update"] = _median_time(update, repeats, max(1, inner // 2))
    results["hidden_size"] = args.hidden_size
    for hidden in sorted({64, 128} - {args.hidden_size}):  # the other width, for the README's trade-off
        other = Learner(dataclasses.replace(args, hidden_size=hidden), size)

        def update_other(other=other):
            other.update(buffer.sample(windows, args.sequence_length, rng))

        update_other()
        results[f"update_hidden_{hidden}"] = _median_time(update_other, repeats, max(1, inner // 2))
    results["train_step"] = results["env_shielded"] + results["act"] + results["update"]

    base = results["env_unshielded"]
    steps_per_decision = int(round(args.decision_period / 0.1))
    for key in ("env_unshielded", "env_shielded", "act", "update", "train_step"):
        results[f"{key}_ratio_to_env_unshielded"] = results[key] / base
    for key in ("env_unshielded", "env_shielded", "train_step"):
        results[f"{key}_decisions_per_s"] = 1.0 / results[key]
        results[f"{key}_transitions_per_s"] = num_envs / results[key]
        results[f"{key}_control_steps_per_s"] = num_envs * steps_per_decision / results[key]
    results["n_agents"], results["obs_size"], results["input_size"] = int(env.n_agents), int(env.obs_size), size
    return results


class _ExclusiveTimers:
    """Exclusive wall and CPU time per ``(phase, part)`` of wrapped functions (nested calls subtract from their
    caller); a call under a *phase* wrapper (validation, checkpointing) counts to that phase."""

    PHASES = ("validation", "checkpointing")

    def __init__(self) -> None:
        self.totals: dict[tuple[str, str], list[float]] = {}
        self._stack: list[list] = []  # [part, wall0, cpu0, child_wall, child_cpu]

    def wrap(self, part: str, fn):
        import functools

        @functools.wraps(fn)
        def timed(*args, **kwargs):
            self._stack.append([part, time.perf_counter(), time.process_time(), 0.0, 0.0])
            try:
                return fn(*args, **kwargs)
            finally:
                name, wall0, cpu0, child_wall, child_cpu = self._stack.pop()
                wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
                phase = next((f[0] for f in self._stack if f[0] in self.PHASES), "training")
                if name in self.PHASES:
                    phase = name
                key = (phase, name)
                total = self.totals.setdefault(key, [0.0, 0.0])
                total[0] += wall - child_wall
                total[1] += cpu - child_cpu
                if self._stack:
                    self._stack[-1][3] += wall
                    self._stack[-1][4] += cpu

        return timed


def train_profile(episodes: int = 6, threads: int = 1) -> dict:
    """Profile ``cavshield train`` (module docstring): returns ``{"parts": {phase/part: [wall, cpu] s}, ...}``."""
    import tempfile

    from cavshield.env.agents import batched
    from cavshield.env.safety import audit, proven_shield
    from cavshield.planner import train_maddpg
    from cavshield.planner.buffer import SequenceReplayBuffer
    from cavshield.planner.learner import Learner

    timers = _ExclusiveTimers()
    patches = [
        (batched.BatchedEnv, "step", "env step"),
        (proven_shield.ShieldedHook, "__call__", "shield hook"),
        (audit, "audit_executed_actions", "audit"),
        (train_maddpg, "select_actions", "acting"),
        (train_maddpg, "policy_features", "acting"),
        (train_maddpg, "prior_proposals", "acting"),
        (train_maddpg, "prior_logit_bias", "acting"),
        (SequenceReplayBuffer, "add", "replay buffer"),
        (SequenceReplayBuffer, "sample", "replay buffer"),
        (Learner, "update", "gradient updates"),
        (train_maddpg, "validate", "validation"),
        (train_maddpg, "required_comfort", "validation"),
        (train_maddpg, "save_checkpoint", "checkpointing"),
        (train_maddpg, "save_best_policy", "checkpointing"),
    ]
    saved = [
        (owner, name, owner.__dict__[name] if isinstance(owner, type) else getattr(owner, name))
        for owner, name, _ in patches
    ]
    try:
        for owner, name, part in patches:
            setattr(owner, name, timers.wrap(part, getattr(owner, name)))
        with tempfile.TemporaryDirectory() as out:
            args = train_maddpg.Args(episodes=episodes, out=out, progress=False, torch_threads=threads)
            wall0, cpu0 = time.perf_counter(), time.process_time()
            summary = train_maddpg.main(args)
            wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    finally:
        for owner, name, original in saved:
            setattr(owner, name, original)
    parts = {f"{phase}/{part}": value for (phase, part), value in timers.totals.items()}
    accounted = [sum(v[i] for v in parts.values()) for i in (0, 1)]
    parts["training/other (loop, logging, statistics)"] = [wall - accounted[0], cpu - accounted[1]]
    return {
        "episodes": episodes,
        "default_episodes": train_maddpg.Args().episodes,
        "eval_every": args.eval_every,
        "checkpoint_every": args.checkpoint_every,
        "torch_threads": threads,
        "wall_s": wall,
        "cpu_s": cpu,
        "transitions": summary["transitions"],
        "updates": summary["updates"],
        "parts": parts,
    }


def print_train_profile(r: dict) -> None:
    """The table of :func:`train_profile`."""
    scale = r["default_episodes"] / r["episodes"]
    print(
        f"cavshield.planner.bench --train-profile: `cavshield train` defaults, {r['episodes']} of "
        f"{r['default_episodes']} episodes (validation every {r['eval_every']}, checkpoint every "
        f"{r['checkpoint_every']} steps), torch threads {r['torch_threads']}: {r['wall_s']:.1f} s wall, "
        f"{r['cpu_s']:.1f} s CPU ({r['transitions']} transitions, {r['updates']} updates); x{scale:.0f} for the "
        f"default run: <= {r['cpu_s'] * scale / 60:.1f} min CPU (an upper estimate: the one-off comfort bar and "
        f"start-up are scaled too)"
    )
    print(f"  {'phase / part':<48} {'CPU s':>8} {'share':>7} {'wall s':>8}")
    for key, (wall, cpu) in sorted(r["parts"].items(), key=lambda kv: -kv[1][1]):
        print(f"  {key:<48} {cpu:8.2f} {100 * cpu / r['cpu_s']:6.1f}% {wall:8.2f}")


def main(argv=None) -> int:
    """Print the figures (and write them as JSON with ``--json``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", default=None, metavar="PATH")
    parser.add_argument("--num-envs", type=int, default=None, help="default: the training default")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--train-profile",
        type=int,
        default=None,
        metavar="EPISODES",
        help="profile `cavshield train` (defaults, EPISODES episodes) instead of the throughput figures",
    )
    ns = parser.parse_args(argv)
    from cavshield.shield.files import require_output_folder

    require_output_folder(parser, ns.json, "--json")  # a missing folder fails now, not after the measurement
    if ns.train_profile is not None:
        if ns.train_profile < 1:
            parser.error("--train-profile must be >= 1")
        r = train_profile(ns.train_profile, ns.threads)
        print_train_profile(r)
        if ns.json:
            from cavshield.shield.files import write_text_atomic

            write_text_atomic(ns.json, json.dumps(r, indent=2) + "\n")
        return 0
    r = run(ns.num_envs, ns.repeats, ns.threads)
    print(
        f"cavshield.planner.bench: {r['num_envs']} envs × {r['n_vehicles']} vehicles ({r['n_agents']} CAVs, "
        f"F={r['obs_size']} + {r['input_size'] - r['obs_size']} planner features), torch threads {r['torch_threads']}, medians of {r['repeats']}"
    )
    for key, label in (
        ("env_unshielded", "env step, no shield (baseline)"),
        ("env_shielded", "env step + shield + audit"),
        ("act", "actor proposals (all CAVs)"),
        ("update", "gradient update (≥64 agent seq)"),
        ("train_step", "training-loop iteration"),
    ):
        line = f"  {label:<34} {1e3 * r[key]:9.2f} ms   ×{r[key + '_ratio_to_env_unshielded']:.2f} of baseline"
        if key + "_transitions_per_s" in r:
            line += (
                f"   {r[key + '_transitions_per_s']:8.1f} transitions/s"
                f"   {r[key + '_control_steps_per_s']:8.1f} env control steps/s"
            )
        print(line)
    for key in sorted(k for k in r if k.startswith("update_hidden_")):
        print(
            f"  gradient update, hidden {key.rsplit('_', 1)[1]:<17} {1e3 * r[key]:9.2f} ms   "
            f"×{r[key] / r['update']:.2f} of the default (hidden {r['hidden_size']})"
        )
    if ns.json:
        from cavshield.shield.files import write_text_atomic

        write_text_atomic(ns.json, json.dumps(r, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
