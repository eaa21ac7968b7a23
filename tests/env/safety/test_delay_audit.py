"""The audit with the CAVs' actuation pipelines as part of the true state (``audit_executed_actions(pending=)``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cavshield.env.safety.audit import audit_executed_actions, pending_travel
from cavshield.env.safety.hook import ShieldOutput
from cavshield.shield.params import ShieldParams
from tests.env.safety.test_own_state_error import _scenes

DELAYED = ShieldParams(actuation_delay=0.3)


def _outputs(shape, accel, behaviour=0):
    return ShieldOutput(
        np.full(shape, behaviour, np.int64),
        np.broadcast_to(accel, shape).copy(),
        np.zeros(shape, bool),
        np.zeros(shape, bool),
    )


def test_pending_at_a_max_is_the_worst_case_model():
    """A pipeline full of a_max commands is the shield's worst case: the same flags as without ``pending``
    (speeds high enough that nobody stops within δ), on 2000 random scenes and accelerations."""
    rng = np.random.default_rng(4)
    state, nb = _scenes(rng, 2000)
    state = dataclasses.replace(state, speed=np.maximum(state.speed, 2.0))
    out = _outputs(state.shape, rng.uniform(-6.0, 3.0, state.shape))
    worst = audit_executed_actions(state, nb, out, DELAYED, backend="numpy")
    full = audit_executed_actions(state, nb, out, DELAYED, backend="numpy", pending=np.full(state.shape + (3,), 3.0))
    assert np.array_equal(worst.outside_invariant, full.outside_invariant)
    assert np.array_equal(worst.unsafe, full.unsafe)
    assert worst.outside_invariant.any() and worst.unsafe.any() and not worst.outside_invariant.all()


def test_known_braking_commands_keep_a_state_inside_the_invariant():
    """Commands already braking in the pipeline shorten the ego's travel during δ: states outside the worst-case
    invariant are inside the true one, and an accelerating pipeline puts them outside (the check can fail)."""
    rng = np.random.default_rng(5)
    state, nb = _scenes(rng, 2000)
    out = _outputs(state.shape, -6.0, behaviour=3)
    worst = audit_executed_actions(state, nb, out, DELAYED, backend="numpy")
    braking = audit_executed_actions(
        state, nb, out, DELAYED, backend="numpy", pending=np.full(state.shape + (3,), -6.0)
    )
    assert np.all(braking.outside_invariant <= worst.outside_invariant)
    assert np.count_nonzero(worst.outside_invariant & ~braking.outside_invariant) > 10
    assert not np.any(braking.unsafe & ~braking.outside_invariant)  # ES from inside the true invariant is safe


def test_pending_travel_and_shape_check():
    travel, v = pending_travel(np.array([[10.0, 0.5]]), np.array([[[3.0, -6.0], [-6.0, -6.0]]]), 0.1)
    assert np.allclose(travel, [[1.015 + 1.0, 0.5**2 / 12]]) and np.allclose(v, [[9.7, 0.0]])
    rng = np.random.default_rng(6)
    state, nb = _scenes(rng, 3)
    with pytest.raises(ValueError, match="pending"):
        audit_executed_actions(state, nb, _outputs(state.shape, 0.0), DELAYED, pending=np.zeros(state.shape + (2,)))
