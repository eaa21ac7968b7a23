"""The compiled Φ (``cavshield.shield.compiled``, numba) agrees bit for bit with the numpy reference of ``mapping``."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavshield.shield import compiled
from cavshield.shield.actions import Behaviour
from cavshield.shield.mapping import map_actions
from cavshield.shield.params import ShieldParams
from cavshield.shield.phi_types import Constraint, ShieldDecision, ShieldInput, make_input
from cavshield.shield.reachability import Box
from tests.shield.random_inputs import random_neighbours
from tests.strategies import shield_inputs, shield_params

pytestmark = pytest.mark.skipif(not compiled.numba_enabled(), reason="numba not installed or disabled")


def assert_bit_identical(a: ShieldDecision, b: ShieldDecision) -> None:
    """Every field of two decisions has the same dtype, shape and bits (floats compared as integers)."""
    for field in dataclasses.fields(ShieldDecision):
        x, y = np.asarray(getattr(a, field.name)), np.asarray(getattr(b, field.name))
        assert x.dtype == y.dtype and x.shape == y.shape, field.name
        if x.dtype.kind == "f":
            x, y = x.view(np.int64), y.view(np.int64)
        np.testing.assert_array_equal(x, y, err_msg=field.name)


def both(inputs: ShieldInput, params: ShieldParams, **kwargs) -> tuple[ShieldDecision, ShieldDecision]:
    """Φ of ``inputs`` on the numpy reference and on the compiled kernel."""
    reference = map_actions(inputs, params, check=False, backend="numpy", **kwargs)
    return reference, map_actions(inputs, params, check=False, backend="numba", **kwargs)


def _spoil(rng: np.random.Generator, x: np.ndarray, probability: float, values: list[float]) -> np.ndarray:
    """``x`` with a random ``probability`` share of its entries replaced by draws from ``values``."""
    x = np.array(x, dtype=np.float64, copy=True)
    hit = rng.random(x.shape) < probability
    x[hit] = rng.choice(values, size=int(hit.sum()))
    return x


@st.composite
def adversarial_inputs(draw, shape: tuple[int, ...] = (64,)) -> ShieldInput:
    """:func:`tests.strategies.shield_inputs` plus rows outside the domain (NaN, inf, negative speeds, bad codes,
    crossed boxes), declared braking bounds inside and outside [b_ego, b_other], visibility limits
    (the phantom leader) including 0, +inf, NaN and negative values, and shielded followers (rule 2')."""
    inputs = draw(shield_inputs(shape))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    spoil = draw(st.sampled_from([0.0, 0.02, 0.1]))
    bad = [np.nan, np.inf, -np.inf, -1.0, -0.0, 1e308]
    role_shape = shape + (5,)
    gap_lo = _spoil(rng, inputs.gap.lo, spoil, bad)
    gap_hi = np.where(rng.random(role_shape) < spoil, gap_lo - 1.0, inputs.gap.hi)
    codes = lambda x: np.where(rng.random(shape) < spoil, rng.integers(-1, 5, shape), x).astype(np.int64)  # noqa: E731
    brake_leader = None
    if draw(st.booleans()):
        brake_leader = rng.choice([np.nan, 0.5, 3.0, 4.5, 6.0, 7.5, 9.0, 12.0], size=role_shape)
    visible = None
    if draw(st.booleans()):
        visible = rng.choice([0.0, 5.0, 18.5, 40.0, 90.0, 300.0, np.inf], size=shape + (3,))
        visible = _spoil(rng, visible, spoil, [np.nan, -1.0])
    shielded = rng.random(role_shape) < 0.5 if draw(st.booleans()) else None
    return ShieldInput(
        speed=_spoil(rng, inputs.speed, spoil, bad),
        lane=codes(inputs.lane),
        n_lanes=inputs.n_lanes,
        running=codes(inputs.running),
        gap=Box(gap_lo, gap_hi),
        neighbour_speed=Box(
            _spoil(rng, inputs.neighbour_speed.lo, spoil, bad), _spoil(rng, inputs.neighbour_speed.hi, spoil, bad)
        ),
        proposed=codes(inputs.proposed),
        desired_accel=_spoil(rng, inputs.desired_accel, spoil, bad),
        brake_leader=brake_leader,
        visible_distance=visible,
        follower_shielded=shielded,
    )


@st.composite
def any_params(draw) -> ShieldParams:
    """:func:`tests.strategies.shield_params`, sometimes with a numeric margin large enough (metres) that the float
    re-check rejects accelerations the envelope admitted (reason ``ACCEL_RECHECK``, ES by demotion)."""
    params = draw(shield_params())
    margin = draw(st.sampled_from([1e-6, 1e-6, 0.5, 5.0]))
    return dataclasses.replace(params, numeric_margin=margin, shielded_followers=draw(st.booleans()))


@settings(max_examples=200, deadline=None)
@given(adversarial_inputs(), any_params())
def test_compiled_phi_is_bit_identical_to_numpy(inputs, params):
    """On random batches (safe and unsafe states, ES, every rejection reason, rows outside the domain, declared
    bounds, visibility limits, any valid parameters) the compiled Φ returns the reference's decision bit for bit."""
    assert_bit_identical(*both(inputs, params))


@pytest.mark.parametrize("shape", [(), (3,), (2, 4)])
def test_batch_shapes(shape):
    """The compiled Φ keeps the batch shape (scalar included) and agrees with the reference on it."""
    rng = np.random.default_rng(1)
    inputs = make_input(
        rng.uniform(0, 35, shape), rng.integers(0, 3, shape), leader_gap=rng.uniform(0, 120, shape), leader_speed=20.0
    )
    reference, fast = both(inputs, ShieldParams())
    assert fast.behaviour.shape == shape and fast.reason.shape == shape + (3,)
    assert_bit_identical(reference, fast)


def test_shielded_follower_rule_is_bit_identical_at_its_boundary():
    """Lane changes whose target follower sits within +-1 m of rule 2''s threshold (the follower's KL predicate at
    a_max, :func:`cavshield.shield.lane_change.is_safe_cut_in_shielded`), half of them shielded: both backends agree,
    and rule 2' decides some of them both ways (so a kernel that drops the rule or its a_max term disagrees)."""
    from cavshield.shield.lane_change import is_safe_cut_in_shielded

    rng = np.random.default_rng(11)
    shape = (4000,)
    params = ShieldParams()
    v_e, v_f = rng.uniform(0, 35, shape), rng.uniform(0, 35, shape)
    threshold = params.min_headway + np.maximum(
        v_f * params.response_time
        + params.accel_max * params.response_time**2 / 2
        + (v_f + params.accel_max * params.response_time) ** 2 / (2 * params.brake_ego)
        - v_e**2 / (2 * params.brake_other),
        0.0,
    )
    follower_gap = threshold + rng.uniform(-1.0, 1.0, shape)
    inputs = make_input(
        v_e,
        np.full(shape, int(Behaviour.CR)),
        lane=np.zeros(shape, dtype=np.int64),
        desired_accel=np.zeros(shape),
        right_follower_gap=follower_gap,
        right_follower_speed=v_f,
    )
    shielded = np.zeros(shape + (5,), dtype=bool)
    shielded[:, 4] = rng.random(shape) < 0.5
    inputs = dataclasses.replace(inputs, follower_shielded=shielded)
    numpy_decision, numba_decision = both(inputs, params)
    assert_bit_identical(numpy_decision, numba_decision)
    rule = is_safe_cut_in_shielded(follower_gap, v_e, v_f, params, margin=params.numeric_margin)
    executed = numpy_decision.behaviour == Behaviour.CR
    assert np.any(executed & shielded[:, 4]) and np.any(~executed & shielded[:, 4])
    assert not np.any(executed & shielded[:, 4] & ~rule)  # rule 2' is what admits them


def test_every_rejection_reason_is_covered():
    """One seeded batch reaches every constraint of ``Constraint`` (MPC through a verifier) and ES, and the two
    backends agree on it: the bit-identity test above is not vacuous on any branch of the kernel."""
    rng = np.random.default_rng(7)
    shape = (4000,)
    base = make_input(
        rng.uniform(0, 40, shape),
        rng.integers(0, 3, shape),
        lane=rng.integers(0, 3, shape),
        running=np.where(rng.random(shape) < 0.15, rng.integers(1, 3, shape), 0),
        desired_accel=rng.uniform(-8, 4, shape),
        **random_neighbours(rng, shape, gap=(0, 150), speed=(0, 40)),
    )
    speed = np.where(rng.random(shape) < 0.01, np.nan, base.speed)
    inputs = dataclasses.replace(base, speed=speed)

    def verifier(indices, _inputs, _action):
        return indices % 3 != 0  # deterministic: rejects a third

    seen = set()
    for margin in (1e-6, 5.0):
        params = ShieldParams(numeric_margin=margin)
        reference, fast = both(inputs, params, lane_change_verifier=verifier)
        assert_bit_identical(reference, fast)
        seen |= {int(code) >> 3 for code in np.unique(fast.reason)}
        assert np.any(fast.behaviour == Behaviour.ES)
    assert seen == {int(c) for c in Constraint}, sorted(seen)


@settings(max_examples=50, deadline=None)
@given(adversarial_inputs((32,)), st.integers(0, 2**16))
def test_verifier_path_is_bit_identical(inputs, salt):
    """With a rule-4 verifier (here a deterministic pseudo-random one) both backends ask it the same questions
    in the same order and return the same decision."""
    calls: dict[str, list] = {"numpy": [], "numba": []}

    def verifier_for(name):
        def verify(indices, _inputs, action):
            calls[name].append((tuple(int(i) for i in indices), action))
            return (indices * 2654435761 + salt + action) % 5 >= 2

        return verify

    params = ShieldParams()
    reference = map_actions(inputs, params, check=False, backend="numpy", lane_change_verifier=verifier_for("numpy"))
    fast = map_actions(inputs, params, check=False, backend="numba", lane_change_verifier=verifier_for("numba"))
    assert_bit_identical(reference, fast)
    assert calls["numpy"] == calls["numba"]


def test_checked_api_validates_before_either_backend():
    """``check=True`` raises the same ValueError naming the field on the compiled backend."""
    bad = make_input(np.array([20.0, -1.0]), np.array([0, 0]))
    for backend in ("numpy", "numba"):
        with pytest.raises(ValueError, match="speed"):
            map_actions(bad, ShieldParams(), backend=backend)


def test_unknown_backend_raises():
    """A backend name other than numba / numpy raises ValueError naming ``backend``."""
    with pytest.raises(ValueError, match="backend"):
        map_actions(make_input(20.0, 0), ShieldParams(), backend="cuda")


def test_disable_variable_selects_the_reference_and_never_loads_numba():
    """With ``CAVSHIELD_NO_NUMBA=1``, Φ runs on numpy, asking for numba raises, and numba is never imported;
    without it (the control) the default backend is numba and numba is loaded only once Φ runs."""
    code = """
import sys
from cavshield.shield import compiled
from cavshield.shield.mapping import map_actions
from cavshield.shield.phi_types import make_input
from cavshield.shield.params import ShieldParams
before = "numba" in sys.modules
map_actions(make_input(20.0, 1, leader_gap=60.0, leader_speed=20.0), ShieldParams())
try:
    map_actions(make_input(20.0, 0), ShieldParams(), backend="numba")
    raised = False
except ValueError:
    raised = True
print(compiled.default_backend(), before, "numba" in sys.modules, raised)
"""
    results = {}
    for disabled in (True, False):
        env = {k: v for k, v in os.environ.items() if k != compiled.DISABLE_VARIABLE}
        if disabled:
            env[compiled.DISABLE_VARIABLE] = "1"
        done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        results[disabled] = done.stdout.split()
    assert results[True] == ["numpy", "False", "False", "True"]
    assert results[False] == ["numba", "False", "True", "False"]


def test_verifier_is_not_asked_when_no_lane_change_is_selected():
    """With only KL proposals and no running change, the compiled path asks the verifier nothing (one kernel
    pass) and still agrees bit for bit with the numpy reference, which asks nothing either."""
    from cavshield.shield.bench import random_inputs

    inputs = random_inputs((500,), np.random.default_rng(3))
    inputs = dataclasses.replace(inputs, proposed=np.zeros(500, dtype=np.int64), running=np.zeros(500, dtype=np.int64))
    calls: list = []

    def verifier(indices, _inputs, action):
        calls.append(action)
        return np.zeros(len(indices), dtype=bool)

    params = ShieldParams()
    reference = map_actions(inputs, params, check=False, backend="numpy", lane_change_verifier=verifier)
    assert not calls
    fast = map_actions(inputs, params, check=False, backend="numba", lane_change_verifier=verifier)
    assert not calls
    assert_bit_identical(reference, fast)
    assert np.any(fast.behaviour == Behaviour.KL) and np.any(fast.behaviour == Behaviour.ES)
