"""Run every lemma with z3 and cvc5 and summarise: ``run_proofs()``, the table, the JSON report.

Verdict rules (per lemma):

* a step (one query) is *proved* by a solver when that solver proved it (non-vacuous premises, ``¬claim``
  unsat). ``unknown`` / timeout never counts. Non-vacuity is a property of the premises, not of the
  solver: when z3 has found a witness, cvc5 only decides ``premises ∧ ¬claim`` (else it checks both);
* a lemma is **proved** when every step is proved by at least one solver, no solver found a
  counterexample to any step, and every lemma it ``uses`` (fact instances) is proved;
* a negative control **passes** when a solver finds its counterexample and no solver proves it.

The per-solver rows say which solver proved what; the exit status of ``python -m cavshield.proofs`` is 0 iff every
lemma is proved and every negative control passes.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

from cavshield.proofs.lemmas import LEMMAS, Lemma
from cavshield.proofs.model import ParamEnv
from cavshield.proofs.prove import (
    COUNTEREXAMPLE,
    PROVED,
    UNKNOWN,
    VACUOUS,
    Verdict,
    check,
    cvc5_batch,
    smtlib_job,
    split_facts,
)
from cavshield.proofs.z3_ops import SOLVERS, SmtOps
from cavshield.shield.params import ShieldParams

#: Default per-query limits [s]: z3 decides every step in well under a second; cvc5 gets less because
#: it times out on the steps it cannot do (each of its queries runs in a killed-on-timeout child).
DEFAULT_TIMEOUT_S = {"z3": 20.0, "cvc5": 3.5}


@dataclasses.dataclass(frozen=True)
class StepResult:
    """One step of one lemma decided by one solver."""

    step: str
    solver: str
    verdict: Verdict


@dataclasses.dataclass(frozen=True)
class LemmaResult:
    """Outcome of one lemma over all solvers.

    Fields:
        id / title / statement: the lemma (``statement``: its docstring's first paragraph).
        expect: ``"proved"`` or ``"counterexample"`` (negative control).
        passed: the lemma is proved (or, for a negative control, its counterexample was found).
        status: ``"proved"``, ``"not proved"``, ``"counterexample"`` (a positive lemma refuted: a bug),
            ``"vacuous premises"`` (e.g. a lemma's extra hypothesis is false for concrete parameters), or
            for negative controls ``"counterexample found"`` / ``"no counterexample"``.
        per_solver: solver → ``(status, time_s)`` over its steps: ``"proved"`` (all steps),
            ``"counterexample"``, ``"partial k/n"`` or ``"unknown"``.
        steps: every step's verdict per solver.
        blocked_by: used lemmas that are not proved (then ``passed`` is false).
    """

    id: str
    title: str
    statement: str
    expect: str
    passed: bool
    status: str
    per_solver: dict[str, tuple[str, float]]
    steps: tuple[StepResult, ...]
    blocked_by: tuple[str, ...] = ()

    def counterexample(self) -> dict[str, str]:
        """The first counterexample model any solver found (empty if none)."""
        for s in self.steps:
            if s.verdict.status == COUNTEREXAMPLE:
                return dict(s.verdict.model)
        return {}


def _statement(lemma: Lemma) -> str:
    doc = (lemma.statement.__doc__ or lemma.title).strip()
    return " ".join(doc.split("\n\n")[0].split())


def _build(lemma: Lemma, step_build: Any, params: ShieldParams | None) -> tuple[SmtOps, list, list, Any]:
    ops = SmtOps("z3")
    env = ParamEnv(ops, None if lemma.generic else params)
    premises, claim = step_build(ops, env)
    plain, facts = split_facts(premises)
    return ops, plain, facts, claim


def run_proofs(
    params: ShieldParams | None = None,
    symbolic: bool | None = None,
    solvers: Sequence[str] = SOLVERS,
    timeout_s: float | dict[str, float] | None = None,
    lemmas: Sequence[str] | None = None,
    workers: int = 2,
    refute: bool = True,
) -> list[LemmaResult]:
    """Prove the shield's lemmas; returns one :class:`LemmaResult` per lemma (facts F*, L1–L12, NC1–NC5).

    Args:
        params: concrete parameters to substitute (e.g. a verification config, possibly with
            ``allow_unsound=True``: a broken configuration then fails the lemmas that need the broken side
            condition, with a counterexample). ``None``: symbolic parameters under the side conditions.
            The generic facts F* are always proved over free constants (they do not depend on the
            configuration, so their instances are sound at any values).
        symbolic: ``True`` forces symbolic parameters (``params`` must then be ``None``); ``False`` with
            ``params=None`` uses the default :class:`ShieldParams`. Default: symbolic iff ``params is None``.
        solvers: any of ``("z3", "cvc5")``.
        timeout_s: per-query limit [s] for every solver, or a dict per solver (default
            :data:`DEFAULT_TIMEOUT_S`).
        lemmas: ids to run (default all); lemmas they ``use`` are added automatically.
        workers: concurrent cvc5 child processes.
        refute: for every positive lemma left unproved, try z3 on its whole statement for a
            counterexample (:data:`REFUTE_TIMEOUT_S`), so a broken configuration or formula reports a model.
    """
    if symbolic is True and params is not None:
        raise ValueError("run_proofs: give either params (concrete) or symbolic=True, not both")
    if symbolic is False and params is None:
        params = ShieldParams()
    unknown = [s for s in solvers if s not in SOLVERS]
    if unknown or not solvers:
        raise ValueError(f"run_proofs: solvers must be a non-empty subset of {SOLVERS}, got {list(solvers)}")
    limits = dict(DEFAULT_TIMEOUT_S)
    if isinstance(timeout_s, dict):
        limits.update(timeout_s)
    elif timeout_s is not None:
        if timeout_s <= 0:
            raise ValueError(f"run_proofs: timeout_s must be > 0, got {timeout_s}")
        limits = {s: float(timeout_s) for s in SOLVERS}
    selected = _with_dependencies(lemmas)

    verdicts: dict[tuple[str, str, str], Verdict] = {}
    cvc5_jobs: list[tuple[str, str, bool]] = []
    cvc5_keys: list[tuple[str, str, str]] = []
    for lemma in selected:
        for step in lemma.steps:
            witnessed = False
            if "z3" in solvers:
                ops, plain, facts, claim = _build(lemma, step.build, params)
                v = check(plain, claim, ops, limits["z3"], linear=step.linear, facts=facts)
                verdicts[(lemma.id, step.name, "z3")] = v
                witnessed = v.status != VACUOUS and not v.reason.startswith("non-vacuity")
            if "cvc5" in solvers:
                ops, plain, facts, claim = _build(lemma, step.build, params)
                # cvc5 decides a conjunction one conjunct at a time (same premises; equivalent, and much
                # faster for it on the nonlinear steps); the step is proved iff every conjunct is.
                for k, part in enumerate(_conjuncts(claim)):
                    cvc5_jobs.append(
                        smtlib_job(
                            plain, part, ops, linear=step.linear, facts=facts, nonvacuity=not witnessed and k == 0
                        )
                    )
                    cvc5_keys.append((lemma.id, step.name, "cvc5"))
    if cvc5_jobs:
        parts: dict[tuple[str, str, str], list[Verdict]] = {}
        for key, verdict in zip(cvc5_keys, cvc5_batch(cvc5_jobs, limits["cvc5"], workers)):
            parts.setdefault(key, []).append(verdict)
        for key, vs in parts.items():
            verdicts[key] = _combine_conjuncts(vs)
    results = _summarise(selected, solvers, verdicts)
    if refute and "z3" in solvers:
        results = [_refute(r, params, limits["z3"]) for r in results]
    return results


#: Time limit of a refutation attempt on a lemma that was not proved. [s]
REFUTE_TIMEOUT_S = 5.0


def _refute(result: LemmaResult, params: ShieldParams | None, timeout_s: float) -> LemmaResult:
    """For a positive lemma that was not proved through its steps (a linear step that fails only says
    ``unknown``), look for a counterexample to its whole statement with z3 (bounded time)."""
    if result.passed or result.expect != PROVED or result.status == COUNTEREXAMPLE or result.blocked_by:
        return result
    lemma = next(candidate for candidate in LEMMAS if candidate.id == result.id)
    ops, plain, facts, claim = _build(lemma, lemma.statement, params)
    verdict = check(plain, claim, ops, min(timeout_s, REFUTE_TIMEOUT_S), facts=facts)
    if verdict.status != COUNTEREXAMPLE:
        return result
    steps = result.steps + (StepResult("refutation of the statement", "z3", verdict),)
    return dataclasses.replace(result, status=COUNTEREXAMPLE, steps=steps)


def _conjuncts(claim: Any) -> list[Any]:
    """The top-level conjuncts of a z3 claim (the claim itself if it is not a conjunction)."""
    import z3

    return list(claim.children()) if z3.is_and(claim) else [claim]


def _combine_conjuncts(verdicts: list[Verdict]) -> Verdict:
    """One step's verdict from its conjuncts' verdicts: proved iff all are; a counterexample or a vacuous
    premise set wins; else unknown (with the first reason)."""
    total = sum(v.time_s for v in verdicts)
    for status in (VACUOUS, COUNTEREXAMPLE):
        for v in verdicts:
            if v.status == status:
                return dataclasses.replace(v, time_s=total)
    if all(v.status == PROVED for v in verdicts):
        return Verdict(PROVED, verdicts[0].solver, total)
    n = sum(v.status == PROVED for v in verdicts)
    reason = next(v.reason for v in verdicts if v.status != PROVED)
    return Verdict(
        UNKNOWN,
        verdicts[0].solver,
        total,
        reason=f"{n}/{len(verdicts)} conjuncts proved; {reason}" if len(verdicts) > 1 else reason,
    )


def _with_dependencies(ids: Sequence[str] | None) -> list[Lemma]:
    by_id = {lemma.id: lemma for lemma in LEMMAS}
    if ids is None:
        return list(LEMMAS)
    wanted: set[str] = set()
    todo = list(ids)
    while todo:
        i = todo.pop()
        if i not in by_id:
            raise ValueError(f"unknown lemma {i!r}; known: {sorted(by_id)}")
        if i not in wanted:
            wanted.add(i)
            todo.extend(by_id[i].uses)
    return [lemma for lemma in LEMMAS if lemma.id in wanted]


def _summarise(
    selected: list[Lemma], solvers: Sequence[str], verdicts: dict[tuple[str, str, str], Verdict]
) -> list[LemmaResult]:
    out: dict[str, LemmaResult] = {}
    for lemma in selected:  # LEMMAS lists every lemma after the ones it uses
        steps = tuple(StepResult(st.name, s, verdicts[(lemma.id, st.name, s)]) for st in lemma.steps for s in solvers)
        per_solver = {}
        for s in solvers:
            mine = [r.verdict for r in steps if r.solver == s]
            n_proved = sum(v.status == PROVED for v in mine)
            if any(v.status == COUNTEREXAMPLE for v in mine):
                status = COUNTEREXAMPLE
            elif n_proved == len(mine):
                status = PROVED
            elif n_proved:
                status = f"partial {n_proved}/{len(mine)}"
            else:
                status = UNKNOWN
            per_solver[s] = (status, sum(v.time_s for v in mine))
        refuted = any(r.verdict.status == COUNTEREXAMPLE for r in steps)
        every_step = all(any(r.verdict.status == PROVED for r in steps if r.step == st.name) for st in lemma.steps)
        if lemma.expect == "counterexample":
            passed = refuted and not any(r.verdict.status == PROVED for r in steps)
            status = "counterexample found" if passed else "no counterexample"
            blocked: tuple[str, ...] = ()
        else:
            blocked = tuple(u for u in lemma.uses if u in out and not out[u].passed)
            passed = every_step and not refuted and not blocked
            vacuous = any(r.verdict.status == VACUOUS for r in steps)
            status = (
                COUNTEREXAMPLE if refuted else (PROVED if passed else "vacuous premises" if vacuous else "not proved")
            )
        out[lemma.id] = LemmaResult(
            lemma.id, lemma.title, _statement(lemma), lemma.expect, passed, status, per_solver, steps, blocked
        )
    return list(out.values())


# --- presentation --------------------------------------------------------------------------------
def format_table(results: Sequence[LemmaResult]) -> str:
    """The report table: lemma / statement / solver / result / time, then the overall verdict per lemma."""
    rows = [("lemma", "statement", "solver", "result", "time [s]", "overall")]
    for r in results:
        first = True
        for solver, (status, t) in r.per_solver.items():
            n = sum(1 for s in r.steps if s.solver == solver)
            rows.append(
                (
                    r.id if first else "",
                    r.title if first else "",
                    solver,
                    f"{status} ({n} step{'s' if n != 1 else ''})",
                    f"{t:.2f}",
                    (("PASS" if r.passed else "FAIL") + f": {r.status}") if first else "",
                )
            )
            first = False
        if r.blocked_by:
            rows.append(("", f"  blocked by unproved {', '.join(r.blocked_by)}", "", "", "", ""))
        if r.expect == "counterexample" and r.passed:
            model = {k: v for k, v in r.counterexample().items() if "!" not in k and "/" not in k}
            rows.append(
                ("", "  counterexample: " + ", ".join(f"{k}={v}" for k, v in sorted(model.items())), "", "", "", "")
            )
        elif r.status == COUNTEREXAMPLE:
            rows.append(
                (
                    "",
                    "  COUNTEREXAMPLE: " + ", ".join(f"{k}={v}" for k, v in sorted(r.counterexample().items())),
                    "",
                    "",
                    "",
                    "",
                )
            )
    widths = [max(len(row[i]) for row in rows if not row[1].startswith("  ") or i != 1) for i in range(6)]
    widths[1] = min(widths[1], 76)
    lines = []
    for k, row in enumerate(rows):
        if row[1].startswith("  "):
            lines.append(" " * (widths[0] + 2) + row[1])
            continue
        lines.append("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip())
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def to_json(results: Sequence[LemmaResult], elapsed_s: float, params: ShieldParams | None) -> dict[str, Any]:
    """A JSON-serialisable report (every step's verdict, model and reason)."""
    return {
        "passed": all(r.passed for r in results),
        "elapsed_s": elapsed_s,
        "parameters": "symbolic" if params is None else dataclasses.asdict(params),
        "lemmas": [
            {
                "id": r.id,
                "title": r.title,
                "statement": r.statement,
                "expect": r.expect,
                "passed": r.passed,
                "status": r.status,
                "blocked_by": list(r.blocked_by),
                "per_solver": {s: {"status": st, "time_s": t} for s, (st, t) in r.per_solver.items()},
                "steps": [
                    {
                        "step": s.step,
                        "solver": s.solver,
                        "status": s.verdict.status,
                        "time_s": s.verdict.time_s,
                        "reason": s.verdict.reason,
                        "model": s.verdict.model,
                    }
                    for s in r.steps
                ],
            }
            for r in results
        ],
    }


def timed_run(**kwargs: Any) -> tuple[list[LemmaResult], float]:
    """:func:`run_proofs` and its wall-clock time [s]."""
    start = time.perf_counter()
    results = run_proofs(**kwargs)
    return results, time.perf_counter() - start
