"""Hypothesis strategies of the properties campaign (closed-loop scenarios, SI units).

``tests/strategies.py`` is not part of the installed package, so the campaign defines its own. A
scenario is drawn as a small *spec* (a kind plus a few numbers, which shrink well) and expanded
deterministically into per-step arrays by :func:`expand`.

Leader behaviours (within [-b_other, a_other_max], speed clamped at 0):

* ``random``: uniformly random accelerations (seeded);
* ``hard_brake``: cruise, then brake at ``fraction`` x b_other from step ``start`` to a standstill;
* ``brake_release``: from ``start``, cycles of ``brake_steps`` at -b_other and ``release_steps`` at
  +a_other_max;
* ``accelerate_then_brake``: full acceleration for ``release_steps``, then full braking;
* ``bang_bang``: the two corners alternating at random switch steps (seeded).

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


def _floats(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False, allow_subnormal=False)


@st.composite
def scenario_specs(draw: Any, params: ShieldParams, n_steps: int) -> dict[str, Any]:
    """One scenario spec: an initial state strictly inside the invariant and the schedules' parameters."""
    speed_ego = draw(st.one_of(st.just(0.0), _floats(0.0, MAX_SPEED)))
    speed_leader = draw(st.one_of(st.just(0.0), _floats(0.0, MAX_SPEED)))
    slack = draw(st.one_of(_floats(1e-3, 1.0), _floats(1e-3, 100.0)))
    required = params.min_headway + max(
        0.0, speed_ego**2 / (2 * params.brake_ego) - speed_leader**2 / (2 * params.brake_other)
    )
    last = max(n_steps - 1, 0)
    return {
        "gap": required + slack,
        "speed_ego": speed_ego,
        "speed_leader": speed_leader,
        "leader": draw(st.sampled_from(LEADER_KINDS)),
        "start": draw(st.integers(0, last)),
        "fraction": draw(st.one_of(st.just(1.0), _floats(0.5, 1.0))),
        "brake_steps": draw(st.integers(1, 30)),
        "release_steps": draw(st.integers(1, 30)),
        "ego": draw(st.sampled_from(("max", "random"))),
        "errors": draw(st.sampled_from(("corner", "random"))),
        "gap_sign": draw(st.sampled_from((1.0, -1.0))),
        "speed_sign": draw(st.sampled_from((1.0, -1.0))),
        "seed": draw(st.integers(0, 2**32 - 1)),
    }


def expand(spec: dict[str, Any], params: ShieldParams, n_steps: int) -> dict[str, Any]:
    """Per-step arrays of a spec: the fields of :class:`cavshield.verify.closed_loop.Scenarios` for one row."""
    rng = np.random.default_rng(spec["seed"])
    brake, accel = -params.brake_other, params.accel_other_max
    leader = np.zeros(n_steps)
    start, kind = spec["start"], spec["leader"]
    if kind == "random":
        leader = rng.uniform(brake, accel, n_steps)
    elif kind == "hard_brake":
        leader[start:] = spec["fraction"] * brake
    elif kind == "brake_release":
        cycle = np.concatenate([np.full(spec["brake_steps"], brake), np.full(spec["release_steps"], accel)])
        leader[start:] = np.resize(cycle, n_steps - start)
    elif kind == "accelerate_then_brake":
        leader[:] = brake
        leader[: spec["release_steps"]] = accel
    else:  # bang_bang
        corner = rng.integers(0, 2, n_steps)
        switches = rng.random(n_steps) < 0.2
        leader = np.where(np.cumsum(switches) % 2 == corner[0], brake, accel)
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
    return {
        "gap": spec["gap"],
        "speed_ego": spec["speed_ego"],
        "speed_leader": spec["speed_leader"],
        "leader_accel": leader.tolist(),
        "desired_accel": desired.tolist(),
        "gap_error": gap_error.tolist(),
        "speed_error": speed_error.tolist(),
    }
