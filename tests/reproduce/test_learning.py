"""The learning criteria's statistics (cavshield.reproduce.learning) against loops written out by hand."""

import math
import random

import pytest

from cavshield.reproduce.learning import compare_to_rules, learning_rows, paired_gain, reward_rise


def test_paired_gain_matches_a_hand_written_computation():
    """gain = mean of all differences; the two SEs: over episodes of the seed means, over seeds of the episode
    means (sample std / sqrt(n))."""
    rng = random.Random(3)
    learned = [[rng.gauss(21, 1) for _ in range(7)] for _ in range(3)]
    rule = [rng.gauss(20.5, 1) for _ in range(7)]
    g = paired_gain(learned, rule)
    d = [[learned[s][e] - rule[e] for e in range(7)] for s in range(3)]

    def se(xs):
        m = sum(xs) / len(xs)
        return math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1) / len(xs))

    assert g.gain == pytest.approx(sum(map(sum, d)) / 21, abs=1e-12)
    assert g.se_scenarios == pytest.approx(se([sum(d[s][e] for s in range(3)) / 3 for e in range(7)]), abs=1e-12)
    assert g.se_seeds == pytest.approx(se([sum(row) / 7 for row in d]), abs=1e-12)
    assert g.se == max(g.se_scenarios, g.se_seeds) and (g.seeds, g.scenarios) == (3, 7)
    with pytest.raises(ValueError, match="does not pair"):
        paired_gain(learned, rule[:-1])


def test_significance_needs_three_standard_errors_and_a_positive_gain():
    """A gain of 2.9 SE is not significant, 3.1 SE is; a negative gain never is; one seed and one episode give
    no SE and no claim."""
    base = [0.0, 1.0, 2.0, 3.0]
    se = paired_gain([base], [0.0] * 4).se_scenarios
    for factor, expected in ((2.9, False), (3.1, True)):
        shift = factor * se - 1.5
        assert paired_gain([[x + shift for x in base]], [0.0] * 4).significant is expected
    assert not paired_gain([[-10.0, -10.1, -9.9, -10.0]], [0.0] * 4).significant
    assert not paired_gain([[5.0]], [0.0]).significant


def test_rules_are_beaten_only_at_no_lower_comfort():
    """The best rule is the fastest one; a faster learned policy with lower comfort does not meet the criterion."""

    def result(v, c):
        return {"per_episode_velocity_mps": v, "per_episode_comfort": c}

    rules = {"idm-gap": result([20.0, 21.0, 19.0], [3.0] * 3), "speed-gain": result([20.5, 21.5, 19.5], [3.0] * 3)}
    fast = [result([21.5, 22.6, 20.4], [3.0] * 3), result([21.6, 22.5, 20.5], [3.0] * 3)]
    comparison = compare_to_rules(fast, rules)
    assert comparison["best_rule"] == "speed-gain" and comparison["met"]
    assert comparison["velocity"].gain == pytest.approx((1.0 + 1.1 + 0.9 + 1.1 + 1.0 + 1.0) / 6)
    uncomfortable = [dict(r, per_episode_comfort=[2.9] * 3) for r in fast]
    assert not compare_to_rules(uncomfortable, rules)["met"]
    assert compare_to_rules([], rules) is None


def test_reward_rise_and_the_rows():
    """The reward rise is per seed (last k − first k); a curve shorter than 2k gives no number; the rows name every
    criterion with MET / NOT MET."""
    assert reward_rise([[0.0] * 5 + [2.0] * 5, [0.0] * 5 + [4.0] * 5]) == (3.0, 1.0, 2)
    rise, se, n = reward_rise([[1.0] * 9])
    assert math.isnan(rise) and math.isnan(se) and n == 1
    curves = {"freeway": [[0.0] * 5 + [10.0 + s] * 5 for s in range(3)]}
    rows = learning_rows({}, None, curves)
    assert len(rows) == 1 and rows[0]["met"] and rows[0]["gain"] == pytest.approx(11.0)
    flat = learning_rows({}, None, {"freeway": [[float(s)] * 10 for s in range(3)]})
    assert not flat[0]["met"]
