"""The building blocks of every lemma: obligations ``(premises, claim)``, fact instances, proof steps.

An :data:`Obligation` is ``(premises, claim)``: the claim follows from the premises for all reals. A
:class:`Fact` is a premise that instantiates a proved formula ``∀x. H(x) ⇒ C(x)`` at terms ``t``
(:func:`_inst`: ``H(t) ⇒ C(t)``). A :class:`Lemma` is proved by its :class:`Step`s.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

from cavshield.proofs.model import (
    ParamEnv,
)

Obligation = tuple[list[Any], Any]


def _vars(ops: Any, *names: str) -> list[Any]:
    return [ops.real(n) for n in names]


@dataclasses.dataclass(frozen=True)
class Fact:
    """A premise that is an instance of a proved (valid) formula.

    Valid formulas do not change satisfiability, so :func:`cavshield.proofs.prove.check` leaves them out of the
    non-vacuity check (which would otherwise have to solve them) and uses them only to refute ``¬claim``.
    """

    term: Any


def _inst(ops: Any, obligation: Obligation) -> Fact:
    """A proved fact ``H ⇒ C`` instantiated at the terms it was built with, as one premise."""
    hyps, concl = obligation
    return Fact(ops.implies(ops.all_(*hyps), concl))


def _brakes(brake_rear: Any, brake_front: Any, headway: Any) -> Any:
    """A ShieldParams stand-in for :func:`cavshield.shield.safe_distance.is_safe_distance` (the 3 fields it reads)."""
    return SimpleNamespace(brake_ego=brake_rear, brake_other=brake_front, min_headway=headway)


@dataclasses.dataclass(frozen=True)
class Step:
    """One solver query of a lemma's proof: ``build(ops, p) -> (premises, claim)``; ``linear``: decide it
    on the linear abstraction (combination of fact instances)."""

    name: str
    build: Callable[[Any, ParamEnv], Obligation]
    linear: bool = False


@dataclasses.dataclass(frozen=True)
class Lemma:
    """A lemma: its statement (``statement`` builds it as one query), the steps that prove it, and whether
    it is a negative control (``expect = "counterexample"``)."""

    id: str
    title: str
    statement: Callable[[Any, ParamEnv], Obligation]
    steps: tuple[Step, ...]
    expect: str = "proved"
    generic: bool = False
    """Facts on free physical constants: proved once, independent of the configured parameters."""
    uses: tuple[str, ...] = ()
    """Lemmas whose instances the steps use as premises: this lemma is proved only if they are."""
