"""The single proof helper: non-vacuity first, then ``Not(claim)`` must be ``unsat`` within a timeout.

:func:`check` returns a :class:`Verdict` and never raises on a failed proof; :func:`prove` raises
:class:`ProofFailed` (with the solver's model) unless the claim is proved. ``unknown`` and timeouts are
failures, never "proved". Nothing here prints (unlike ``z3.prove``).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

from cavshield.proofs.z3_ops import SmtOps

#: Verdict statuses.
PROVED = "proved"
COUNTEREXAMPLE = "counterexample"
VACUOUS = "vacuous"
UNKNOWN = "unknown"

#: Default per-query time limit. [s]
DEFAULT_TIMEOUT_S = 20.0


@dataclasses.dataclass(frozen=True)
class Verdict:
    """Outcome of one query.

    Fields:
        status: ``"proved"`` (premises sat, premises ∧ ¬claim unsat), ``"counterexample"`` (premises ∧
            ¬claim sat; ``model`` holds it), ``"vacuous"`` (premises unsat: nothing was shown) or
            ``"unknown"`` (timeout / incomplete; ``reason`` says why).
        solver: ``"z3"`` or ``"cvc5"``.
        time_s: wall-clock time of both checks. [s]
        model: variable name → value (as text) for a counterexample (or the witness of non-vacuity).
        reason: the solver's reason for ``unknown``, empty otherwise.
    """

    status: str
    solver: str
    time_s: float
    model: dict[str, str] = dataclasses.field(default_factory=dict)
    reason: str = ""

    @property
    def proved(self) -> bool:
        """Whether the claim was proved."""
        return self.status == PROVED


class ProofFailed(AssertionError):
    """A claim that was not proved; ``verdict`` carries the counterexample model or the reason."""

    def __init__(self, verdict: Verdict, label: str = "") -> None:
        self.verdict = verdict
        detail = verdict.reason if verdict.status != COUNTEREXAMPLE else _format_model(verdict.model)
        super().__init__(f"{label or 'claim'}: {verdict.status} ({verdict.solver}): {detail}")


def _format_model(model: dict[str, str]) -> str:
    return ", ".join(f"{k} = {v}" for k, v in sorted(model.items()) if "!" not in k) or "(empty model)"


def _new_solver(ops: SmtOps, timeout_s: float) -> Any:
    smt = ops.smt
    ms = max(1, int(timeout_s * 1000))
    if ops.solver == "z3":
        # Pure nonlinear real arithmetic: z3's nlsat (a complete decision procedure for QF_NRA).
        solver = smt.SolverFor("QF_NRA")
        solver.set("timeout", ms)
    else:
        solver = smt.SolverFor("QF_NRA")
        solver.set("nl-cov", True)  # cylindrical algebraic coverings: complete for QF_NRA
        solver.set("tlimit-per", ms)
    return solver


def _model_dict(ops: SmtOps, solver: Any) -> dict[str, str]:
    try:
        model = solver.model()
        return {str(d): str(model[d]) for d in model.decls()}
    except Exception as exc:  # noqa: BLE001 — a model that cannot be printed is still a counterexample
        return {"<model unavailable>": repr(exc)}


def _check_sat(ops: SmtOps, assertions: Sequence[Any], timeout_s: float) -> tuple[str, dict[str, str], str]:
    solver = _new_solver(ops, timeout_s)
    for a in assertions:
        solver.add(a)
    result = str(solver.check())
    if result == "sat":
        return "sat", _model_dict(ops, solver), ""
    if result == "unsat":
        return "unsat", {}, ""
    try:
        reason = str(solver.reason_unknown())
    except Exception:  # noqa: BLE001
        reason = "unknown"
    return "unknown", {}, reason or "unknown"


def linear_abstraction(terms: Sequence[Any]) -> list[Any]:
    """Replace every nonlinear arithmetic subterm of z3 ``terms`` by a fresh real (one per distinct term).

    Nonlinear: a product of two or more non-numeral factors, a division by a non-numeral, a power.
    Each term is first put in z3's normal form (``z3.simplify``: ``0 * x`` → 0, polynomials in a
    canonical order), so that equal subterms built along different paths coincide. Syntactically equal
    subterms (z3 hash-conses its terms) get the same variable, so facts stated on
    the same subterms stay connected. This is an over-approximation: every model of the original gives
    a model of the abstraction, so ``unsat`` of the abstraction proves the original; ``sat`` proves
    nothing (the abstraction may be too coarse) and is reported as ``unknown``.
    """
    import z3

    atoms: dict[int, tuple[Any, Any]] = {}
    seen: set[int] = set()

    def is_num(e: Any) -> bool:
        return z3.is_rational_value(e) or z3.is_algebraic_value(e) or z3.is_int_value(e)

    def collect(e: Any) -> None:
        key = e.get_id()
        if key in seen:
            return
        seen.add(key)
        if not (z3.is_app(e) and e.num_args() > 0):
            return
        kind = e.decl().kind()
        kids = e.children()
        nonlinear = (
            (kind == z3.Z3_OP_MUL and sum(not is_num(k) for k in kids) >= 2)
            or (kind == z3.Z3_OP_DIV and not is_num(kids[1]))
            or kind == z3.Z3_OP_POWER
        )
        if nonlinear and z3.is_arith(e):
            atoms[key] = (e, z3.Real(f"nl!{key}"))
            return  # outermost nonlinear term: its inside disappears with it
        for k in kids:
            collect(k)

    simplified = [z3.simplify(t) for t in terms]
    for t in simplified:
        collect(t)
    pairs = list(atoms.values())
    return [z3.substitute(t, *pairs) if pairs else t for t in simplified]


def check(
    premises: Sequence[Any],
    claim: Any,
    ops: SmtOps,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    *,
    linear: bool = False,
    solver: str | None = None,
    facts: Sequence[Any] = (),
) -> Verdict:
    """Check ``premises ⇒ claim`` with the solver of ``ops``; ``ops.side_constraints`` join the premises.

    1. ``premises`` must be satisfiable (else ``"vacuous"``: an implication from false premises shows
       nothing);
    2. ``premises ∧ ¬claim`` must be unsatisfiable (else ``"counterexample"`` with the model).

    Either check returning ``unknown`` (incl. the ``timeout_s`` limit, per check) gives ``"unknown"``.

    Args:
        linear: decide step 2 on the :func:`linear_abstraction` (z3 terms only); a ``sat`` answer then
            gives ``"unknown"``, never ``"counterexample"``.
        facts: instances of already proved (valid) formulas: used to refute ``¬claim`` only (adding a
            valid formula cannot change whether the premises are satisfiable).
        solver: ``"cvc5"`` with z3 terms: export both queries as SMT-LIB 2 and decide them with cvc5 in a
            child process that is killed at ``timeout_s`` (cvc5's own limit is not always honoured on
            nonlinear problems). Default: the solver of ``ops``.
    """
    solver = solver or ops.solver
    if linear and ops.solver != "z3":
        raise ValueError("check(linear=True) needs z3 terms (SmtOps('z3')); export them for cvc5 with solver='cvc5'")
    start = time.perf_counter()
    hyps = list(premises) + list(ops.side_constraints)
    run = _check_sat if solver == ops.solver else _check_sat_cvc5_smtlib
    status, witness, reason = run(ops, hyps, timeout_s)
    if status == "unknown":
        return Verdict(UNKNOWN, solver, time.perf_counter() - start, reason=f"non-vacuity check: {reason}")
    if status == "unsat":
        return Verdict(VACUOUS, solver, time.perf_counter() - start, reason="premises are unsatisfiable")
    query = hyps + list(facts) + [ops.smt.Not(claim)]
    if linear:
        query = linear_abstraction(query)
    status, model, reason = run(ops, query, timeout_s)
    elapsed = time.perf_counter() - start
    if status == "unsat":
        return Verdict(PROVED, solver, elapsed)
    if status == "sat" and not linear:
        return Verdict(COUNTEREXAMPLE, solver, elapsed, model=model)
    if status == "sat":
        return Verdict(UNKNOWN, solver, elapsed, reason="linear abstraction is satisfiable (too coarse)")
    return Verdict(UNKNOWN, solver, elapsed, reason=reason)


def to_smtlib(assertions: Sequence[Any]) -> str:
    """SMT-LIB 2 text of z3 ``assertions`` (declarations + asserts, no ``check-sat``)."""
    import z3

    s = z3.Solver()
    for a in assertions:
        s.add(a)
    return s.to_smt2().replace("(check-sat)", "")


def _cvc5_child(text: str, conn: Any) -> None:  # pragma: no cover - runs in a child process
    try:
        import cvc5

        slv = cvc5.Solver()
        slv.setOption("produce-models", "true")
        slv.setOption("nl-cov", "true")
        slv.setLogic("QF_NRA")
        sm = cvc5.SymbolManager(slv.getTermManager()) if hasattr(slv, "getTermManager") else cvc5.SymbolManager(slv)
        parser = cvc5.InputParser(slv, sm)
        parser.setStringInput(cvc5.InputLanguage.SMT_LIB_2_6, text, "query")
        while True:
            cmd = parser.nextCommand()
            if cmd.isNull():
                break
            cmd.invoke(slv, sm)
        result = slv.checkSat()
        if result.isSat():
            model = {str(t): str(slv.getValue(t)) for t in sm.getDeclaredTerms()}
            conn.send(("sat", model, ""))
        elif result.isUnsat():
            conn.send(("unsat", {}, ""))
        else:
            conn.send(("unknown", {}, str(result.getUnknownExplanation())))
    except Exception as exc:  # noqa: BLE001 — reported as unknown, never as proved
        conn.send(("unknown", {}, f"cvc5 error: {exc}"))
    finally:
        conn.close()


def _check_sat_cvc5_smtlib(ops: SmtOps, assertions: Sequence[Any], timeout_s: float) -> tuple[str, dict[str, str], str]:
    import multiprocessing as mp

    text = to_smtlib(assertions)
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_cvc5_child, args=(text, child), daemon=True)
    proc.start()
    child.close()
    try:
        if parent.poll(timeout_s):
            return parent.recv()
        return "unknown", {}, "timeout"
    except EOFError:
        return "unknown", {}, f"cvc5 child exited with code {proc.exitcode}"
    finally:
        if proc.is_alive():
            proc.kill()
        proc.join()
        parent.close()


def split_facts(premises: Sequence[Any]) -> tuple[list[Any], list[Any]]:
    """Split a premise list into ``(premises, facts)``: items with a ``term`` attribute
    (:class:`cavshield.proofs.lemmas.base.Fact`) are fact instances."""
    plain = [p for p in premises if not hasattr(p, "term")]
    return plain, [p.term for p in premises if hasattr(p, "term")]


def prove(
    premises: Sequence[Any], claim: Any, ops: SmtOps, timeout_s: float = DEFAULT_TIMEOUT_S, label: str = ""
) -> Verdict:
    """Like :func:`check`, but raise :class:`ProofFailed` (with the model) unless the claim is proved.

    >>> from cavshield.proofs.z3_ops import SmtOps
    >>> ops = SmtOps("z3"); x = ops.real("x")
    >>> prove([x > 1], x * x > 1, ops).status
    'proved'
    """
    plain, facts = split_facts(premises)
    verdict = check(plain, claim, ops, timeout_s, facts=facts)
    if not verdict.proved:
        raise ProofFailed(verdict, label)
    return verdict


def _cvc5_pair_child(nonvac_text: str, query_text: str, conn: Any) -> None:  # pragma: no cover - child
    class _Conn:
        def __init__(self) -> None:
            self.value = None

        def send(self, value: Any) -> None:
            self.value = value

        def close(self) -> None:
            pass

    first = _Conn()
    if nonvac_text is None:  # non-vacuity already established (by z3's witness)
        first.value = ("sat", {}, "")
    else:
        _cvc5_child(nonvac_text, first)
    if first.value[0] != "sat":
        conn.send(("nonvacuity",) + tuple(first.value))
        conn.close()
        return
    second = _Conn()
    _cvc5_child(query_text, second)
    conn.send(("query",) + tuple(second.value))
    conn.close()


def cvc5_batch(jobs: Sequence[tuple[str | None, str, bool]], timeout_s: float, workers: int = 2) -> list[Verdict]:
    """Decide SMT-LIB 2 jobs ``(premises_text, query_text, linear)`` with cvc5, ``workers`` child processes
    at a time, each killed after ``timeout_s`` (non-vacuity check + refutation together).
    ``premises_text = None`` skips the non-vacuity check (established by another solver's witness).

    Same verdict rules as :func:`check`; the time of a verdict is its child's wall-clock time.
    """
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    results: list[Verdict | None] = [None] * len(jobs)
    pending = list(range(len(jobs)))
    running: dict[int, tuple[Any, Any, float]] = {}
    limit = timeout_s
    while pending or running:
        while pending and len(running) < max(1, workers):
            i = pending.pop(0)
            parent, child = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_cvc5_pair_child, args=(jobs[i][0], jobs[i][1], child), daemon=True)
            proc.start()
            child.close()
            running[i] = (proc, parent, time.perf_counter())
        for i, (proc, parent, start) in list(running.items()):
            elapsed = time.perf_counter() - start
            done = parent.poll(0.01)
            if not done and elapsed < limit:
                continue
            linear = jobs[i][2]
            if done:
                try:
                    phase, status, model, reason = parent.recv()
                except EOFError:
                    phase, status, model, reason = "query", "unknown", {}, f"cvc5 child exited ({proc.exitcode})"
            else:
                phase, status, model, reason = "query", "unknown", {}, "timeout"
            if proc.is_alive():
                proc.kill()
            proc.join()
            parent.close()
            del running[i]
            if phase == "nonvacuity":
                verdict = Verdict(
                    VACUOUS if status == "unsat" else UNKNOWN,
                    "cvc5",
                    elapsed,
                    reason="premises are unsatisfiable" if status == "unsat" else f"non-vacuity check: {reason}",
                )
            elif status == "unsat":
                verdict = Verdict(PROVED, "cvc5", elapsed)
            elif status == "sat" and not linear:
                verdict = Verdict(COUNTEREXAMPLE, "cvc5", elapsed, model=model)
            elif status == "sat":
                verdict = Verdict(UNKNOWN, "cvc5", elapsed, reason="linear abstraction is satisfiable (too coarse)")
            else:
                verdict = Verdict(UNKNOWN, "cvc5", elapsed, reason=reason)
            results[i] = verdict
    return [r for r in results if r is not None]


def smtlib_job(
    premises: Sequence[Any],
    claim: Any,
    ops: SmtOps,
    *,
    linear: bool = False,
    facts: Sequence[Any] = (),
    nonvacuity: bool = True,
) -> tuple[str | None, str, bool]:
    """The two SMT-LIB 2 queries of :func:`check` (z3 terms) as a :func:`cvc5_batch` job
    (``nonvacuity=False``: the premises are already known to be satisfiable)."""
    hyps = list(premises) + list(ops.side_constraints)
    query = hyps + list(facts) + [ops.smt.Not(claim)]
    if linear:
        query = linear_abstraction(query)
    return (to_smtlib(hyps) if nonvacuity else None), to_smtlib(query), linear
