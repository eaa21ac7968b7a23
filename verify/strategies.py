"""Hypothesis strategies of the properties campaign (closed-loop scenarios, SI units).

``tests/strategies.py`` is not part of the installed package, so the campaign defines its own. A
scenario is drawn as a small *spec* (a kind plus a few numbers, which shrink well) and expanded
deterministically into per-step arrays by :func:`expand`.

Leader behaviours (within [-b_other, a_other_max], speed clamped at 0):

* ``random``: uniformly random accelerations (seeded);
* ``hard_brake``: cruise at ``cruise`` (an acceleration in [-b_other, a_other_max], 0 most often), then
  brake at ``fraction`` x b_other from step ``start`` to a standstill;
* ``brake_release``: from ``start``, cycles of ``brake_steps`` at -b_other and ``release_steps`` at
  +a_other_max;
* ``accelerate_then_brake``: full acceleration for ``release_steps``, then full braking;
* ``bang_bang``: the two corners alternating at random switch steps (seeded; each step switches with
  probability ``switch_rate``: 0.2 gives short phases, 0.01 phases long enough to stop and restart).

:func:`leader_accel_profiles` draws one leader's profile alone (the shield's and proofs' tests use it for
every neighbour of their own closed loops, :func:`cavshield.verify.closed_loop.run_multilane_closed_loop`).

Ego controllers: ``max`` (always asks for a_max: the most aggressive follower) or ``random`` (seeded,
uniform in [-b_normal, a_max]). Perception errors (fractions of the bounds): ``corner`` (constant signs,
the extreme measurements) or ``random`` (seeded, uniform in [-1, 1]).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import strategies as st

from cavshield.shield.params import ShieldParams

#: Largest initial speed drawn. [m/s]
MAX_SPEED = 40.0

LEADER_KINDS = ("random", "hard_brake", "brake_release", "accelerate_then_brake", "bang_bang")
#: Per-step switch probabilities of the ``bang_bang`` leader.
SWITCH_RATES = (0.2, 0.05, 0.01)
#: Defaults of the leader fields that older specs lack (the behaviour before those fields existed).
LEADER_DEFAULTS = {"cruise": 0.0, "switch_rate": 0.2}


def _floats(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False, allow_subnormal=False)


def _leader_spec(draw: Any, params: ShieldParams, n_steps: int) -> dict[str, Any]:
    """The leader fields of a spec (kind and its numbers; ``seed`` is drawn with the rest of the spec)."""
    last = max(n_steps - 1, 0)
    return {
        "leader": draw(st.sampled_from(LEADER_KINDS)),
        "start": draw(st.integers(0, last)),
        "fraction": draw(st.one_of(st.just(1.0), _floats(0.5, 1.0))),
        "cruise": draw(st.one_of(st.just(0.0), _floats(-params.brake_other, params.accel_other_max))),
        "brake_steps": draw(st.integers(1, 30)),
        "release_steps": draw(st.integers(1, 30)),
        "switch_rate": draw(st.sampled_from(SWITCH_RATES)),
    }


@st.composite
def leader_accel_profiles(draw: Any, params: ShieldParams, n_steps: int) -> np.ndarray:
    """One leader's accelerations ``(n_steps,)`` in [-b_other, a_other_max] [m/s^2], of any kind above."""
    spec = _leader_spec(draw, params, n_steps)
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    return leader_profile(spec, params, n_steps, rng)


@st.composite
def invariant_states(draw: Any, params: ShieldParams, max_speed: float = MAX_SPEED) -> tuple[float, float, float]:
    """``(gap [m], speed_ego [m/s], speed_leader [m/s])`` strictly inside the invariant, with a slack of at
    least 1e-3 m: gap = D_s + max(0, v_e^2/(2 b_ego) - v_l^2/(2 b_other)) + slack; speeds in [0, max_speed],
    0 (standstill) drawn often."""
    speed_ego = draw(st.one_of(st.just(0.0), _floats(0.0, max_speed)))
    speed_leader = draw(st.one_of(st.just(0.0), _floats(0.0, max_speed)))
    slack = draw(st.one_of(_floats(1e-3, 1.0), _floats(1e-3, 100.0)))
    required = params.min_headway + max(
        0.0, speed_ego**2 / (2 * params.brake_ego) - speed_leader**2 / (2 * params.brake_other)
    )
    return required + slack, speed_ego, speed_leader


