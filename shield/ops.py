"""Arithmetic back-ends for the shield's formulas.

Every safe-distance formula in :mod:`cavshield.shield.safe_distance` is written once, against the small interface
below, so that the *same code* evaluates

* batched over numpy arrays (:data:`NUMPY`, the shield's hot path),
* exactly over :class:`fractions.Fraction` scalars (:data:`EXACT`, the reference of the float tests), and
* symbolically over z3 or cvc5 expressions (``cavshield.proofs.z3_ops.SmtOps``, defined in ``proofs/`` so that
  this package never imports z3): the proofs prove the code that runs, not a copy of it.

Comparisons (``<``, ``>=``) and arithmetic (``+ - * /``) use Python's operators, which all three
back-ends overload. Everything that Python cannot overload (``max``, ``min``, if-then-else, boolean
connectives, square root, guarded division) goes through an ``Ops`` object.
"""

from __future__ import annotations

from fractions import Fraction
from typing import Any, Protocol

import numpy as np


class Ops(Protocol):
    """What a back-end provides beyond Python's overloadable operators."""

    def maximum(self, a: Any, b: Any) -> Any: ...

    def minimum(self, a: Any, b: Any) -> Any: ...

    def where(self, condition: Any, if_true: Any, if_false: Any) -> Any: ...

    def and_(self, a: Any, b: Any) -> Any: ...

    def or_(self, a: Any, b: Any) -> Any: ...

    def not_(self, a: Any) -> Any: ...

    def sqrt(self, x: Any) -> Any:
        """Square root; callers only rely on its value where ``x >= 0``."""
        ...

    def guarded_div(self, numerator: Any, denominator: Any, safe_denominator: Any) -> Any:
        """``numerator / denominator``, where callers only use the value when ``safe_denominator`` holds.

        numpy evaluates both branches of a ``where``: the guard keeps the unused branch finite.
        """
        ...


class NumpyOps:
    """Element-wise numpy back-end (broadcasting, any batch shape)."""

    def maximum(self, a: Any, b: Any) -> Any:
        return np.maximum(a, b)

    def minimum(self, a: Any, b: Any) -> Any:
        return np.minimum(a, b)

    def where(self, condition: Any, if_true: Any, if_false: Any) -> Any:
        return np.where(condition, if_true, if_false)

    def and_(self, a: Any, b: Any) -> Any:
        return np.logical_and(a, b)

    def or_(self, a: Any, b: Any) -> Any:
        return np.logical_or(a, b)

    def not_(self, a: Any) -> Any:
        return np.logical_not(a)

    def sqrt(self, x: Any) -> Any:
        return np.sqrt(np.maximum(x, 0.0))

    def guarded_div(self, numerator: Any, denominator: Any, safe_denominator: Any) -> Any:
        return numerator / np.where(safe_denominator, denominator, 1.0)


class ExactOps:
    """Exact rational back-end over :class:`fractions.Fraction` scalars (no square root)."""

    def maximum(self, a: Any, b: Any) -> Any:
        return a if a >= b else b

    def minimum(self, a: Any, b: Any) -> Any:
        return a if a <= b else b

    def where(self, condition: Any, if_true: Any, if_false: Any) -> Any:
        return if_true if condition else if_false

    def and_(self, a: Any, b: Any) -> Any:
        return bool(a) and bool(b)

    def or_(self, a: Any, b: Any) -> Any:
        return bool(a) or bool(b)

    def not_(self, a: Any) -> Any:
        return not a

    def sqrt(self, x: Any) -> Any:
        raise TypeError("ExactOps has no exact square root: use it only on the polynomial predicates")

    def guarded_div(self, numerator: Any, denominator: Any, safe_denominator: Any) -> Any:
        if not safe_denominator:
            return Fraction(0)
        return Fraction(numerator) / Fraction(denominator)


#: The default back-end of every formula.
NUMPY = NumpyOps()
#: Exact rational arithmetic, the reference for the float predicate.
EXACT = ExactOps()
