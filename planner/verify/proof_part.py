"""The proofs part: the configuration's side conditions, then the machine-checked lemmas of :mod:`proofs`.

Side conditions (:func:`planner.verify.config.side_condition_violations`) are checked first, one case
each; a violated one is a violation named in the report (and the lemmas that depend on it are expected
to fail too). The lemmas are those of ``python -m proofs``, instantiated with the configuration's
parameters where the proofs take them symbolically.
"""
from __future__ import annotations

import math
import time
from typing import Any

from planner.verify.config import VerifyConfig, side_condition_violations
from planner.verify.report import PartResult

#: Number of side conditions :func:`side_condition_violations` checks.
N_SIDE_CONDITIONS = 4


def _lemma_rows(outcome: Any) -> list[dict[str, Any]]:
    """Normalise what :func:`proofs.run_proofs` returns into rows ``{lemma, proved, solver, seconds, detail}``."""
    items = getattr(outcome, "results", outcome)
    rows = []
    for item in items:
        row = item if isinstance(item, dict) else {k: getattr(item, k) for k in dir(item)
                                                   if not k.startswith("_") and not callable(getattr(item, k))}
        rows.append(row)
    return rows


def _proved(row: dict[str, Any]) -> bool:
    for key in ("proved", "ok", "passed"):
        if key in row:
            return bool(row[key])
    status = str(row.get("result", row.get("status", ""))).lower()
    return status in ("proved", "unsat", "ok", "refuted as expected", "counterexample found (expected)")


def run_proofs_part(config: VerifyConfig, quick: bool = False, progress: bool = True) -> PartResult:
    """Side conditions + lemmas; returns the part's result (margin: NaN, proofs have none)."""
    began = time.perf_counter()
    violations = side_condition_violations(config)
    details: dict[str, Any] = {"side_condition_violations": violations, "lemmas": []}
    counterexample = None
    if violations:
        counterexample = {"part": "proofs", "config": config.to_dict(), "case": {
            "kind": "side_condition", "violations": violations}}
        details["counterexample_summary"] = "side conditions violated: " + "; ".join(violations)
    try:
        import proofs
        run_proofs = getattr(proofs, "run_proofs")
    except (ImportError, AttributeError):
        return PartResult("proofs", N_SIDE_CONDITIONS, len(violations), math.nan, time.perf_counter() - began,
                          details, counterexample,
                          error="the proofs package provides no run_proofs(params) yet (issue 4)")
    rows = _lemma_rows(run_proofs(config.shield))
    failed = [row for row in rows if not _proved(row)]
    details["lemmas"] = rows
    if failed and counterexample is None:
        counterexample = {"part": "proofs", "config": config.to_dict(),
                          "case": {"kind": "lemma", "lemmas": [str(r.get("lemma", r.get("name"))) for r in failed]}}
    return PartResult("proofs", N_SIDE_CONDITIONS + len(rows), len(violations) + len(failed), math.nan,
                      time.perf_counter() - began, details, counterexample)
