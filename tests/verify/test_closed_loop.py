"""verify's closed loops: the multi-lane scene's validation and the shared leader profiles."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.shield.params import ShieldParams
from cavshield.verify.closed_loop import MultiLaneScene, multilane_shield_input
from cavshield.verify.strategies import LEADER_KINDS, leader_accel_profiles, leader_profile

P = ShieldParams()


def _scene(**changes):
    fields = dict(
        speed_ego=20.0,
        lane_ego=0,
        n_lanes=2,
        position=np.array([40.0]),
        speed=np.array([20.0]),
        lane=np.array([0]),
        accel=np.zeros((1, 5)),
        proposed=np.zeros(5, dtype=int),
        desired_accel=np.zeros(5),
    )
    fields.update(changes)
    return MultiLaneScene(**fields)


@pytest.mark.parametrize(
    "changes,field",
    [
        (dict(n_lanes=0), "n_lanes"),
        (dict(lane_ego=2), "lane_ego"),
        (dict(speed_ego=-1.0), "speed_ego"),
        (dict(accel=np.zeros(5)), "accel"),
        (dict(position=np.zeros(2)), "position"),
        (dict(desired_accel=np.zeros(4)), "desired_accel"),
        (dict(lane=np.array([2])), "lane"),
        (dict(speed=np.array([np.nan])), "speed"),
        (dict(proposed=np.full(5, 3)), "proposed"),
    ],
)
def test_scene_validation(changes, field):
    """A bad scene raises ValueError naming the field."""
    with pytest.raises(ValueError, match=field):
        _scene(**changes)


def test_shield_input_roles():
    """Nearest neighbour per role: leader ahead in the own lane, follower behind in the right lane; gaps are
    centre distances minus the 5 m length (40 - 5 = 35 m, 12 - 5 = 7 m); other roles absent (+inf)."""
    inputs = multilane_shield_input(
        0.0, 20.0, 1, 1, 3, np.array([40.0, 90.0, -12.0]), np.array([18.0, 30.0, 25.0]), np.array([1, 1, 2]), 0, 1.0
    )
    np.testing.assert_array_equal(inputs.gap.lo, [35.0, np.inf, np.inf, np.inf, 7.0])
    np.testing.assert_array_equal(inputs.neighbour_speed.lo, [18.0, 0.0, 0.0, 0.0, 25.0])


@settings(max_examples=100, deadline=None)
@given(st.data())
def test_leader_profiles_respect_the_bounds(data):
    """Every drawn leader profile lies in [-b_other, a_other_max] and has the requested length."""
    n = data.draw(st.integers(1, 300))
    profile = data.draw(leader_accel_profiles(P, n))
    assert profile.shape == (n,)
    assert np.all(profile >= -P.brake_other) and np.all(profile <= P.accel_other_max)


def test_leader_profile_kinds():
    """hard_brake cruises at `cruise` until `start`, then brakes at fraction x b_other; a spec without the newer
    fields (cruise, switch_rate) expands as before (cruise 0); every kind stays in bounds."""
    spec = {"leader": "hard_brake", "start": 3, "fraction": 1.0, "brake_steps": 1, "release_steps": 1}
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(leader_profile(spec, P, 5, rng), [0.0, 0.0, 0.0, -6.0, -6.0])
    np.testing.assert_array_equal(leader_profile({**spec, "cruise": 2.0}, P, 5, rng), [2.0, 2.0, 2.0, -6.0, -6.0])
    for kind in LEADER_KINDS:
        for rate in (0.2, 0.01):
            profile = leader_profile({**spec, "leader": kind, "switch_rate": rate}, P, 200, rng)
            assert np.all(profile >= -P.brake_other) and np.all(profile <= P.accel_other_max)
