"""`cavshield verify --combined-campaign` (cavshield.verify.combined) at small sizes, with its negative controls."""

from __future__ import annotations

import json

import pytest

from cavshield.cli import main
from cavshield.verify import combined
from cavshield.verify.config import load_config
from cavshield.verify.sensitivity import run_unit

QUIET = ["--no-progress", "--workers", "1"]


def test_short_combined_campaign_passes_and_lists_every_fault_type(tmp_path, capsys):
    """One episode (3,600 vehicle-steps): PASS, every count printed, and the world really has every ingredient
    (packets lost, attacker packets of each outsider kind rejected, scripted cut-ins, HDVs braking at b_other)."""
    report = tmp_path / "r.json"
    assert main(["verify", "--combined-campaign", "3600", *QUIET, "--json", str(report)]) == 0
    out = capsys.readouterr().out
    assert "combined campaign: 3,600 vehicle-steps" in out and "verify: PASS" in out
    assert out.count("(must be 0)") == len(combined.PASS_COUNTS)
    (part,) = json.loads(report.read_text())["parts"]
    counts = part["details"]["counts"]
    for key in combined.COUNTS:
        assert key in out and key in counts
    assert all(counts[k] == 0 for k in combined.PASS_COUNTS)
    assert 0.3 * counts["v2v_packets_due"] < counts["v2v_packets_lost"] < 0.7 * counts["v2v_packets_due"]
    for kind in ("forged", "replayed", "refreshed", "spoofed", "speed_jump", "position_shift"):
        assert counts[f"v2v_attack_{kind}"] > 0, kind
    for reason in ("certificate", "identity", "signature", "replay", "implausible"):
        assert counts[f"v2v_rejected_{reason}"] > 0, reason
    assert counts["scripted_cut_ins"] > 0 and counts["hdv_steps_braking_at_b_other"] > 0
    assert counts["hdv_hard_brake_steps"] > 0 and counts["cav_steps"] == 1800
    world = part["details"]["world"]
    assert world["actuation_delay"] == 0.3 and world["v2v_latency"] == 1.0 and world["v2v_loss"] == 0.5
    assert world["perception_position_error"] == 0.5 and world["own_speed_error"] == 0.5


def test_planted_shield_ignoring_the_delay_fails_the_combined_campaign():
    """Planted bug: the shield told δ = 0 and no own-state error in the same world; the check must fail."""
    spec = combined.CombinedSpec(compensated=False)
    result = combined.run_combined_campaign(load_config(None), 3600, progress=False, spec=spec)
    counts = result.details["counts"]
    assert not result.ok and result.violations > 0
    assert counts["unsafe_actions"] > 0 and "unsafe_actions" in result.details["failing"]
    # The failing units are saved with their seeds, and replaying one reproduces its counts.
    units = result.details["failing_units"]
    assert sum(u["counts"].get("unsafe_actions", 0) for u in units) == counts["unsafe_actions"]
    first = units[0]
    replay = run_unit(load_config(None), spec, spec.cell, False, first["episodes"], first["seed"])
    assert {k: replay[k] for k in first["counts"]} == first["counts"]
    assert f"FAILING unit {first['unit']}" in combined.format_counts(result)


def test_trusting_unsigned_messages_fails_the_combined_campaign(capsys):
    """Negative control: authentication off, the attacker's packets are accepted and the campaign fails."""
    assert main(["verify", "--combined-campaign", "3600", "--trust-unsigned", *QUIET]) == 1
    out = capsys.readouterr().out
    assert "NEGATIVE CONTROL: unsigned messages trusted" in out and "verify: FAIL" in out
    line = next(line for line in out.splitlines() if line.strip().startswith("attacker_packets_accepted"))
    assert int(line.split()[1].replace(",", "")) > 0


@pytest.mark.parametrize("size", ["0", "-1"])
def test_bad_size_exits_2_naming_the_flag(size, capsys):
    assert main(["verify", "--combined-campaign", size, *QUIET]) == 2
    assert "--combined-campaign must be >= 1" in capsys.readouterr().err


@pytest.mark.parametrize(
    "field, value", [("loss_prob", 1.0), ("attack_rate", 1.5), ("perception_speed_error", -0.1), ("latency", 3.0)]
)
def test_bad_spec_raises_naming_the_field(field, value):
    with pytest.raises(ValueError, match=f"CombinedSpec.{field}"):
        combined.CombinedSpec(**{field: value})
