"""cavshield.proofs: machine-checked (z3, cvc5) proofs of the shield's lemmas; run ``python -m cavshield.proofs``.

Public API: :func:`run_proofs` (all lemmas, symbolic or concrete parameters) → :class:`LemmaResult`;
:func:`prove` / :func:`check` (one query); :data:`LEMMAS` (the registry); :class:`SmtOps` (the symbolic
back-end of :mod:`cavshield.shield.ops`). See ``proofs/README.md``.
"""

from cavshield.proofs.lemmas import LEMMAS, Lemma, Step, lemma_by_id
from cavshield.proofs.prove import ProofFailed, Verdict, check, prove
from cavshield.proofs.runner import LemmaResult, format_table, run_proofs
from cavshield.proofs.z3_ops import SmtOps

__all__ = [
    "LEMMAS",
    "Lemma",
    "LemmaResult",
    "ProofFailed",
    "SmtOps",
    "Step",
    "Verdict",
    "check",
    "format_table",
    "lemma_by_id",
    "prove",
    "run_proofs",
]
