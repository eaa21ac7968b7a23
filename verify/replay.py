"""``cavshield verify --replay FILE``: re-run the exact case a violating part saved, and show it.

A counterexample file holds ``{"part", "config", "case"}``; the configuration is rebuilt with
:func:`cavshield.verify.config.config_from_mapping` (so a planted-bug configuration replays as such) and
the case is re-run through the same code path as the part that found it. Exit status 1 when the
violation is reproduced, 0 when it is not (e.g. after the shield was fixed), 2 for a bad file.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any

import numpy as np

from cavshield.verify.config import VerifyConfig, config_from_mapping


def _load(path: str) -> dict[str, Any]:
    if not os.path.isfile(path):
        raise ValueError(f"--replay: no such file: {path}")
    expected = "expected a UTF-8 JSON counterexample {part, config, case} saved by `cavshield verify`"
    try:
        with open(path, encoding="utf-8") as handle:
            data = json.load(handle)
    except UnicodeDecodeError as error:
        raise ValueError(f"--replay: {path}: not a text file (byte {error.start} is not UTF-8); {expected}") from None
    except json.JSONDecodeError as error:
        raise ValueError(f"--replay: {path}: not valid JSON: {error}; {expected}") from None
    if not isinstance(data, dict):
        raise ValueError(f"--replay: {path}: holds a JSON {type(data).__name__}, not an object; {expected}")
    for key in ("part", "config", "case"):
        if key not in data:
            raise ValueError(f"--replay: {path}: missing key {key!r}")
    return data


def replay_grid(config: VerifyConfig, case: dict[str, Any]) -> bool:
    """Re-run one grid case; print the trajectory samples; return whether it still violates."""
    from cavshield.shield.actions import Behaviour
    from cavshield.shield.safe_distance import acceleration_envelope
    from cavshield.verify import adapter
    from cavshield.verify.grid import NeighbourProfile, exact_case_margin
    from cavshield.verify.kinematics import advance, advance_bang_bang, invariant_margin

    if case.get("delay") is not None:
        from cavshield.verify.delay_grid import replay_delay_case

        return replay_delay_case(config, case)
    if case.get("lane_change"):
        from cavshield.verify.lane_grid import replay_lane_case

        return replay_lane_case(config, case)
    params = config.shield
    gap, v_e, v_l = case["gap"], case["speed_ego"], case["speed_leader"]
    print(f"grid case ({case['check']}): gap {gap!r} m, v_e {v_e!r} m/s, v_l {v_l!r} m/s")
    if case["check"] == "envelope_nonempty":
        _, nonempty = acceleration_envelope(np.array(gap), np.array(v_e), np.array(v_l), params.response_time, params)
        slack = float(invariant_margin(gap, v_e, v_l, params))
        print(f"  invariant slack {slack:.6g} m, envelope non-empty: {bool(nonempty)}")
        return bool(slack > 0 and not nonempty)
    if case["desired_accel"] is None:
        behaviour, accel = int(Behaviour.ES), -params.brake_ego
        print(f"  emergency stop availability: braking at b_ego = {params.brake_ego} m/s^2")
    else:
        corners = {c.name: c for c in adapter.measurement_corners(config.bounds)}
        corner = corners.get(case.get("measurement", "exact"), next(iter(corners.values())))
        b, a = adapter.longitudinal_decision(
            np.array([gap]),
            np.array([v_e]),
            np.array([v_l]),
            np.array([case["desired_accel"]]),
            params,
            config.bounds,
            corner,
        )
        behaviour, accel = int(b[0]), float(a[0])
        print(
            f"  shield (measurement {corner.name}), desired {case['desired_accel']!r} m/s^2 -> "
            f"{Behaviour(behaviour).name} at {accel!r} m/s^2 (saved run: {case['behaviour']} at {case['accel']!r})"
        )
    if case["check"] == "total":
        valid = behaviour in (int(Behaviour.KL), int(Behaviour.ES)) and math.isfinite(accel)
        return not valid
    profile = NeighbourProfile(**case["neighbour"])
    print(
        f"  neighbour: {profile.name} ({profile.accel_first} m/s^2 until {profile.switch_time:g} s, then "
        f"{profile.accel_second} m/s^2)"
    )
    substeps = int(case.get("substeps", config.grid.substeps))
    print(f"  {'t [s]':>8} {'headway [m]':>14} {'headway - D_s [m]':>18}")
    for k in range(1, substeps + 1):
        t = params.control_period * k / substeps
        x_l, s_l = advance_bang_bang(v_l, profile.accel_first, profile.accel_second, profile.switch_time, t)
        x_e, s_e = advance(v_e, accel, t)
        headway = gap + float(x_l) - float(x_e)
        print(f"  {t:8.4f} {headway:14.9f} {headway - params.min_headway:18.9g}")
    slack = float(invariant_margin(gap + float(x_l) - float(x_e), float(s_e), float(s_l), params))
    print(f"  invariant slack at the period's end: {slack:.9g} m")
    exact_margin, _ = exact_case_margin(gap, v_e, v_l, accel, profile, params, substeps)
    out_of_range = behaviour != int(Behaviour.ES) and not (-params.brake_normal <= accel <= params.accel_max)
    if case["check"] == "emergency_chosen" and behaviour != int(Behaviour.ES):
        print("  the shield no longer chooses ES here")
    print(
        f"  exact margin: {float(exact_margin):.9g} m"
        + ("  (acceleration outside [-b_normal, a_max])" if out_of_range else "")
    )
    return bool(exact_margin <= 0 or out_of_range)


def replay_properties(config: VerifyConfig, case: dict[str, Any]) -> bool:
    """Re-run one closed-loop scenario; return whether the property still fails."""
    from cavshield.verify.closed_loop import Scenarios, run_closed_loop
    from cavshield.verify.properties import SUBSTEPS

    spec = case.get("spec", {})
    print(f"properties case: {json.dumps(spec, sort_keys=True)}")
    result = run_closed_loop(
        Scenarios.from_dicts([case["scenario"]]), config.shield, config.bounds, SUBSTEPS, stop_on_violation=True
    )
    margin = float(result.margin[0])
    print(
        f"  closed loop over {len(case['scenario']['leader_accel'])} steps (stops at the first violation): margin {margin:.9g} m at "
        f"step {int(result.step[0])}, smallest headway {float(result.min_headway[0]):.6g} m, "
        f"ES steps {int(result.emergency_steps[0])}"
    )
    return margin <= 0


def replay_proofs(config: VerifyConfig, case: dict[str, Any]) -> bool:
    """Re-check the side conditions and re-run the lemmas that failed; print their verdicts and models."""
    from cavshield.verify.config import side_condition_violations
    from cavshield.verify.proof_part import format_lemma_table, run_lemmas

    violations = side_condition_violations(config)
    for violation in violations:
        print(f"side condition violated: {violation}")
    failed = case.get("failed_lemmas") or []
    still = []
    if failed:
        rows = run_lemmas(config, quick=bool(case.get("quick")), lemmas=failed)
        rows = [row for row in rows if row["lemma"] in failed]
        print(format_lemma_table(rows))
        for row in rows:
            if not row["passed"]:
                still.append(row["lemma"])
                if row["counterexample"]:
                    print(f"  {row['lemma']} counterexample: {row['counterexample']}")
    return bool(violations) or bool(still)


def replay_falsify(config: VerifyConfig, case: dict[str, Any]) -> bool:
    """Re-run one falsification episode."""
    from cavshield.verify.falsify import replay_episode

    return replay_episode(config, case)


_REPLAYERS = {"grid": replay_grid, "properties": replay_properties, "proofs": replay_proofs, "falsify": replay_falsify}


def replay_file(path: str) -> int:
    """Replay the counterexample in ``path``; exit status 1 if the violation is reproduced, else 0."""
    data = _load(path)
    part = data["part"]
    if part not in _REPLAYERS:
        raise ValueError(f"--replay: {path}: unknown part {part!r} (known: {', '.join(_REPLAYERS)})")
    config = config_from_mapping(data["config"], source=path)
    reproduced = _REPLAYERS[part](config, data["case"])
    print(f"replay {part}: violation {'REPRODUCED' if reproduced else 'not reproduced'}")
    return 1 if reproduced else 0
