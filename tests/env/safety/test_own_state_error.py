"""Own-state error: Φ with ``ShieldInput.speed_error`` is sound for every true ego speed in the box, and the
hook's own-state noise (``ShieldedHook(noise_seed=..)`` with ``own_speed_error`` / ``own_position_error``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cavshield.env.neighbours import find_neighbours
from cavshield.env.safety.audit import audit_executed_actions
from cavshield.env.safety.hook import ShieldOutput
from cavshield.env.safety.proven_shield import ShieldedHook
from cavshield.env.safety.shield_inputs import build_inputs, role_table
from cavshield.shield.mapping import map_actions
from cavshield.shield.params import ShieldParams
from cavshield.shield.uncertainty import UncertaintyBounds
from tests.env._states import make_state

PARAMS = ShieldParams()
E_V = 0.5  # [m/s]


def _scenes(rng: np.random.Generator, batch: int):
    """``batch`` scenes on 3 lanes: CAV ego (slot 0) in lane 1 at s = 500 m; its leaders in lanes 0, 1, 2 (slots
    1-3) and followers in lanes 0, 2 (slots 4, 5), each present with probability 0.8, bumper gaps in
    [0.5, 90] m (leaders) / [0.5, 60] m (followers), speeds in [0, 35] m/s; HDV neighbours."""
    ahead = rng.uniform(0.5, 90.0, (batch, 3))
    behind = rng.uniform(0.5, 60.0, (batch, 2))
    s = np.concatenate([np.full((batch, 1), 500.0), 505.0 + ahead, 495.0 - behind], axis=1)
    lane = np.broadcast_to([0 + 1, 0, 1, 2, 0, 2], (batch, 6))
    valid = np.concatenate([np.ones((batch, 1), bool), rng.random((batch, 5)) < 0.8], axis=1)
    speed = rng.uniform(0.0, 35.0, (batch, 6))
    is_cav = np.zeros((batch, 6), bool)
    is_cav[:, 0] = True
    state = make_state(s, lane, speed=speed, valid=valid, is_cav=is_cav, readonly=False)
    return state, find_neighbours(state, 3)


def _with_ego_speed(state, speed):
    return dataclasses.replace(state, speed=np.concatenate([speed[:, None], state.speed[:, 1:]], axis=1))


def _ego_rows(inputs):
    """The ego's rows (slot 0) of a ``(B, N)`` ShieldInput."""
    return dataclasses.replace(
        inputs,
        **{
            f.name: getattr(inputs, f.name)[:, 0]
            for f in dataclasses.fields(inputs)
            if isinstance(getattr(inputs, f.name), np.ndarray) and np.ndim(getattr(inputs, f.name)) >= 2
        },
        gap=type(inputs.gap)(inputs.gap.lo[:, 0], inputs.gap.hi[:, 0]),
        neighbour_speed=type(inputs.neighbour_speed)(inputs.neighbour_speed.lo[:, 0], inputs.neighbour_speed.hi[:, 0]),
    )


def _unsound_true_speeds(told_error: float, seed: int = 0, batch: int = 3000, draws: int = 4) -> int:
    """Decide with Φ on the measured ego speed v_m (``speed_error = told_error``), then audit the decision on the
    true state for every true speed of the box [max(v_m - E_V, 0), v_m + E_V]: both corners and ``draws``
    uniform speeds inside (the exact predicate, margin 0). Returns the number of (scene, true speed) pairs
    where the decided action is unsafe."""
    rng = np.random.default_rng(seed)
    state, nb = _scenes(rng, batch)
    measured = rng.uniform(0.0, 35.0, batch)
    proposed = rng.integers(0, 3, state.shape)
    desired = rng.uniform(-PARAMS.brake_ego, PARAMS.accel_max, state.shape)
    bounds = UncertaintyBounds(own_speed_error=told_error)
    inputs = build_inputs(_with_ego_speed(state, measured), nb, proposed, desired, PARAMS, bounds)
    assert (inputs.speed_error is None) == (told_error == 0)
    decision = map_actions(_ego_rows(inputs), PARAMS)
    behaviour = np.zeros(state.shape, np.int64)
    accel = np.zeros(state.shape)
    behaviour[:, 0], accel[:, 0] = decision.behaviour, decision.accel
    output = ShieldOutput(behaviour, accel, np.zeros(state.shape, bool), np.zeros(state.shape, bool))
    lo, hi = np.maximum(measured - E_V, 0.0), measured + E_V
    trues = [lo, hi] + [rng.uniform(lo, hi) for _ in range(draws)]
    unsafe = 0
    for true in trues:
        audit = audit_executed_actions(_with_ego_speed(state, true), nb, output, PARAMS, backend="numpy")
        unsafe += int(np.count_nonzero(audit.unsafe[:, 0]))
    return unsafe


def test_decision_with_speed_error_is_sound_for_every_true_speed_in_the_box():
    assert _unsound_true_speeds(E_V) == 0


