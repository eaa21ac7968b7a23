"""The multi-lane cut-in campaign (cavshield.verify.cut_in): passes with authentication, fails trusting unsigned V2V."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import pytest

from cavshield.verify.config import VerifyConfig
from cavshield.verify.cut_in import COUNTS, PASS_COUNTS, CutInSpec, format_counts, run_cut_in

SPEC = CutInSpec(steps=120)


@pytest.fixture(scope="module")
def signed():
    return run_cut_in(VerifyConfig(), 4, progress=False, spec=SPEC, seed=3)


def test_campaign_passes_with_authentication(signed):
    """Scripted cut-ins and attackers happen, the shield is exercised, and no fault is the CAVs' or accepted."""
    counts = signed.details["counts"]
    assert signed.ok and signed.cases == 4
    assert all(counts[k] == 0 for k in PASS_COUNTS)
    assert counts["scripted_cut_ins"] > 0 and counts["scripted_brake_steps"] > 0
    assert counts["outside_invariant_hdv_cut_in"] > 0  # cut-ins inside the safe distance: attribution mattered
    assert counts["emergency_steps"] > 0
    attacks = sum(v for k, v in counts.items() if k.startswith("v2v_attack_"))
    rejected = sum(v for k, v in counts.items() if k.startswith("v2v_rejected_"))
    assert attacks > 0 and rejected == attacks
    assert signed.details["vehicle_steps"] == 4 * SPEC.steps * SPEC.n_vehicles
    text = format_counts(signed)
    assert all(k in text for k in COUNTS)


def test_trusting_unsigned_messages_fails(signed):
    """Negative control: with authentication off the attacker's packets are accepted and the campaign fails."""
    trusted = run_cut_in(VerifyConfig(), 4, progress=False, spec=dataclasses.replace(SPEC, authenticate=False), seed=3)
    assert not trusted.ok
    assert trusted.details["failing"].get("attacker_packets_accepted", 0) > 0
    # The same traffic: the scripted drivers act the same way under both configurations.
    assert trusted.details["counts"]["scripted_cut_ins"] > 0


def test_bad_size():
    """A campaign of no episodes is refused."""
    with pytest.raises(ValueError, match="n_episodes"):
        run_cut_in(VerifyConfig(), 0, progress=False)


def test_cli_negative_control_exits_1(tmp_path):
    """`cavshield verify --cut-in 1 --trust-unsigned` prints the fault table and exits 1."""
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    result = subprocess.run(
        [sys.executable, "-m", "cavshield.cli", "verify", "--cut-in", "1", "--trust-unsigned", "--no-progress"],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
        cwd=tmp_path,
    )
    assert result.returncode == 1, result.stdout + result.stderr
    assert "attacker_packets_accepted" in result.stdout and "verify: FAIL" in result.stdout


def test_unshielded_cavs_fail_the_campaign():
    """Negative control of the attribution: without the shield the CAVs cause collisions or violations."""
    bare = run_cut_in(VerifyConfig(), 4, progress=False, spec=dataclasses.replace(SPEC, shielded=False), seed=3)
    assert not bare.ok
    failing = bare.details["failing"]
    assert failing.get("cav_responsible_collisions", 0) + failing.get("cav_attributable_outside_invariant", 0) > 0