@st.composite
def scenario_specs(draw: Any, params: ShieldParams, n_steps: int) -> dict[str, Any]:
    """One scenario spec: an initial state strictly inside the invariant and the schedules' parameters."""
    gap, speed_ego, speed_leader = draw(invariant_states(params))
    return {
        "gap": gap,
        "speed_ego": speed_ego,
        "speed_leader": speed_leader,
        **_leader_spec(draw, params, n_steps),
        "ego": draw(st.sampled_from(("max", "random"))),
        "errors": draw(st.sampled_from(("corner", "random"))),
        "gap_sign": draw(st.sampled_from((1.0, -1.0))),
        "speed_sign": draw(st.sampled_from((1.0, -1.0))),
        "seed": draw(st.integers(0, 2**32 - 1)),
        "own_speed_sign": draw(st.sampled_from((1.0, -1.0))),
        "own_position_sign": draw(st.sampled_from((1.0, -1.0))),
    }


def leader_profile(spec: dict[str, Any], params: ShieldParams, n_steps: int, rng: np.random.Generator) -> np.ndarray:
    """The leader accelerations ``(n_steps,)`` [m/s^2] of a spec's leader fields (kinds: module docstring);
    ``rng`` draws the seeded kinds (``random``, ``bang_bang``)."""
    spec = {**LEADER_DEFAULTS, **spec}
    brake, accel = -params.brake_other, params.accel_other_max
    leader = np.zeros(n_steps)
    start, kind = spec["start"], spec["leader"]
    if kind == "random":
        leader = rng.uniform(brake, accel, n_steps)
    elif kind == "hard_brake":
        leader[:start] = spec["cruise"]
        leader[start:] = spec["fraction"] * brake
    elif kind == "brake_release":
        cycle = np.concatenate([np.full(spec["brake_steps"], brake), np.full(spec["release_steps"], accel)])
        leader[start:] = np.resize(cycle, n_steps - start)
    elif kind == "accelerate_then_brake":
        leader[:] = brake
        leader[: spec["release_steps"]] = accel
    else:  # bang_bang
        corner = rng.integers(0, 2, n_steps)
        switches = rng.random(n_steps) < spec["switch_rate"]
        leader = np.where(np.cumsum(switches) % 2 == corner[0], brake, accel)
    return leader


def expand(spec: dict[str, Any], params: ShieldParams, n_steps: int) -> dict[str, Any]:
    """Per-step arrays of a spec: the fields of :class:`cavshield.verify.closed_loop.Scenarios` for one row."""
    rng = np.random.default_rng(spec["seed"])
    leader = leader_profile(spec, params, n_steps, rng)
    if spec["ego"] == "max":
        desired = np.full(n_steps, params.accel_max)
    else:
        desired = rng.uniform(-params.brake_normal, params.accel_max, n_steps)
    if spec["errors"] == "corner":
        gap_error = np.full(n_steps, spec["gap_sign"])
        speed_error = np.full(n_steps, spec["speed_sign"])
    else:
        gap_error = rng.uniform(-1.0, 1.0, n_steps)
        speed_error = rng.uniform(-1.0, 1.0, n_steps)
    if spec["errors"] == "corner":
        own_speed_error = np.full(n_steps, spec.get("own_speed_sign", 1.0))
        own_position_error = np.full(n_steps, spec.get("own_position_sign", 1.0))
    else:
        own_speed_error = rng.uniform(-1.0, 1.0, n_steps)
        own_position_error = rng.uniform(-1.0, 1.0, n_steps)
    return {
        "gap": spec["gap"],
        "speed_ego": spec["speed_ego"],
        "speed_leader": spec["speed_leader"],
        "leader_accel": leader.tolist(),
        "desired_accel": desired.tolist(),
        "gap_error": gap_error.tolist(),
        "speed_error": speed_error.tolist(),
        "own_speed_error": own_speed_error.tolist(),
        "own_position_error": own_position_error.tolist(),
    }
