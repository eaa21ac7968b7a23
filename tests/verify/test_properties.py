"""The hypothesis campaign of the closed-loop headway property."""

from __future__ import annotations

import numpy as np

from cavshield.shield.params import ShieldParams
from cavshield.verify.closed_loop import Scenarios, run_closed_loop
from cavshield.verify.config import UncertaintyBounds, VerifyConfig
from cavshield.verify.properties import SHARD_EXAMPLES, run_properties, shard_sizes
from cavshield.verify.replay import replay_properties
from cavshield.verify.strategies import expand
from tests.verify.planted import planted_bugs

#: Short episodes keep the tests (and hypothesis's shrinking) fast; the campaign default is 200 steps.
STEPS = 40


def _spec(**changes):
    spec = {
        "gap": 60.0,
        "speed_ego": 20.0,
        "speed_leader": 20.0,
        "leader": "hard_brake",
        "start": 5,
        "fraction": 1.0,
        "brake_steps": 5,
        "release_steps": 5,
        "ego": "max",
        "errors": "corner",
        "gap_sign": 1.0,
        "speed_sign": 1.0,
        "seed": 0,
    }
    spec.update(changes)
    return spec


def test_expand_respects_the_bounds():
    """Every expanded leader acceleration lies in [-b_other, a_other_max], desired in [-b_normal, a_max]."""
    params = ShieldParams()
    for kind in ("random", "hard_brake", "brake_release", "accelerate_then_brake", "bang_bang"):
        row = expand(_spec(leader=kind, ego="random", errors="random"), params, 100)
        assert np.all(np.array(row["leader_accel"]) >= -params.brake_other)
        assert np.all(np.array(row["leader_accel"]) <= params.accel_other_max)
        assert np.all(np.abs(row["gap_error"]) <= 1.0)


def test_hard_brake_to_a_stop_keeps_headway():
    """A leader braking at b_other to a standstill in front of an aggressive ego: headway stays > D_s.

    Both start at 20 m/s, 60 m apart (inside the invariant: 60 > 18.5 + 0).
    """
    params = ShieldParams()
    rows = [expand(_spec(), params, 100)]
    result = run_closed_loop(Scenarios.from_dicts(rows), params, UncertaintyBounds(0.5, 0.5, 0.0))
    assert result.margin[0] > 0
    assert result.min_headway[0] > params.min_headway
    assert result.emergency_steps[0] > 0  # the shield had to act


def test_shards_do_not_depend_on_workers():
    """The examples are cut into fixed shards: 60 examples = 25 + 25 + 10 whatever --workers is."""
    assert SHARD_EXAMPLES == 25
    assert shard_sizes(60) == [25, 25, 10]
    assert sum(shard_sizes(1000)) == 1000


def test_sound_default_finds_no_violation():
    """The default shield keeps the property on a short campaign (with perception bounds and a V2V age)."""
    config = VerifyConfig(bounds=UncertaintyBounds(0.5, 0.3, 0.2))
    result = run_properties(config, 10, progress=False, n_steps=STEPS)
    assert result.violations == 0, result.counterexample
    assert result.cases >= 10 and result.margin > 0


@planted_bugs
def test_planted_bug_is_found_shrunk_and_replays(params):
    """A planted bug makes the campaign fail; the worst scenario of the shrunk example replays on its own."""
    config = VerifyConfig(shield=params)
    result = run_properties(config, 25, progress=False, n_steps=STEPS)
    assert result.violations >= 1 and result.margin <= 0
    case = result.counterexample["case"]
    assert case["margin"] <= 0
    assert replay_properties(config, case) is True


def test_stale_information_is_handled_and_ignoring_its_age_is_not():
    """With 0.3 s old leader information the shield (told the age) keeps the property; a shield told age 0
    for the same stale measurements does not (hard braking leader, aggressive ego)."""
    import cavshield.verify.closed_loop as closed_loop

    params = ShieldParams()
    bounds = UncertaintyBounds(0.0, 0.0, 0.3)
    rows = [expand(_spec(gap=g, leader="hard_brake", start=3), params, 80) for g in (19.0, 25.0, 40.0, 60.0)]
    ok = run_closed_loop(Scenarios.from_dicts(rows), params, bounds)
    assert np.all(ok.margin > 0)
    original = closed_loop.measured_shield_input

    def ignores_age(gap, speed, v_e, desired, p, b, age=0.0, ego_travel=0.0):
        return original(gap, speed, v_e, desired, p, b, 0.0, 0.0)

    try:
        closed_loop.measured_shield_input = ignores_age
        blind = run_closed_loop(Scenarios.from_dicts(rows), params, bounds)
    finally:
        closed_loop.measured_shield_input = original
    assert np.any(blind.margin <= 0)


def test_own_state_error_is_handled_and_ignoring_it_is_not():
    """The ego's own speed measured 0.5 m/s low and its position 0.5 m behind (the measured gap 0.5 m long) at
    every step: the shield told those bounds keeps every margin > 0 from states at its acceptance boundary (the
    aggressive ego asks for a_max, the leader brakes to a standstill); one that is not told them does not.
    Saved scenarios without own-state errors still load (the errors are then 0)."""
    import cavshield.verify.closed_loop as closed_loop

    params = ShieldParams()
    bounds = UncertaintyBounds(own_speed_error=0.5, own_position_error=0.5)
    from cavshield.verify.kinematics import invariant_margin

    specs = []
    for v in (15.0, 25.0, 35.0):
        boundary = 60.0 - float(invariant_margin(60.0, v, 0.75 * v, params))  # the true invariant's boundary gap
        for offset in (0.05, 1.0, 5.0, 20.0):
            specs.append(_spec(gap=boundary + offset, speed_ego=v, speed_leader=0.75 * v, own_speed_sign=-1.0,
                               own_position_sign=-1.0, start=0))  # fmt: skip
    rows = [expand(s, params, 80) for s in specs]
    assert all(r["own_speed_error"][0] == -1.0 for r in rows)
    ok = run_closed_loop(Scenarios.from_dicts(rows), params, bounds)
    assert np.all(ok.margin > 0)
    original = closed_loop.measured_shield_input

    def ignores_own_error(gap, speed, v_e, desired, p, b, age=0.0, ego_travel=0.0):
        return original(gap, speed, v_e, desired, p, UncertaintyBounds(), age, ego_travel)

    try:
        closed_loop.measured_shield_input = ignores_own_error
        blind = run_closed_loop(Scenarios.from_dicts(rows), params, bounds)
    finally:
        closed_loop.measured_shield_input = original
    assert np.any(blind.margin <= 0)
    old = [{k: v for k, v in r.items() if not k.startswith("own_")} for r in rows]
    assert Scenarios.from_dicts(old).own_speed_error is None