def test_decision_ignoring_the_speed_error_is_unsound_somewhere_in_the_box():
    """The negative control: Φ told the measured speed as exact (speed_error None) picks actions that the
    exact predicate rejects for some true speed of the box; the check above can fail."""
    assert _unsound_true_speeds(0.0) > 0


def test_speed_error_row_check():
    """A negative or non-finite speed_error is refused by the checked API, naming the field."""
    rng = np.random.default_rng(1)
    state, nb = _scenes(rng, 4)
    inputs = _ego_rows(build_inputs(state, nb, np.zeros(state.shape, np.int64), np.zeros(state.shape), PARAMS))
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="speed_error"):
            map_actions(dataclasses.replace(inputs, speed_error=np.float64(bad)), PARAMS)


def _noise_inputs(noise: UncertaintyBounds, told: UncertaintyBounds, seed: int = 3, batch: int = 400):
    rng = np.random.default_rng(seed)
    state, nb = _scenes(rng, batch)
    hook = ShieldedHook(PARAMS, told, mpc=False, noise_seed=seed, noise_bounds=noise)
    proposed = np.zeros(state.shape, np.int64)
    hook(state, nb, proposed, np.zeros(state.shape))
    return state, nb, hook.last.inputs


def _box_misses(state, nb, inputs) -> int:
    """Present roles whose gap box misses the true gap, plus egos whose true speed is outside the told box."""
    c = np.shape(inputs.speed)[1]  # the hook's inputs cover the leading CAV slots only
    gap, _, index = (x[:, :c] for x in role_table(state, nb))
    present = index >= 0
    missed = present & ((gap < inputs.gap.lo - 1e-9) | (gap > inputs.gap.hi + 1e-9))
    e = 0.0 if inputs.speed_error is None else np.asarray(inputs.speed_error)
    slow = state.speed[:, :c] < np.maximum(inputs.speed - e, 0.0) - 1e-9
    fast = state.speed[:, :c] > inputs.speed + e + 1e-9
    cav = (state.is_cav & state.valid)[:, :c]
    return int(np.count_nonzero(missed[cav]) + np.count_nonzero((slow | fast)[cav]))


def test_hook_own_state_noise_is_within_the_bounds_and_the_boxes_contain_the_truth():
    """With own_speed_error e_v and own_position_error e_s the hook measures the ego's speed within ±e_v (not the
    truth) and shifts all its gaps by one position error within ±e_s (leaders -Δs, followers +Δs); Φ gets
    speed_error = e_v and boxes widened by e_s that contain every true gap; the same seed measures the same."""
    bounds = UncertaintyBounds(own_speed_error=0.5, own_position_error=0.4)
    state, nb, inputs = _noise_inputs(bounds, bounds)
    c = np.shape(inputs.speed)[1]  # the hook's inputs cover the leading CAV slots only
    ego = (state.is_cav & state.valid)[:, :c]
    error = inputs.speed - state.speed[:, :c]
    assert np.all(np.abs(error[ego]) <= 0.5 + 1e-12) and np.count_nonzero(np.abs(error[ego]) > 1e-3) > 0.9 * ego.sum()
    assert float(inputs.speed_error) == 0.5
    gap, _, index = (x[:, :c] for x in role_table(state, nb))
    present = (index >= 0) & ego[..., None]
    lo, hi = inputs.gap.lo[present], inputs.gap.hi[present]
    assert np.allclose(hi - lo, 0.8)
    shift = np.full(gap.shape, np.nan)
    shift[present] = (lo + hi) / 2 - gap[present]  # -Δs on leaders (roles 0-2), +Δs on followers (3, 4)
    signed = np.concatenate([-shift[..., :3], shift[..., 3:]], axis=-1)[np.any(present, -1)]
    assert np.nanmax(np.abs(signed)) <= 0.4 + 1e-9 and np.nanmax(np.abs(signed)) > 0.3
    assert np.allclose(np.nanmax(signed, -1), np.nanmin(signed, -1))  # one Δs per ego
    assert _box_misses(state, nb, inputs) == 0
    _, _, again = _noise_inputs(bounds, bounds)
    assert np.array_equal(again.speed, inputs.speed) and np.array_equal(again.gap.lo, inputs.gap.lo)


@pytest.mark.parametrize(
    "world",
    [UncertaintyBounds(own_speed_error=0.5), UncertaintyBounds(own_position_error=0.4)],
    ids=["speed", "position"],
)
def test_boxes_miss_the_truth_when_the_hook_is_told_less_than_the_world(world):
    """The negative control: noise of the world's size with the shield told nothing leaves the truth outside
    the boxes for many egos (the containment check can fail)."""
    state, nb, inputs = _noise_inputs(world, UncertaintyBounds())
    assert inputs.speed_error is None
    assert _box_misses(state, nb, inputs) > 50
