"""``python -m cavshield.proofs``: prove the shield's lemmas with z3 and cvc5, print the table, exit 0 iff all pass.

Examples::

    python -m cavshield.proofs                          # symbolic parameters, both solvers
    python -m cavshield.proofs --json proofs.json       # also write the full report (atomically)
    python -m cavshield.proofs --concrete               # the default ShieldParams substituted
    python -m cavshield.proofs --solvers z3 --lemmas L4,L9
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from cavshield.proofs.runner import format_table, timed_run, to_json
from cavshield.shield.files import write_json_atomic


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser."""
    parser = argparse.ArgumentParser(prog="python -m cavshield.proofs", description=__doc__.split("\n")[0])
    parser.add_argument("--json", metavar="PATH", help="write the full report as JSON (atomic)")
    parser.add_argument("--solvers", default="z3,cvc5", help="comma-separated subset of z3,cvc5")
    parser.add_argument("--lemmas", default=None, help="comma-separated lemma ids (default: all)")
    parser.add_argument(
        "--timeout",
        type=float,
        default=None,
        metavar="S",
        help="per-query limit for every solver [s] (default: z3 20, cvc5 3.5)",
    )
    parser.add_argument(
        "--concrete", action="store_true", help="substitute the default ShieldParams instead of symbolic parameters"
    )
    parser.add_argument("--workers", type=int, default=2, help="concurrent cvc5 processes (default 2)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    from cavshield.shield.files import require_output_folder

    require_output_folder(parser, args.json, "--json")  # a missing folder fails now, not after the work
    solvers = tuple(s.strip() for s in args.solvers.split(",") if s.strip())
    lemmas = None if args.lemmas is None else [s.strip() for s in args.lemmas.split(",") if s.strip()]
    try:
        results, elapsed = timed_run(
            symbolic=not args.concrete, solvers=solvers, timeout_s=args.timeout, lemmas=lemmas, workers=args.workers
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_table(results))
    n_pass = sum(r.passed for r in results)
    print(
        f"\n{n_pass}/{len(results)} passed ({'concrete default ShieldParams' if args.concrete else 'symbolic parameters'}); "
        f"total {elapsed:.1f} s"
    )
    if args.json:
        from cavshield.shield.params import ShieldParams

        write_json_atomic(args.json, to_json(results, elapsed, ShieldParams() if args.concrete else None))
    return 0 if n_pass == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())
