"""``cavshield train`` and ``cavshield evaluate`` (registered by ``cavshield.cli``).

``train`` has one flag per field of ``cavshield.planner.train_maddpg.Args`` (``--cav-ratio`` for
``cav_ratio``), grouped by the sections of ``Args``; ``--help`` shows the common ones (:data:`COMMON_FIELDS`)
with the first sentence of their docstrings (:func:`summary`), ``--help-all`` every flag with its whole docstring, as plain
text. Heavy libraries (torch, the simulator) are imported inside the handlers, so ``cavshield --help`` is
fast. Bad input raises ``ValueError`` naming the flag (a ``CheckpointError`` for a missing, corrupt or
incompatible checkpoint), which the dispatcher prints as ``error: ...`` with exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from cavshield.planner.train_maddpg import Args

#: ``Args`` fields whose flags plain ``cavshield train --help`` shows; ``--help-all`` shows every field.
COMMON_FIELDS = (
    "algo",
    "seed",
    "out",
    "resume",
    "cav_ratio",
    "cav_controller",
    "density",
    "n_vehicles",
    "episodes",
    "steps",
    "num_envs",
    "learning_rate",
    "hidden_size",
    "policy_prior",
    "prior_bonus",
    "eval_every",
    "eval_episodes",
    "selection",
    "progress",
    "torch_threads",
)
#: ``Args`` fields set from the environment at run time, not flags.
COMPUTED_FIELDS = ("n_agents", "obs_size", "shield_config_values")
#: Configuration fields behind the ``train`` and ``evaluate`` flags that are not fields of ``Args`` or
#: ``EvalConfig`` (the simulator's own checks name them).
SCENARIO_FLAGS = {
    "FreewayConfig.n_vehicles": "--n-vehicles",
    "FreewayConfig.cav_ratio": "--cav-ratio",
    "FreewayConfig.density": "--density",
    "FreewayConfig.n_lanes": "--n-lanes",
    "SimConfig.n_lanes": "--n-lanes",
    "SimConfig.decision_period": "--decision-period",
}
#: What ``cavshield train --help`` and ``--help-all`` say first.
TRAIN_DESCRIPTION = (
    "Safe actor-critic (Han et al., AAAI-23, Algorithm 1) / MADDPG training. Every flag is a field of "
    "cavshield.planner.train_maddpg.Args; --preset paper starts from the paper's hyper-parameter table "
    "(README: where and why the defaults depart from it)."
)
_RST_ROLE = re.compile(r":(?:func|class|meth|mod|data|attr|obj):`~?([^`]+)`")
_LITERAL = re.compile(r"``([^`]+)``")
_CONFIG_FIELD = re.compile(r"\b(?:Args|EvalConfig)\.([a-z_][a-z0-9_]*)")


def flag(field: str) -> str:
    """The command-line flag of a configuration field.

    >>> flag("cav_ratio")
    '--cav-ratio'
    """
    return "--" + field.replace("_", "-")


def flag_message(message: str) -> str:
    """``message`` with every ``Args.<field>`` / ``EvalConfig.<field>`` (and :data:`SCENARIO_FLAGS`) replaced
    by the flag that sets it.

    >>> flag_message("Args.burn_in must be in [0, Args.sequence_length - 1), got 9")
    '--burn-in must be in [0, --sequence-length - 1), got 9'
    """
    for name, option in SCENARIO_FLAGS.items():
        message = re.sub(rf"\b{re.escape(name)}\b", option, message)
    return _CONFIG_FIELD.sub(lambda match: flag(match.group(1)), message)


def plain_text(doc: str, fields: set[str]) -> str:
    """A docstring as plain help text: RST roles and literals without their markup, a literal that names
    one of ``fields`` as its flag, whitespace collapsed, ``%`` escaped for argparse.

    >>> plain_text("w of :func:`a.b` for ``steps`` (``x = 1``)", {"steps"})
    'w of a.b for --steps (x = 1)'
    """
    text = _RST_ROLE.sub(r"\1", " ".join(doc.split()))
    text = _LITERAL.sub(lambda m: flag(m.group(1)) if m.group(1) in fields else m.group(1), text)
    return text.replace("%", "%%")


def summary(text: str, limit: int = 150) -> str:
    """The first sentence of ``text`` (up to a full stop followed by a space and a capital, a digit or a
    bracket; "et al." does not end one), without its parenthetical remarks (a bracket after a space) if it is
    longer than ``limit`` characters.

    >>> summary("Fraction of CAVs (Smith et al. 2020). None keeps the default.")
    'Fraction of CAVs (Smith et al. 2020).'
    >>> summary("A rule: none (KL) or mobil (MOBIL, Kesting et al. 2007): long.", limit=20)
    'A rule: none or mobil: long.'
    """
    sentence = re.split(r"(?<=[\w)\]])(?<!et al)\.\s+(?=[A-Z0-9(])", text, maxsplit=1)[0].rstrip(".") + "."
    if len(sentence) > limit:
        while re.search(r"\s\([^()]*\)", sentence):
            sentence = re.sub(r"\s+\([^()]*\)", "", sentence)
        sentence = re.sub(r"\s+([,:;.])", r"\1", sentence)
    return sentence


def register(subparsers) -> None:
    """Add the ``train`` and ``evaluate`` sub-commands."""
    train = subparsers.add_parser(
        "train",
        help="train the safe actor-critic (or MADDPG without the shield) on the batched freeway",
        description=TRAIN_DESCRIPTION + " This help lists the common flags; --help-all lists every flag with "
        "its full description.",
        usage="%(prog)s [--preset NAME] [--algo ALGO] [--out DIR] [--resume] [options]",
    )
    add_arguments(train)
    train.set_defaults(func=run_train)

    evaluate = subparsers.add_parser(
        "evaluate",
        help="evaluate a trained policy or a baseline (idm-gap, idm-mobil, obs-mobil, speed-gain, keep-lane) "
        "and print the metrics",
    )
    evaluate.add_argument(
        "--policy",
        required=True,
        help="run directory (or checkpoint.pt) of 'cavshield train', or idm-gap / idm-mobil / obs-mobil / "
        "speed-gain / keep-lane",
    )
    evaluate.add_argument("--cav-ratio", type=float, default=None, help="CAV fraction (default: the checkpoint's; 0.6)")
    evaluate.add_argument(
        "--cav-controller",
        choices=["cooperative", "idm"],
        default=None,
        help="CAV car following: the shield-gap law with V2V feed-forward, or the HDVs' IDM (default: the "
        "checkpoint's; cooperative)",
    )
    evaluate.add_argument(
        "--density",
        type=float,
        default=None,
        help="traffic density ρ [vehicles / 10 m] (default: the checkpoint's; 0.3)",
    )
    evaluate.add_argument(
        "--scenario",
        default=None,
        help="scenario name: freeway, lane-drop, trucks, obstacle-corner (default: the checkpoint's; freeway)",
    )
    evaluate.add_argument(
        "--v2v",
        choices=["on", "off"],
        default=None,
        help="on a road with curves (obstacle-corner): line-of-sight occlusion for the CAVs' sight and the "
        "shield, with (on) or without (off) shared free-space and obstacle reports (default: the checkpoint's; "
        "no occlusion)",
    )
    evaluate.add_argument(
        "--compare-v2v",
        action="store_true",
        help="evaluate with --v2v off and on on the same seeds and print them side by side (v̄ gain with its "
        "paired standard error, jam change)",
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
    evaluate.add_argument(
        "--shield-config",
        default=None,
        metavar="PATH|paper|realistic",
        help="shield configuration (default: the checkpoint's; paper for the baselines); a checkpoint trained "
        "under another one is refused unless --allow-shield-config-mismatch",
    )
    evaluate.add_argument(
        "--allow-shield-config-mismatch",
        action="store_true",
        help="evaluate a checkpoint under a --shield-config other than the one it was trained with",
    )
    evaluate.add_argument("--json", default=None, metavar="PATH", help="also write the metrics as JSON")
    evaluate.add_argument("--video", default=None, metavar="PATH", help="write the first episode as .gif / .mp4")
    evaluate.add_argument(
        "--backend",
        choices=["cavshield", "highway-env"],
        default="cavshield",
        help="simulator: cavshield's freeway, or highway-v0 through the shield's adapter (policies random, "
        "aggressive, idm-mobil, speed-gain or a run directory of 'cavshield train', the last two on cavshield's "
        "observation of the controlled vehicle; shielded beside unshielded on the same seeds)",
    )
    evaluate.add_argument("--workers", type=int, default=1, help="processes for --backend highway-env")
    evaluate.add_argument(
        "--cache",
        default=None,
        metavar="DIR",
        help="--backend highway-env: keep each finished episode in DIR (one JSON each), so that a rerun resumes",
    )
    evaluate.set_defaults(func=run_evaluate)


def run_train(namespace: argparse.Namespace) -> int:
    """Handler of ``cavshield train``."""
    from cavshield.planner.train_maddpg import main

    try:
        summary = main(args_from_namespace(namespace))
    except ValueError as error:
        error.args = (flag_message(str(error)),)
        raise
    print(json.dumps(summary, indent=2))
    return 0


def run_evaluate(namespace: argparse.Namespace) -> int:
    """Handler of ``cavshield evaluate``."""
    from cavshield.planner.evaluate import (
        EvalConfig,
        compare_v2v,
        evaluate,
        format_metrics,
        format_v2v_comparison,
        write_json,
    )
    from cavshield.shield.files import require_parent_folder

    if namespace.json:
        require_parent_folder(namespace.json, "--json")
    if namespace.cache is not None and namespace.backend != "highway-env":
        raise ValueError("--cache is an option of --backend highway-env")
    if namespace.backend == "highway-env":
        from cavshield.env.highway_env_episodes import HIGHWAY_POLICIES, evaluate_highway, format_highway

        decider = None
        if namespace.policy not in HIGHWAY_POLICIES:  # speed-gain or a run directory: cavshield's observation
            from cavshield.env.highway_env_episodes import HIGHWAY_CONFIG
            from cavshield.planner.highway_policies import ObservationDecider

            if namespace.policy != "speed-gain" and not Path(namespace.policy).exists():
                raise ValueError(
                    f"--policy with --backend highway-env must be one of {HIGHWAY_POLICIES}, speed-gain or a run "
                    f"directory / checkpoint, got {namespace.policy!r}"
                )
            period = 1.0 / HIGHWAY_CONFIG["policy_frequency"]
            decider = ObservationDecider(namespace.policy, int(HIGHWAY_CONFIG["duration"] / period), period)
        result = evaluate_highway(
            namespace.policy,
            namespace.episodes,
            namespace.seed,
            namespace.workers,
            decider=decider,
            cache=namespace.cache,
            progress=True,
        )
        print(format_highway(namespace.policy, result))
        if namespace.json:
            from cavshield.shield.files import write_json_atomic

            write_json_atomic(namespace.json, {"policy": namespace.policy, **result})
        return 0

    try:
        config = EvalConfig(
            policy=namespace.policy,
            cav_ratio=namespace.cav_ratio,
            cav_controller=namespace.cav_controller,
            density=namespace.density,
            scenario=namespace.scenario,
            v2v=namespace.v2v,
            episodes=namespace.episodes,
            steps=namespace.steps,
            num_envs=namespace.num_envs,
            seed=namespace.seed,
            shielded=namespace.shielded,
            video=namespace.video,
            shield_config=namespace.shield_config,
            allow_shield_config_mismatch=namespace.allow_shield_config_mismatch,
        )
        if namespace.compare_v2v:
            if namespace.v2v is not None:
                raise ValueError("--compare-v2v runs --v2v off and on itself: drop --v2v")
            if namespace.video:
                raise ValueError("--compare-v2v writes no --video (two runs)")
            metrics = compare_v2v(config)
        else:
            metrics = evaluate(config)
    except ValueError as error:
        error.args = (flag_message(str(error)),)
        raise
    print(format_v2v_comparison(metrics) if namespace.compare_v2v else format_metrics(metrics))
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


class _HelpAll(argparse.Action):
    """``--help-all``: print the help of every flag, with its whole docstring, and exit."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        description = TRAIN_DESCRIPTION + " This help lists every flag."
        full = argparse.ArgumentParser(prog=parser.prog, description=description, usage=parser.usage)
        add_arguments(full, full=True)
        full.print_help()
        parser.exit()


