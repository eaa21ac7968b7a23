"""The planner on the real batched simulator (cavshield.env.agents.batched.BatchedEnv): audit, baselines, CLI smoke tests."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

for _module in (
    "cavshield.env.agents.batched",
    "cavshield.env.safety.proven_shield",
    "cavshield.env.metrics",
):  # BatchedEnv and what it imports lazily
    pytest.importorskip(_module, reason=f"{_module} is not in the tree yet")

from cavshield.planner.baselines import IDMGapAcceptancePolicy, IDMMobilPolicy  # noqa: E402
from cavshield.planner.checkpoint import load_checkpoint  # noqa: E402
from cavshield.planner.environments import make_env  # noqa: E402
from cavshield.planner.evaluate import EvalConfig, evaluate  # noqa: E402
from cavshield.planner.train_maddpg import Args, main  # noqa: E402
from tests.planner.configs import tiny_args  # noqa: E402

CLI = [sys.executable, "-m", "cavshield.cli"]


#: One short episode on the real simulator (10 vehicles at ρ = 0.3, 2 envs), smaller windows than ``TINY``.
ON_SIMULATOR = dict(
    episodes=1,
    steps=6,
    num_envs=2,
    batch_size=4,
    sequence_length=4,
    burn_in=1,
    learning_starts=2,
    checkpoint_every=100,
    buffer_size=1000,
    n_vehicles=10,
    density=0.3,
)


def tiny(tmp_path, name, **overrides):
    """:data:`ON_SIMULATOR` with ``overrides``."""
    return tiny_args(tmp_path, name, **{**ON_SIMULATOR, **overrides})


def test_no_unsafe_executed_action_is_stored_with_the_shield(tmp_path):
    """Audit: with safe-ac every executed action stored in the buffer passed the ground-truth audit (0 unsafe)."""
    main(tiny(tmp_path, "safe", steps=8, num_envs=3, density=0.6, n_vehicles=12), None)
    stored = load_checkpoint(tmp_path / "safe" / "buffer.pt")["buffer"]
    assert int(stored["unsafe"].sum()) == 0
    assert stored["executed"].shape[0] == 8
    # Φ changed exactly where executed != proposed, except ES (3) and running lane changes are reported as executed
    changed = stored["changed"]
    assert torch.all(~changed | (stored["executed"] != stored["proposed"]) | (stored["executed"] == 3))


def test_baselines_return_behaviour_codes():
    """Both baselines return (B, C) int codes in {KL, CL, CR} on the real freeway state."""
    args = Args(num_envs=2, n_vehicles=12, progress=False, out="/dev/null")
    env = make_env(args)
    obs = env.reset(seed=0)
    for policy in (IDMGapAcceptancePolicy(env.n_agents, args.n_lanes), IDMMobilPolicy(env.n_agents, args.n_lanes)):
        actions = policy.act(env, obs, np.ones(2, bool))
        assert actions.shape == (2, env.n_agents) and set(np.unique(actions)) <= {0, 1, 2}


def test_cli_train_and_evaluate_smoke(tmp_path):
    """`cavshield train` with a tiny --steps runs, writes its files, and `cavshield evaluate` reads them."""
    out = tmp_path / "cli"
    cmd = CLI + [
        "train",
        "--algo",
        "safe-ac",
        "--episodes",
        "1",
        "--steps",
        "4",
        "--num-envs",
        "2",
        "--n-vehicles",
        "10",
        "--hidden-size",
        "8",
        "--batch-size",
        "2",
        "--sequence-length",
        "3",
        "--burn-in",
        "0",
        "--learning-starts",
        "1",
        "--buffer-size",
        "1000",
        "--no-progress",
        "--out",
        str(out),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    for name in (
        "checkpoint.pt",
        "buffer.pt",
        "scalars.csv",
        "episodes.csv",
        "reward_curve.png",
        "hyperparameters.md",
        "summary.json",
    ):
        assert (out / name).is_file(), name
    js = tmp_path / "m.json"
    done = subprocess.run(
        CLI
        + ["evaluate", "--policy", str(out), "--episodes", "2", "--steps", "3", "--num-envs", "2", "--json", str(js)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    metrics = json.loads(js.read_text())
    assert metrics["unsafe_actions"] == 0 and "average_velocity_mph" in metrics


def test_cli_bad_input_fails_clearly(tmp_path):
    """Unknown algorithm / policy, corrupt and incompatible checkpoints give `error: ...` and exit 2."""
    done = subprocess.run(
        CLI + ["train", "--algo", "ppo", "--out", str(tmp_path / "x")], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 2 and "algo" in done.stderr
    done = subprocess.run(CLI + ["evaluate", "--policy", "idm-foo"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "unknown policy" in done.stderr
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "checkpoint.pt").write_bytes(b"garbage")
    done = subprocess.run(CLI + ["evaluate", "--policy", str(bad)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "corrupt" in done.stderr
    # a checkpoint whose actor expects another observation size
    from cavshield.planner.checkpoint import CHECKPOINT_FORMAT, save_atomic
    from cavshield.planner.networks import RecurrentActor

    args = Args(out=str(tmp_path / "inc"), progress=False)
    save_atomic(
        {
            "format": CHECKPOINT_FORMAT,
            "args": __import__("dataclasses").asdict(args),
            "obs_size": 7,
            "hidden_size": 8,
            "learner": {"actor": RecurrentActor(7, 8).state_dict()},
        },
        tmp_path / "inc.pt",
    )
    done = subprocess.run(
        CLI + ["evaluate", "--policy", str(tmp_path / "inc.pt"), "--episodes", "1", "--steps", "1", "--num-envs", "1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2 and "incompatible" in done.stderr


def test_resume_on_the_real_environment_equals_uninterrupted(tmp_path):
    """On BatchedEnv a run stopped after 1 of 3 episodes and resumed ends with the same weights as one run."""
    main(tiny(tmp_path, "full", episodes=3, steps=4, checkpoint_every=1), None)
    main(tiny(tmp_path, "part", episodes=3, steps=4, checkpoint_every=1, stop_after_episodes=1), None)
    main(tiny(tmp_path, "part", episodes=3, steps=4, checkpoint_every=1, resume=True), None)
    a = load_checkpoint(tmp_path / "full" / "checkpoint.pt")["learner"]["actor"]
    b = load_checkpoint(tmp_path / "part" / "checkpoint.pt")["learner"]["actor"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert (tmp_path / "full" / "episodes.csv").read_text() == (tmp_path / "part" / "episodes.csv").read_text()


def test_obs_mobil_baseline_is_mobil_on_the_observation():
    """`--policy obs-mobil` proposes exactly cavshield.planner.incentive_features.mobil_proposals of each CAV's observation, and
    evaluates like any baseline (shielded, 0 unsafe)."""
    from cavshield.planner.baselines import BASELINES
    from cavshield.planner.incentive_features import mobil_proposals

    args = Args(num_envs=2, n_vehicles=30, progress=False, out="/dev/null")
    env = make_env(args)
    obs = env.reset(seed=4)
    policy = BASELINES["obs-mobil"](env.n_agents, args.n_lanes)
    for _ in range(5):
        actions = policy.act(env, obs, np.zeros(2, bool))
        assert np.array_equal(actions, mobil_proposals(obs.features))
        obs, *_ = env.step(actions)
    metrics = evaluate(EvalConfig(policy="obs-mobil", episodes=2, steps=5, num_envs=2))
    assert metrics["unsafe_actions"] == 0 and metrics["episodes"] == 2


def test_speed_gain_baseline_gets_the_evaluation_horizon(tmp_path):
    """`--policy speed-gain` is the rule with T = the evaluation's episode length (its values weigh the time
    left), evaluated shielded with 0 unsafe actions; the command line writes the same figures."""
    import json

    from cavshield.cli import main as cli_main
    from cavshield.planner.baselines import SpeedGainPolicy, build_baseline

    assert build_baseline("speed-gain", 18, 3, horizon=7).horizon == 7
    with pytest.raises(ValueError, match="unknown baseline"):
        build_baseline("speed-loss", 18, 3, horizon=7)
    config = EvalConfig(policy="speed-gain", episodes=2, steps=12, num_envs=2)
    metrics = evaluate(config)
    direct = evaluate(
        EvalConfig(policy="rule", episodes=2, steps=12, num_envs=2),
        rule_policy=lambda n, k: SpeedGainPolicy(n, k, horizon=12),
    )
    assert metrics["unsafe_actions"] == 0
    assert metrics["per_episode_velocity_mps"] == direct["per_episode_velocity_mps"]
    assert metrics["lane_changes"] == direct["lane_changes"]
    out = tmp_path / "sg.json"
    assert (
        cli_main(
            [
                "evaluate",
                "--policy",
                "speed-gain",
                "--episodes",
                "2",
                "--steps",
                "12",
                "--num-envs",
                "2",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    assert json.loads(out.read_text())["average_velocity_mps"] == metrics["average_velocity_mps"]


def test_shield_config_is_stored_and_a_mismatch_is_refused(tmp_path):
    """A run trained with --shield-config realistic stores it (run dir and checkpoint); evaluating it under
    paper raises ValueError naming both and the differing key, unless the mismatch is allowed; evaluating
    it without --shield-config uses the stored one."""
    main(tiny(tmp_path, "realistic", shield_config="realistic"), None)
    stored = json.loads((tmp_path / "realistic" / "shield_config.json").read_text())
    assert stored["brake_other"] == 9.0 and stored["brake_ego"] == 6.0
    saved = load_checkpoint(tmp_path / "realistic" / "checkpoint.pt")
    assert json.loads(saved["args"]["shield_config_values"]) == stored
    policy = str(tmp_path / "realistic")
    config = EvalConfig(policy=policy, episodes=1, steps=3, num_envs=1)
    with pytest.raises(ValueError, match=r"'paper' differs.*brake_other: 6\.0 != 9\.0"):
        evaluate(dataclasses.replace(config, shield_config="paper"))
    allowed = evaluate(dataclasses.replace(config, shield_config="paper", allow_shield_config_mismatch=True))
    same = evaluate(dataclasses.replace(config, shield_config="realistic"))
    default = evaluate(config)
    assert allowed["unsafe_actions"] == 0
    assert same["per_episode_velocity_mps"] == default["per_episode_velocity_mps"]


def test_batched_env_takes_a_shield_config(tmp_path):
    """BatchedEnv(shield_config=...) accepts a preset name or a verify-format file, refuses it together with
    shield_params, and its CAV channel declares the configured b_ego."""
    from cavshield.env.agents.batched import BatchedEnv
    from cavshield.env.scenarios.freeway import FreewayConfig
    from cavshield.shield.params import ShieldParams

    path = tmp_path / "c.toml"
    path.write_text('preset = "realistic"\nmin_headway = 20.0\n[grid]\nn_speed = 11\n')
    fw = FreewayConfig(n_vehicles=10, density=0.3)
    env = BatchedEnv(freeway=fw, shield_config=path)
    assert env.shield_params.brake_other == 9.0 and env.shield_params.min_headway == 20.0
    assert env.layer.channel.declared_brake == 6.0
    assert BatchedEnv(freeway=fw, shield_config="realistic").shield_config.shield.brake_other == 9.0
    with pytest.raises(ValueError, match="shield_params or shield_config"):
        BatchedEnv(freeway=fw, shield_config="paper", shield_params=ShieldParams())
    with pytest.raises(ValueError, match="BatchedEnv.shield_config"):
        BatchedEnv(freeway=fw, shield_config=tmp_path / "missing.toml")
