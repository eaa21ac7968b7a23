"""All lemmas, both solvers (the CI run of ``python -m cavshield.proofs``), the CLI, and concrete parameters."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from cavshield.proofs.lemmas import LEMMAS
from cavshield.proofs.runner import format_table, run_proofs
from cavshield.shield.params import ShieldParams


@pytest.fixture(scope="module")
def symbolic_results():
    return run_proofs()


def test_every_lemma_proved_and_every_negative_control_refuted(symbolic_results):
    """With symbolic parameters every lemma is proved and each negative control yields a counterexample."""
    failed = [(r.id, r.status) for r in symbolic_results if not r.passed]
    assert not failed, format_table(symbolic_results)
    assert {r.id for r in symbolic_results} == {lemma.id for lemma in LEMMAS}


def test_z3_proves_every_step_and_no_solver_refutes_a_lemma(symbolic_results):
    """z3 (the primary prover) decides every step by itself; neither solver refutes any positive lemma."""
    for r in symbolic_results:
        status, _ = r.per_solver["z3"]
        assert status == ("counterexample" if r.expect == "counterexample" else "proved"), r.id
        if r.expect == "proved":
            assert all(s.verdict.status != "counterexample" for s in r.steps), r.id


def test_cvc5_reproves_the_combination_steps():
    """cvc5 (second solver, generous limit) re-proves L3, L4 and L9 from their fact instances."""
    from cavshield.proofs.lemmas import lemma_by_id
    from cavshield.proofs.model import ParamEnv
    from cavshield.proofs.prove import cvc5_batch, smtlib_job, split_facts
    from cavshield.proofs.z3_ops import SmtOps

    jobs, names = [], []
    for lemma_id in ("L3", "L4", "L9"):
        for step in lemma_by_id(lemma_id).steps:
            ops = SmtOps("z3")
            premises, claim = step.build(ops, ParamEnv(ops))
            plain, facts = split_facts(premises)
            jobs.append(smtlib_job(plain, claim, ops, linear=step.linear, facts=facts))
            names.append(f"{lemma_id}/{step.name}")
    verdicts = cvc5_batch(jobs, timeout_s=60.0, workers=2)
    assert [v.status for v in verdicts] == ["proved"] * len(jobs), list(zip(names, verdicts))


def test_negative_controls_have_models(symbolic_results):
    """NC1: the counterexample has b_ego > b_other; NC2: b_true > b_other; NC3: it holds a for t > 0;
    NC4: 0 < declared < b_ego; NC5: the leader brakes harder than the bound the shield used."""
    from fractions import Fraction

    def num(model, key):
        text = model[key]
        return Fraction(text) if "(" not in text else None

    by_id = {r.id: r for r in symbolic_results}
    m1 = by_id["NC1"].counterexample()
    assert num(m1, "b_ego") > num(m1, "b_other")
    m2 = by_id["NC2"].counterexample()
    assert num(m2, "b_true") > num(m2, "b_other")
    m3 = by_id["NC3"].counterexample()
    assert num(m3, "t") > 0
    m4 = by_id["NC4"].counterexample()
    assert 0 < num(m4, "b_declared") < num(m4, "b_ego")
    m5 = by_id["NC5"].counterexample()
    assert num(m5, "b_true") > min(num(m5, "b_declared"), num(m5, "b_other")) or num(m5, "b_true") > num(m5, "b_other")


def test_unsound_configuration_fails_concretely():
    """Concrete b_normal = 7 > b_ego = 6 (allow_unsound): the lane-change lemma L8 fails with a counterexample."""
    params = ShieldParams(brake_normal=7.0, allow_unsound=True)
    results = {r.id: r for r in run_proofs(params=params, solvers=("z3",), lemmas=["L8"])}
    assert not results["L8"].passed and results["L8"].status == "counterexample"


def test_default_parameters_concretely():
    """With the default ShieldParams substituted (exact rationals of the floats), L3 and L4 are proved."""
    results = {r.id: r for r in run_proofs(params=ShieldParams(), solvers=("z3",), lemmas=["L3", "L4"])}
    assert results["L3"].passed and results["L4"].passed, format_table(list(results.values()))


def test_run_proofs_validates_arguments():
    """Bad solver names, both params and symbolic=True, and unknown lemma ids raise ValueError."""
    with pytest.raises(ValueError, match="solvers"):
        run_proofs(solvers=("yices",))
    with pytest.raises(ValueError, match="either"):
        run_proofs(params=ShieldParams(), symbolic=True)
    with pytest.raises(ValueError, match="unknown lemma"):
        run_proofs(lemmas=["L42"])


def test_cli_writes_json_and_exit_status(tmp_path):
    """python -m cavshield.proofs on one lemma prints the table, writes the JSON report and exits 0."""
    out = tmp_path / "report.json"
    proc = subprocess.run(
        [sys.executable, "-m", "cavshield.proofs", "--solvers", "z3", "--lemmas", "L2,NC3", "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "L2" in proc.stdout and "counterexample found" in proc.stdout
    report = json.loads(out.read_text())
    assert report["passed"] is True
    assert {lemma["id"] for lemma in report["lemmas"]} == {"L2", "NC3"}


def test_cli_exit_status_nonzero_on_bad_input():
    """An unknown lemma id is a usage error (exit 2)."""
    proc = subprocess.run(
        [sys.executable, "-m", "cavshield.proofs", "--lemmas", "L42"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
