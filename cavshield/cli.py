"""The `cavshield` command line.

Each sub-command lives next to the code it runs; this module only dispatches. A sub-command module
exposes ``register(subparsers)``, which adds its parser and sets ``func`` (a callable taking the parsed
namespace and returning an exit status). Modules import their heavy dependencies inside ``func`` so
that ``cavshield --help`` stays fast.

Errors: a ``ValueError`` (bad input, named by the code that raised it) or an ``OSError`` (a path that cannot
be read or written) prints ``error: ...`` and exits 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

#: Every sub-command module, in help order.
SUBCOMMAND_MODULES: tuple[str, ...] = (
    "cavshield.env.cli",  # simulate
    "cavshield.env.plan_study",  # plan-study
    "cavshield.planner.cli",  # train, evaluate
    "cavshield.perception.cli",  # perception generate|train|prune|evaluate
    "cavshield.verify.cli",  # verify
    "cavshield.reproduce.cli",  # reproduce
)


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser, with every sub-command that is installed."""
    parser = argparse.ArgumentParser(
        prog="cavshield",
        description="Shared-information safe behaviour planning for connected autonomous vehicles.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in SUBCOMMAND_MODULES:
        importlib.import_module(module_name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `cavshield` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except OSError as error:  # unreadable input, unwritable output path, full disk, ...
        print(f"error: {error.strerror or error}: {error.filename or ''}".rstrip(": "), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
