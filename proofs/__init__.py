"""cavshield.proofs: machine-checked (z3, cvc5) proofs of the shield's lemmas; run `python -m proofs`."""
