"""Symbolic back-ends of :class:`cavshield.shield.ops.Ops` over SMT solvers (z3 and cvc5).

The shield writes every formula once against :mod:`cavshield.shield.ops`; evaluating that code with an
:class:`SmtOps` object and symbolic arguments yields the formula as a solver expression, so the proofs
prove the code that runs, not a copy of it.

* ``where`` / ``maximum`` / ``minimum`` / ``and_`` / ``or_`` / ``not_`` map to ``If``, ``And``, ``Or``,
  ``Not`` of the solver's Python API.
* ``sqrt(x)`` returns a fresh real ``r`` and records the side constraints ``r >= 0`` and
  ``x >= 0 -> r * r == x`` in :attr:`SmtOps.side_constraints`; :func:`cavshield.proofs.prove.check` adds them to
  the premises. For ``x < 0`` ``r`` is any non-negative number, which over-approximates numpy's
  ``sqrt(max(x, 0)) = 0``: a claim proved for every such ``r`` holds for numpy's value too.
* ``guarded_div(n, d, safe)`` is ``If(safe, n / d, u)`` with a fresh, unconstrained real ``u``: the
  callers promise not to use the value when ``safe`` is false, so the proof must hold whatever it is
  (numpy returns ``n``, the exact back-end 0: both are instances).

``cvc5.pythonic`` mirrors z3's Python API (``Real``, ``If``, ``And``, ``Solver``), so one class serves
both solvers: ``SmtOps("z3")`` or ``SmtOps("cvc5")``.
"""

from __future__ import annotations

import itertools
from fractions import Fraction
from typing import Any

#: Solver names this module knows.
SOLVERS = ("z3", "cvc5")


def solver_module(name: str) -> Any:
    """The Python API module of solver ``name`` (``"z3"`` → :mod:`z3`, ``"cvc5"`` → ``cvc5.pythonic``)."""
    if name == "z3":
        import z3

        return z3
    if name == "cvc5":
        import cvc5.pythonic

        return cvc5.pythonic
    raise ValueError(f"solver must be one of {SOLVERS}, got {name!r}")


class SmtOps:
    """:class:`cavshield.shield.ops.Ops` over the expressions of one SMT solver's Python API.

    Args:
        solver: ``"z3"`` or ``"cvc5"``.

    Attributes:
        smt: the solver's API module (``z3`` or ``cvc5.pythonic``).
        side_constraints: constraints introduced by :meth:`sqrt` (definitions of fresh reals); they must
            be added to the premises of every query built with this object.

    >>> ops = SmtOps("z3")
    >>> x = ops.real("x")
    >>> r = ops.sqrt(x)
    >>> len(ops.side_constraints)
    2
    """

    def __init__(self, solver: str = "z3") -> None:
        self.solver = solver
        self.smt = solver_module(solver)
        self.side_constraints: list[Any] = []
        self._fresh = itertools.count()
        self._memo: dict[Any, Any] = {}
        self._alive: list[Any] = []

    # --- construction helpers ------------------------------------------------------------------
    def real(self, name: str) -> Any:
        """A real-valued variable named ``name``."""
        return self.smt.Real(name)

    def const(self, value: Any) -> Any:
        """An exact real constant: ints, :class:`Fraction` and floats (converted exactly, no rounding)."""
        if isinstance(value, bool):
            raise TypeError("a boolean is not a real constant")
        frac = Fraction(value)
        return (
            self.smt.RealVal(f"{frac.numerator}/{frac.denominator}")
            if frac.denominator != 1
            else self.smt.RealVal(frac.numerator)
        )

    def fresh(self, prefix: str) -> Any:
        """A fresh real variable ``prefix!k`` (unique per object)."""
        return self.smt.Real(f"{prefix}!{next(self._fresh)}")

    def implies(self, a: Any, b: Any) -> Any:
        """Implication ``a -> b``."""
        return self.smt.Implies(a, b)

    def all_(self, *terms: Any) -> Any:
        """Conjunction of any number of terms (``True`` when empty)."""
        terms = [t for t in terms]
        if not terms:
            return self.smt.BoolVal(True)
        return terms[0] if len(terms) == 1 else self.smt.And(*terms)

    # --- cavshield.shield.ops.Ops ------------------------------------------------------------------------
    def maximum(self, a: Any, b: Any) -> Any:
        return self.smt.If(a >= b, a, b)

    def minimum(self, a: Any, b: Any) -> Any:
        return self.smt.If(a <= b, a, b)

    def where(self, condition: Any, if_true: Any, if_false: Any) -> Any:
        return self.smt.If(condition, if_true, if_false)

    def and_(self, a: Any, b: Any) -> Any:
        return self.smt.And(a, b)

    def or_(self, a: Any, b: Any) -> Any:
        return self.smt.Or(a, b)

    def not_(self, a: Any) -> Any:
        return self.smt.Not(a)

    def _key(self, *terms: Any) -> Any:
        """Identity of terms up to the solver's normal form (z3: ``simplify``, so ``0*g + ρ`` ≡ ``ρ``)."""
        if self.solver == "z3":
            normal = [self.smt.simplify(t) for t in terms]
            self._alive.extend(normal)  # ids are unique only while the terms live
            return tuple(t.get_id() for t in normal)
        return tuple(t.sexpr() for t in terms)

    def sqrt(self, x: Any) -> Any:
        """Fresh ``r`` with ``r >= 0`` and ``x >= 0 -> r^2 = x`` (recorded in :attr:`side_constraints`).

        Memoised per argument (the same term gets the same ``r``: a square root is a function), so that
        repeated evaluations of a formula yield syntactically equal terms.
        """
        key = ("sqrt",) + self._key(x)
        if key not in self._memo:
            r = self.fresh("sqrt")
            self.side_constraints.append(r >= 0)
            self.side_constraints.append(self.smt.Implies(x >= 0, r * r == x))
            self._memo[key] = r
        return self._memo[key]

    def guarded_div(self, numerator: Any, denominator: Any, safe_denominator: Any) -> Any:
        """``If(safe, n / d, u)`` with ``u`` fresh and unconstrained (value unused when not safe).

        ``u`` is memoised per ``(n, d)``: any function of the arguments is an instance (numpy: ``n``).
        """
        key = ("div",) + self._key(numerator, denominator)
        if key not in self._memo:
            self._memo[key] = self.fresh("div_unused")
        return self.smt.If(safe_denominator, numerator / denominator, self._memo[key])
