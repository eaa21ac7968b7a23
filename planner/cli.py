"""``cavshield train`` and ``cavshield evaluate`` (registered by ``cavshield.cli``).

Heavy libraries (torch, the simulator) are imported inside the handlers, so ``cavshield --help`` is fast.
Bad input raises ``ValueError`` (a ``CheckpointError`` for a missing, corrupt or incompatible checkpoint),
which the dispatcher prints as ``error: ...`` with exit status 2.
"""

from __future__ import annotations

import argparse
import json


def register(subparsers) -> None:
    """Add the ``train`` and ``evaluate`` sub-commands."""
    from cavshield.planner.train_maddpg import add_arguments

    train = subparsers.add_parser(
        "train",
        help="train the safe actor-critic (or MADDPG without the shield) on the batched freeway",
        description="Safe actor-critic (Han et al., AAAI-23, Algorithm 1) / MADDPG training. Every flag is a "
        "field of cavshield.planner.train_maddpg.Args; --preset paper starts from the paper's hyper-parameter "
        "table (README: where and why the defaults depart from it).",
    )
    add_arguments(train)
    train.set_defaults(func=run_train)

    evaluate = subparsers.add_parser(
        "evaluate",
        help="evaluate a trained policy or a baseline (idm-gap, idm-mobil, obs-mobil, speed-gain, keep-lane) and print the metrics",
    )
    evaluate.add_argument(
        "--policy",
        required=True,
        help="run directory (or checkpoint.pt) of `cavshield train`, or idm-gap / idm-mobil / obs-mobil / speed-gain / keep-lane",
    )
    evaluate.add_argument("--cav-ratio", type=float, default=None, help="CAV fraction (default: the checkpoint's; 0.6)")
    evaluate.add_argument(
        "--density",
        type=float,
        default=None,
        help="traffic density ρ [vehicles / 10 m] (default: the checkpoint's; 0.3)",
    )
    evaluate.add_argument("--episodes", type=int, default=8, help="evaluation episodes (default: 8)")
    evaluate.add_argument("--steps", type=int, default=60, help="decision steps per episode (default: 60)")
    evaluate.add_argument("--num-envs", type=int, default=8, help="environments stepped together (default: 8)")
    evaluate.add_argument("--seed", type=int, default=12345, help="scenario seed, shared by all policies")
    evaluate.add_argument(
        "--shielded",
        default=None,
        action=argparse.BooleanOptionalAction,
        help="force the shield on/off (default: on, except for a maddpg checkpoint)",
    )
    evaluate.add_argument("--json", default=None, metavar="PATH", help="also write the metrics as JSON")
    evaluate.add_argument("--video", default=None, metavar="PATH", help="write the first episode as .gif / .mp4")
    evaluate.add_argument(
        "--backend",
        choices=["cavshield", "highway-env"],
        default="cavshield",
        help="simulator: cavshield's freeway, or highway-v0 through the shield's adapter (policies random, "
        "aggressive, idm-mobil; shielded beside unshielded on the same seeds)",
    )
    evaluate.add_argument("--workers", type=int, default=1, help="processes for --backend highway-env")
    evaluate.set_defaults(func=run_evaluate)


def run_train(namespace: argparse.Namespace) -> int:
    """Handler of ``cavshield train``."""
    from cavshield.planner.train_maddpg import args_from_namespace, main

    args = args_from_namespace(namespace)
    summary = main(args)
    print(json.dumps(summary, indent=2))
    return 0


def run_evaluate(namespace: argparse.Namespace) -> int:
    """Handler of ``cavshield evaluate``."""
    from cavshield.planner.evaluate import EvalConfig, evaluate, format_metrics, write_json
    from cavshield.shield.files import require_parent_folder

    if namespace.json:
        require_parent_folder(namespace.json, "--json")
    if namespace.backend == "highway-env":
        from cavshield.env.highway_env_adapter import evaluate_highway, format_highway

        result = evaluate_highway(namespace.policy, namespace.episodes, namespace.seed, namespace.workers)
        print(format_highway(namespace.policy, result))
        if namespace.json:
            from cavshield.shield.files import write_json_atomic

            write_json_atomic(namespace.json, {"policy": namespace.policy, **result})
        return 0

    config = EvalConfig(
        policy=namespace.policy,
        cav_ratio=namespace.cav_ratio,
        density=namespace.density,
        episodes=namespace.episodes,
        steps=namespace.steps,
        num_envs=namespace.num_envs,
        seed=namespace.seed,
        shielded=namespace.shielded,
        video=namespace.video,
    )
    metrics = evaluate(config)
    print(format_metrics(metrics))
    if namespace.json:
        write_json(metrics, namespace.json)
    return 0
