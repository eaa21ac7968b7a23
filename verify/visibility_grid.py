"""Grid check of the shield's phantom obstacle (unknown road is not free road, Lemma L13), one control period.

State space (one lane; the road is known to be free of stationary obstacles for F metres ahead of the ego's
front bumper, nothing is known beyond)::

    ego --->    F (known free)    | unknown: a stationary obstacle may stand anywhere from here on
    v_e                             g_o >= F

Every grid point (v_e, F, desired acceleration) is decided by Φ (:func:`cavshield.shield.mapping.map_actions`
with ``visible_distance = F`` in every lane and no real neighbour), and the oracle
(:func:`cavshield.verify.kinematics.advance`, exact piecewise-constant kinematics) places a stationary
obstacle at the worst position, g_o = F, and checks:

* ``stoppable``: where the ego starts inside the invariant w.r.t. that obstacle (F > D_s + v_e²/(2 b_ego) by
  more than :data:`START_MARGIN`), the applied acceleration keeps the headway > D_s at
  ``substeps`` instants of the period and the invariant w.r.t. the obstacle at its end (the obstacle
  stays stoppable for; Lemma L13's claim, also for every g_o > F by monotonicity);
* ``best_effort``: where it starts outside, Φ brakes at -b_ego (nothing better exists).

The F axis holds, for every speed, the stopping sight distance D_s + v²/(2 b_ego) and points just above
and below it, so the boundary is sampled at every speed. The part also runs its *negative control*: the
same grid decided by a shield that treats unknown road as free (no ``visible_distance``), which must
violate ``stoppable`` (else the check could not fail and the part reports an error).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from cavshield.shield.actions import Behaviour
from cavshield.shield.mapping import map_actions
from cavshield.shield.params import ShieldParams
from cavshield.shield.phi_types import make_input
from cavshield.verify.config import VerifyConfig
from cavshield.verify.kinematics import advance
from cavshield.verify.report import PartResult

#: States closer than this to the invariant's boundary are not used for ``stoppable`` (float resolution). [m]
START_MARGIN = 1e-6
#: Offsets of the F axis around the stopping sight distance, and the free F values. [m]
BOUNDARY_OFFSETS = (-5.0, -0.5, -1e-3, 1e-3, 0.05, 0.5, 2.0, 10.0)
FREE_DISTANCES = (0.0, 5.0, 18.5, 30.0, 60.0, 100.0, 150.0, 250.0)


def visibility_points(params: ShieldParams, n_speeds: int, max_speed: float) -> tuple[np.ndarray, np.ndarray]:
    """``(v_e, F)`` flat arrays of the grid: ``n_speeds`` speeds in [0, max_speed], and per speed the F axis
    (module docstring). [m/s, m]"""
    speeds = np.linspace(0.0, max_speed, n_speeds)
    sight = params.min_headway + speeds**2 / (2 * params.brake_ego)
    boundary = np.maximum(sight[:, None] + np.asarray(BOUNDARY_OFFSETS)[None, :], 0.0)
    free = np.broadcast_to(np.asarray(FREE_DISTANCES), (n_speeds, len(FREE_DISTANCES)))
    f = np.concatenate([boundary, free], axis=1)
    return np.repeat(speeds, f.shape[1]), f.ravel()


def check_visibility(
    params: ShieldParams,
    speed: np.ndarray,
    visible: np.ndarray,
    desired: float,
    substeps: int,
    phantom: bool = True,
    told: np.ndarray | None = None,
) -> dict[str, Any]:
    """Decide every point with the desired acceleration ``desired`` and check it (module docstring);
    ``phantom=False`` is the negative control (Φ told nothing about the visibility); ``told``: the known-free
    distance Φ is given, if not the true ``visible`` (planted bookkeeping errors)."""
    n = speed.size
    inputs = make_input(speed, np.zeros(n, dtype=np.int64), desired_accel=np.full(n, desired))
    if phantom:
        given = visible if told is None else told
        inputs = dataclasses.replace(inputs, visible_distance=np.repeat(given[:, None], 3, axis=1))
    decision = map_actions(inputs, params, check=False)
    accel = np.asarray(decision.accel, dtype=np.float64)
    inside = visible - params.min_headway - speed**2 / (2 * params.brake_ego) > START_MARGIN
    eps = params.control_period
    worst = np.full(n, np.inf)
    for k in range(1, substeps + 1):
        travelled, _ = advance(speed, accel, eps * k / substeps)
        worst = np.minimum(worst, visible - travelled - params.min_headway)
    travelled, speed_end = advance(speed, accel, eps)
    slack = visible - travelled - params.min_headway - speed_end**2 / (2 * params.brake_ego)
    margin = np.minimum(worst, slack)
    stoppable_bad = inside & ~(margin > 0)
    best_effort_bad = ~inside & ~((decision.behaviour == Behaviour.ES) & (accel <= -params.brake_ego + 1e-9))
    bad = stoppable_bad | (best_effort_bad if phantom else False)
    return {
        "cases": int(n),
        "violations": int(bad.sum()),
        "stoppable_violations": int(stoppable_bad.sum()),
        "margin": float(np.min(margin[inside])) if inside.any() else float("nan"),
        "worst": int(np.argmin(np.where(inside, margin, np.inf))) if inside.any() else -1,
        "accel": accel,
    }


def run_visibility(config: VerifyConfig, quick: bool = False, progress: bool = True) -> PartResult:
    """The ``visibility`` part of ``cavshield verify`` (module docstring), with its negative control."""
    began = time.perf_counter()
    params = config.shield
    n_speeds = 61 if quick else 401
    speed, visible = visibility_points(params, n_speeds, 45.0)
    desired_values = (params.accel_max, 0.0, -params.brake_normal)
    cases = violations = control_violations = 0
    margin = float("inf")
    counterexample = None
    for desired in desired_values:
        result = check_visibility(params, speed, visible, desired, substeps=10)
        control = check_visibility(params, speed, visible, desired, substeps=10, phantom=False)
        cases += result["cases"]
        violations += result["violations"]
        control_violations += control["stoppable_violations"]
        if result["margin"] == result["margin"]:
            margin = min(margin, result["margin"])
        if result["violations"] and counterexample is None:
            i = result["worst"]
            counterexample = {
                "speed": float(speed[i]),
                "visible_distance": float(visible[i]),
                "desired": desired,
                "accel": float(result["accel"][i]),
            }
    error = None
    if control_violations == 0:
        error = "negative control passed: a shield that treats unknown road as free was not refuted (vacuous check)"
    return PartResult(
        "visibility",
        cases,
        violations,
        margin,
        time.perf_counter() - began,
        details={"speeds": n_speeds, "negative_control_violations": control_violations},
        counterexample=counterexample,
        error=error,
    )
