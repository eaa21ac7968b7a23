"""``cavshield train`` and ``cavshield evaluate`` (registered by ``cavshield.cli``).

Heavy libraries (torch, the simulator) are imported inside the handlers, so ``cavshield --help`` is fast.
Bad input raises ``ValueError`` (a ``CheckpointError`` for a missing, corrupt or incompatible checkpoint),
which the dispatcher prints as ``error: ...`` with exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from cavshield.planner.train_maddpg import Args


def register(subparsers) -> None:
    """Add the ``train`` and ``evaluate`` sub-commands."""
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
    evaluate.set_defaults(func=run_evaluate)


def run_train(namespace: argparse.Namespace) -> int:
    """Handler of ``cavshield train``."""
    from cavshield.planner.train_maddpg import main

    args = args_from_namespace(namespace)
    summary = main(args)
    print(json.dumps(summary, indent=2))
    return 0


def run_evaluate(namespace: argparse.Namespace) -> int:
    """Handler of ``cavshield evaluate``."""
    from cavshield.planner.evaluate import EvalConfig, evaluate, format_metrics, write_json

    config = EvalConfig(
        policy=namespace.policy,
        cav_ratio=namespace.cav_ratio,
        density=namespace.density,
        episodes=namespace.episodes,
        steps=namespace.steps,
        num_envs=namespace.num_envs,
        seed=namespace.seed,
        shielded=namespace.shielded,
    )
    metrics = evaluate(config)
    print(format_metrics(metrics))
    if namespace.json:
        write_json(metrics, namespace.json)
    return 0


# ================================== cavshield train: one flag per Args field ==========================
def _recording(action_class):
    """``action_class`` that also records its ``dest`` in ``namespace.explicit_fields`` (flags given on the
    command line, which a ``--preset`` must not override)."""

    class Recording(action_class):
        def __call__(self, parser, namespace, values, option_string=None):
            super().__call__(parser, namespace, values, option_string)
            namespace.explicit_fields = set(getattr(namespace, "explicit_fields", set())) | {self.dest}

    return Recording


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """One ``--flag`` per ``cavshield.planner.train_maddpg.Args`` field (``--cav-ratio`` for ``cav_ratio``), help from the docstrings, and
    ``--preset`` (:data:`PRESETS`)."""
    from cavshield.planner.train_maddpg import PRESETS, Args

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
    from cavshield.planner.train_maddpg import PRESETS, Args

    names = {f.name for f in dataclasses.fields(Args)} - {"n_agents", "obs_size"}
    values = {name: getattr(namespace, name) for name in names if hasattr(namespace, name)}
    preset = getattr(namespace, "preset", "default")
    if preset not in PRESETS:
        raise ValueError(f"--preset must be one of {sorted(PRESETS)}, got {preset!r}")
    explicit = getattr(namespace, "explicit_fields", set())
    values.update({name: value for name, value in PRESETS[preset].items() if name not in explicit})
    return Args(**values)


def field_docs() -> dict[str, str]:
    """Docstring under each ``Args`` field, read from its source."""
    import ast
    import inspect

    from cavshield.planner.train_maddpg import Args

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
