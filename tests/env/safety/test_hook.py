"""The Unshielded pass-through hook: proposals unchanged, acceleration clipped to physical limits only."""

from __future__ import annotations

import numpy as np
import pytest

from cavshield.env.neighbours import find_neighbours
from cavshield.env.safety.hook import ShieldOutput, Unshielded
from cavshield.shield.actions import Behaviour
from tests.env._states import make_state


def test_unshielded_passes_through_and_clips():
    """Behaviour is the proposal, accel = clip(desired, -6, 3), never marked changed."""
    state = make_state([[0.0, 10.0, 20.0]], [[0, 1, 2]])
    nb = find_neighbours(state, 3)
    proposed = np.array([[Behaviour.KL, Behaviour.CL, Behaviour.ES]], dtype=np.int64)
    desired = np.array([[-9.0, 1.5, 7.0]])
    out = Unshielded()(state, nb, proposed, desired)
    assert isinstance(out, ShieldOutput)
    assert out.behaviour.tolist() == proposed.tolist()
    assert out.accel.tolist() == [[-6.0, 1.5, 3.0]]  # clipped to [-brake_max, accel_max] = [-6, 3]
    assert not out.changed.any()
    assert out.emergency.tolist() == [[False, False, True]]


def test_unshielded_rejects_bad_limits_and_shapes():
    """Negative limits and mis-shaped inputs raise ValueError naming the problem."""
    with pytest.raises(ValueError, match="brake_max"):
        Unshielded(brake_max=-1.0)
    state = make_state([[0.0, 10.0]], [[0, 1]])
    with pytest.raises(ValueError, match="shape"):
        Unshielded()(state, find_neighbours(state, 2), np.zeros((1, 3), np.int64), np.zeros((1, 2)))
