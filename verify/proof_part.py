"""The proofs part: the configuration's side conditions, then the machine-checked lemmas of :mod:`proofs`.

Side conditions (:func:`cavshield.verify.config.side_condition_violations`) are checked first, one case
each; a violated one is a violation named in the report. The lemmas are those of ``python -m cavshield.proofs``
(facts F*, lemmas L1-L12, negative controls NC*), run by :func:`cavshield.proofs.runner.run_proofs` with the
configuration's :class:`ShieldParams` substituted for the symbolic parameters (a configuration that
breaks a side condition then fails the lemmas that need it, with a solver model as counterexample).
``--quick`` uses z3 alone; the full run re-checks with cvc5 as well.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

from cavshield.verify.config import VerifyConfig, side_condition_violations
from cavshield.verify.report import PartResult

#: Number of side conditions :func:`side_condition_violations` checks.
N_SIDE_CONDITIONS = 4


def _row(result: Any) -> dict[str, Any]:
    """A JSON-serialisable row of one :class:`cavshield.proofs.runner.LemmaResult`."""
    return {
        "lemma": result.id,
        "title": result.title,
        "expect": result.expect,
        "passed": bool(result.passed),
        "status": result.status,
        "per_solver": {s: {"status": st, "seconds": float(t)} for s, (st, t) in result.per_solver.items()},
        "blocked_by": list(result.blocked_by),
        "counterexample": result.counterexample(),
    }


def run_lemmas(config: VerifyConfig, quick: bool = False, lemmas: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Rows of :func:`cavshield.proofs.runner.run_proofs` for the configuration's parameters."""
    from cavshield.proofs.runner import run_proofs

    solvers = ("z3",) if quick else ("z3", "cvc5")
    return [_row(r) for r in run_proofs(config.shield, solvers=solvers, lemmas=lemmas)]


def run_proofs_part(config: VerifyConfig, quick: bool = False, progress: bool = True) -> PartResult:
    """Side conditions + lemmas; returns the part's result (margin: NaN, proofs have none)."""
    began = time.perf_counter()
    violations = side_condition_violations(config)
    details: dict[str, Any] = {
        "side_condition_violations": violations,
        "lemmas": [],
        "solvers": ["z3"] if quick else ["z3", "cvc5"],
    }
    try:
        rows = run_lemmas(config, quick=quick)
    except ImportError as error:
        return PartResult(
            "proofs",
            N_SIDE_CONDITIONS,
            len(violations),
            math.nan,
            time.perf_counter() - began,
            details,
            error=f"the proofs package cannot be imported: {error}",
        )
    details["lemmas"] = rows
    failed = [row for row in rows if not row["passed"]]
    counterexample = None
    if violations or failed:
        counterexample = {
            "part": "proofs",
            "config": config.to_dict(),
            "case": {
                "side_condition_violations": violations,
                "failed_lemmas": [row["lemma"] for row in failed],
                "models": {row["lemma"]: row["counterexample"] for row in failed},
                "quick": quick,
            },
        }
        summary = []
        if violations:
            summary.append("side conditions violated: " + "; ".join(violations))
        if failed:
            summary.append("not proved: " + ", ".join(f"{row['lemma']} ({row['status']})" for row in failed))
        details["counterexample_summary"] = " | ".join(summary)
    return PartResult(
        "proofs",
        N_SIDE_CONDITIONS + len(rows),
        len(violations) + len(failed),
        math.nan,
        time.perf_counter() - began,
        details,
        counterexample,
    )


def format_lemma_table(rows: list[dict[str, Any]]) -> str:
    """lemma / title / solver results / verdict, one line per lemma."""
    lines = []
    for row in rows:
        solvers = ", ".join(f"{s}: {v['status']} ({v['seconds']:.1f} s)" for s, v in row["per_solver"].items())
        lines.append(f"  {row['lemma']:<4} | {row['title'][:56]:<56} | {row['status']:<15} | {solvers}")
    return "\n".join(lines)
