"""The campaigns' shared pieces (cavshield.verify.campaign): work units and their sums, V2V counters, count lines."""

from __future__ import annotations

from cavshield.env.sensing.v2v import V2VConfig
from cavshield.shield.params import ShieldParams
from cavshield.verify.campaign import OUTSIDER_KINDS, V2VWorld, count_lines, failing_counts, run_counted_units


def fake_unit(tag: str, episodes: int, seed: int) -> dict[str, int]:
    """A unit whose counts are a known function of its arguments."""
    return {"episodes": episodes, "seed_sum": seed, f"tag_{tag}": 1}


def test_units_partition_the_episodes_and_their_counts_are_summed():
    totals, units, outs = run_counted_units(fake_unit, ("a",), 21, 8, lambda u: 100 + u, 1, "test", False)
    assert units == [("a", 8, 100), ("a", 8, 101), ("a", 5, 102)]
    assert outs == [fake_unit(*u) for u in units]
    assert totals == {"episodes": 21, "seed_sum": 303, "tag_a": 3}


def test_v2v_counts_split_outsider_and_insider_acceptances():
    """Accepted packets of the outsider kinds are what authentication must stop; every other accepted kind is an
    insider's authentic content; every attack / rejection / acceptance counter is listed, verified last."""
    for count_due in (False, True):
        world = V2VWorld(V2VConfig(), ShieldParams(), 1, 2, 0.1, 0.2, 0, count_due=count_due)
        accepted = {f"accepted_{k}": i + 1 for i, k in enumerate(OUTSIDER_KINDS)}  # 1 + 2 + 3 + 4
        world.guard.counts = {
            "verified": 7,
            "attack_forged": 5,
            "rejected_signature": 4,
            **accepted,
            "accepted_speed_jump": 20,
            "accepted_position_shift": 30,
            "packets_due": 9,
            "packets_lost": 3,
        }
        out = world.counts()
        assert out["attacker_packets_accepted"] == 10 and out["insider_content_accepted"] == 50
        assert out["v2v_attack_forged"] == 5 and out["v2v_rejected_signature"] == 4
        assert out["v2v_accepted_speed_jump"] == 20 and all(out[f"v2v_{k}"] == v for k, v in accepted.items())
        assert list(out)[-1] == "v2v_messages_verified" and out["v2v_messages_verified"] == 7
        assert ("v2v_packets_due" in out) == count_due and ("v2v_packets_lost" in out) == count_due


def test_count_lines_order_marks_and_format():
    counts = {"zeta": 1, "unsafe": 0, "extra_b": 1234, "extra_a": 5}
    lines = count_lines(counts, ("unsafe", "zeta", "absent"), ("unsafe",), ">6,")
    assert lines == [
        "  unsafe        0 (must be 0)",
        "  zeta          1",
        "  extra_a       5",
        "  extra_b   1,234",
    ]
    assert failing_counts({"unsafe": 2, "zeta": 0}, ("unsafe", "zeta")) == {"unsafe": 2}