def add_arguments(parser: argparse.ArgumentParser, full: bool = False) -> None:
    """One ``--flag`` per ``cavshield.planner.train_maddpg.Args`` field (``--cav-ratio`` for ``cav_ratio``),
    in one argument group per section of ``Args`` (:func:`field_sections`), and ``--preset``
    (``PRESETS``). ``full``: every flag shows its whole docstring; else only :data:`COMMON_FIELDS` show, with
    their first sentence (the others still parse), and ``--help-all`` prints the full help."""
    from cavshield.planner.presets import PRESETS
    from cavshield.planner.train_maddpg import Args

    docs = field_docs()
    names = set(docs)
    parser.add_argument("--help-all", action=_HelpAll, help="show every flag, with its full description, and exit")
    preset_help = "start from a named configuration, then apply the other flags: 'default' (the Args defaults)"
    preset_help += " or 'paper' (the paper's hyper-parameter table and Algorithm 1 as written"
    preset_help += (": " + ", ".join(f"{k}={v}" for k, v in PRESETS["paper"].items()) + ")") if full else ")"
    parser.add_argument("--preset", choices=sorted(PRESETS), default="default", help=preset_help)
    fields = {field.name: field for field in dataclasses.fields(Args)}
    for title, section in field_sections():
        group = parser.add_argument_group(title)
        for name in section:
            field = fields[name]
            default = field.default
            text = plain_text(docs.get(name, ""), names)
            if full:
                help_text = f"{text} (default: {default})"
            elif name in COMMON_FIELDS:
                help_text = f"{summary(text)} (default: {default})"
            else:
                help_text = argparse.SUPPRESS
            if field.type in ("bool", bool):
                action = _recording(argparse.BooleanOptionalAction)
                group.add_argument(flag(name), default=default, action=action, help=help_text)
                continue
            kind = {"int": int, "float": float, "int | None": int, "float | None": float}.get(str(field.type), str)
            store = _recording(argparse._StoreAction)
            group.add_argument(flag(name), type=kind, default=default, action=store, help=help_text)


def args_from_namespace(namespace: argparse.Namespace) -> Args:
    """``Args`` from a parsed namespace (unknown attributes such as ``func`` are ignored): the ``--preset``'s
    values for the fields not given on the command line, the flags' values for the others."""
    from cavshield.planner.presets import PRESETS
    from cavshield.planner.train_maddpg import Args

    names = {f.name for f in dataclasses.fields(Args)} - set(COMPUTED_FIELDS)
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


def field_sections() -> list[tuple[str, list[str]]]:
    """``(title, field names)`` of each ``# --- title (note) ---`` section of ``Args``, in source order, the
    note left out; the fields under ``# computed at runtime`` (not flags) are not listed."""
    import inspect

    from cavshield.planner.train_maddpg import Args

    sections: list[tuple[str, list[str]]] = []
    for line in inspect.getsource(Args).splitlines():
        header = re.match(r"\s*# --- (.+?) -{3,}\s*$", line)
        if header:
            sections.append((re.sub(r"\s*\(.*\)$", "", header.group(1)), []))
        elif line.strip() == "# computed at runtime":
            break
        else:
            field = re.match(r"    ([a-z_][a-z0-9_]*): ", line)
            if field and sections:
                sections[-1][1].append(field.group(1))
    return sections
