"""The compiled hook glue and audit (``cavshield.env.safety.kernels``) agree exactly with the numpy reference."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.env.neighbours import find_neighbours
from cavshield.env.safety import kernels
from cavshield.env.safety.audit import Audit, audit_executed_actions
from cavshield.env.safety.hook import ShieldOutput
from cavshield.env.safety.proven_shield import ShieldedHook
from cavshield.env.safety.shield_inputs import role_table
from cavshield.env.scenarios.freeway import FreewayConfig, initial_state
from cavshield.env.simulator import SimConfig, step
from cavshield.shield.params import ShieldParams
from tests.env._states import random_states

pytestmark = pytest.mark.skipif(kernels.DEFAULT_BACKEND != "numba", reason="numba not installed or disabled")
N_LANES = 3


def _with_speeds_and_cavs(state, rng):
    """``state`` with random speeds (0..40 m/s) and a random CAV mask."""
    return dataclasses.replace(
        state,
        speed=rng.uniform(0.0, 40.0, state.shape) * (rng.random(state.shape) > 0.1),
        is_cav=rng.random(state.shape) < 0.6,
    )


@settings(max_examples=100, deadline=None)
@given(random_states(max_batch=3, max_vehicles=10, n_lanes=N_LANES), st.integers(0, 2**32 - 1))
def test_role_table_backends_agree(state, seed):
    """Gap, speed and slot index of every role are equal on both backends (absent roles included)."""
    state = _with_speeds_and_cavs(state, np.random.default_rng(seed))
    nb = find_neighbours(state, N_LANES)
    for x, y in zip(role_table(state, nb, "numpy"), role_table(state, nb, "numba"), strict=True):
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)


@settings(max_examples=150, deadline=None)
@given(random_states(max_batch=3, max_vehicles=10, n_lanes=N_LANES), st.integers(0, 2**32 - 1), st.booleans())
def test_audit_backends_agree(state, seed, declared):
    """On random states, executed behaviours (ES and new lane changes included) and accelerations (non-finite,
    out of range, near the bounds) and declared braking bounds, both backends raise the same audit flags."""
    rng = np.random.default_rng(seed)
    state = _with_speeds_and_cavs(state, rng)
    nb = find_neighbours(state, N_LANES)
    accel = rng.choice([-6.0, -3.0, -6.0 - 1e-10, -3.0 - 1e-10, 3.0 + 1e-10, np.nan, np.inf, 0.0], size=state.shape)
    accel = np.where(rng.random(state.shape) < 0.6, rng.uniform(-8.0, 4.0, state.shape), accel)
    behaviour = rng.integers(0, 4, state.shape)
    output = ShieldOutput(behaviour=behaviour, accel=accel, changed=behaviour > 0, emergency=behaviour == 3)
    brake = rng.choice([np.nan, 3.0, 6.0, 7.5, 12.0], size=state.shape + (5,)) if declared else None
    params = ShieldParams(brake_other=9.0) if declared else ShieldParams()
    reference = audit_executed_actions(state, nb, output, params, brake, backend="numpy")
    fast = audit_executed_actions(state, nb, output, params, brake, backend="numba")
    for field in dataclasses.fields(Audit):
        np.testing.assert_array_equal(getattr(reference, field.name), getattr(fast, field.name), err_msg=field.name)


def test_audit_flags_are_not_vacuous():
    """Control: on random executed actions the compiled audit raises every flag somewhere (so the agreement
    above compares non-trivial arrays)."""
    rng = np.random.default_rng(3)
    cfg = FreewayConfig(n_vehicles=30, n_lanes=N_LANES)
    state = initial_state(cfg, 64, rng)
    state = dataclasses.replace(state, speed=rng.uniform(0, 40, state.shape))
    nb = find_neighbours(state, N_LANES)
    behaviour = rng.integers(0, 4, state.shape)
    output = ShieldOutput(behaviour, rng.uniform(-8, 4, state.shape), behaviour > 0, behaviour == 3)
    audit = audit_executed_actions(state, nb, output, ShieldParams(), backend="numba")
    assert audit.unsafe.any() and audit.outside_invariant.any() and audit.cut_in.any()
    assert (~audit.unsafe & state.is_cav).any()


def test_shielded_closed_loop_is_identical_on_both_backends(monkeypatch):
    """Twenty shielded steps from the same seed give the same trajectory and audit with the compiled glue,
    audit and Φ as with the numpy reference (the default backends forced per run)."""
    import cavshield.shield.compiled as shield_compiled

    compiled_role_table = kernels._role_table_nb

    def run(backend):
        monkeypatch.setattr(shield_compiled, "default_backend", lambda: backend)
        monkeypatch.setattr(kernels, "_role_table_nb", compiled_role_table if backend == "numba" else None)
        cfg = FreewayConfig(n_vehicles=30, n_lanes=N_LANES)
        sim = SimConfig(n_lanes=N_LANES)
        rng = np.random.default_rng(11)
        state = initial_state(cfg, 8, rng)
        params = ShieldParams()
        hook = ShieldedHook(params, sim_config=sim, mpc=False)
        proposed = rng.integers(0, 3, state.shape)
        flags, speeds = [], []
        for _ in range(20):
            new, info = step(state, proposed, sim, rng, hook)
            audit = audit_executed_actions(state, info.neighbours, info.shield_output, params, backend=backend)
            flags.append(audit.unsafe | audit.outside_invariant)
            speeds.append(new.speed)
            state = new
        return np.array(flags), np.array(speeds)

    flags_np, speeds_np = run("numpy")
    flags_nb, speeds_nb = run("numba")
    np.testing.assert_array_equal(speeds_np.view(np.int64), speeds_nb.view(np.int64))
    np.testing.assert_array_equal(flags_np, flags_nb)


@pytest.mark.parametrize("cav_first", [True, False])
@pytest.mark.parametrize("noise_seed", [None, 7])
def test_hook_on_the_cav_slots_equals_phi_over_all_slots(cav_first, noise_seed):
    """The hook runs Φ over the leading CAV slots only; its output equals scene-level Φ over every slot (the
    non-CAV slots passing through), with and without measurement noise (the same seed, the same draws)."""
    from cavshield.env.safety.shield_inputs import build_inputs, cav_slots
    from cavshield.shield.priority import map_scene
    from cavshield.shield.uncertainty import UncertaintyBounds

    rng = np.random.default_rng(11)
    state = initial_state(FreewayConfig(n_vehicles=20, cav_ratio=0.4), 16, rng)
    if not cav_first:  # CAVs anywhere: the leading block is then (nearly) every slot
        state = dataclasses.replace(state, is_cav=rng.random(state.shape) < 0.4)
    nb = find_neighbours(state, N_LANES)
    params = ShieldParams()
    bounds = UncertaintyBounds(position_error=0.5, speed_error=0.3)
    proposed = rng.integers(0, 3, state.shape)
    desired = rng.uniform(-3.0, 2.0, state.shape)
    c = cav_slots(state)
    assert (c == 8) if cav_first else (c > 8)
    hook = ShieldedHook(params, bounds, mpc=False, noise_seed=noise_seed)
    out = hook(state, nb, proposed, desired)
    full = build_inputs(
        state, nb, proposed, desired, params, bounds, None if noise_seed is None else np.random.default_rng(noise_seed)
    )
    cav = state.is_cav & state.valid
    scene = map_scene(full, state.s, state.length, state.road_length, params, participates=cav, check=False)
    d = scene.decision
    np.testing.assert_array_equal(out.behaviour, np.where(cav, d.behaviour, proposed))
    np.testing.assert_array_equal(out.accel.view(np.int64), np.where(cav, d.accel, desired).view(np.int64))
    np.testing.assert_array_equal(out.changed, cav & d.changed)
    np.testing.assert_array_equal(out.emergency, cav & d.emergency)
    assert np.any(out.changed)  # random proposals: the shield does intervene


@settings(max_examples=60, deadline=None)
@given(
    random_states(max_batch=3, max_vehicles=10, n_lanes=N_LANES),
    st.integers(0, 2**32 - 1),
    st.sampled_from([(0.0, 0.0, 0.0), (0.5, 0.3, 0.0), (0.0, 0.0, 0.7), (1.0, 2.0, 0.25)]),
    st.booleans(),
    st.booleans(),
)
def test_fused_shield_inputs_equal_the_numpy_steps(state, seed, errors, shielded, prefix):
    """Without noise and message age, the one-pass compiled build_inputs gives the numpy steps' inputs bit for bit
    (boxes widened by the position, speed and own-position errors; shielded followers; running; proposals)."""
    from cavshield.env.safety.shield_inputs import build_inputs, cav_slots
    from cavshield.shield.phi_types import ShieldInput
    from cavshield.shield.uncertainty import UncertaintyBounds

    rng = np.random.default_rng(seed)
    state = _with_speeds_and_cavs(state, rng)
    nb = find_neighbours(state, N_LANES)
    params = ShieldParams(shielded_followers=shielded)
    bounds = UncertaintyBounds(position_error=errors[0], speed_error=errors[1], own_position_error=errors[2])
    proposed = rng.integers(-1, 5, state.shape)  # out-of-range codes become KL
    desired = rng.uniform(-3.0, 2.0, state.shape)
    slots = cav_slots(state) if prefix else None
    fused = build_inputs(state, nb, proposed, desired, params, bounds, slots=slots)
    saved = kernels._role_table_nb
    try:
        kernels._role_table_nb = None  # the numpy reference of the glue
        reference = build_inputs(state, nb, proposed, desired, params, bounds, slots=slots)
    finally:
        kernels._role_table_nb = saved
    for field in dataclasses.fields(ShieldInput):
        x, y = getattr(fused, field.name), getattr(reference, field.name)
        if x is None or y is None:
            assert x is None and y is None, field.name
            continue
        pairs = [(x.lo, y.lo), (x.hi, y.hi)] if hasattr(x, "lo") else [(x, y)]
        for a, b in pairs:
            a, b = np.asarray(a), np.asarray(b)
            assert a.dtype == b.dtype and a.shape == b.shape, field.name
            if a.dtype.kind == "f":
                a, b = a.view(np.int64), b.view(np.int64)
            np.testing.assert_array_equal(a, b, err_msg=field.name)


def test_audit_with_responsibility_agrees_on_both_backends():
    """With the RSS responsibility state, the compiled audit (numpy refinement in the steps where some CAV is
    outside the invariant) raises the same flags as the numpy reference over a shielded closed loop."""
    from cavshield.env.safety.responsibility import CutInResponsibility

    rng = np.random.default_rng(5)
    cfg = FreewayConfig(n_vehicles=30, n_lanes=N_LANES, density=0.5)
    state = initial_state(cfg, 8, rng)
    state = dataclasses.replace(state, speed=rng.uniform(15.0, 40.0, state.shape))  # some start outside
    params = ShieldParams()
    sim = SimConfig(n_lanes=N_LANES)
    hook = ShieldedHook(params, sim_config=sim, mpc=False)
    nb = find_neighbours(state, N_LANES)
    responsibility = CutInResponsibility.start(state, nb, params)
    outside_steps = 0
    for _ in range(40):
        proposed = rng.integers(0, 3, state.shape)
        new, info = step(state, proposed, sim, rng, hook, neighbours=nb, responsibility=responsibility)
        reference = audit_executed_actions(
            state, info.neighbours, info.shield_output, params, responsibility=responsibility, backend="numpy"
        )
        fast = audit_executed_actions(
            state, info.neighbours, info.shield_output, params, responsibility=responsibility, backend="numba"
        )
        for field in dataclasses.fields(Audit):
            np.testing.assert_array_equal(getattr(reference, field.name), getattr(fast, field.name), err_msg=field.name)
        outside_steps += int(reference.outside_invariant.any())
        state, nb, responsibility = new, info.neighbours_after, info.responsibility
    assert 0 < outside_steps < 40  # both branches are exercised (nobody outside; some CAV outside)
