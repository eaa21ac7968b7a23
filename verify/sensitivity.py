"""Sensitivity of the guarantee to model error: actuation delay δ and own-state error, compensated or not.

Each cell of the table runs closed-loop episodes of the freeway scenario (3 lanes, scripted adversarial
HDVs: cut-ins into small gaps, brake-checks, brake-release, speeding up) with the world's error -- the
simulator's command pipeline of round(δ/dt) steps (:mod:`cavshield.env.vehicles.actuation`), the ego's own
speed and position measured within ±e_v, ±e_s (:class:`cavshield.env.safety.proven_shield.ShieldedHook`'s
``noise_bounds``) -- and the shield either told that error (``compensated``: ``actuation_delay = δ``,
``own_speed_error = e_v``, ``own_position_error = e_s``; Lemmas L14, L15) or not (the negative control:
δ = 0 and no own error in the shield). Every step is audited on the ground truth under the *world's*
model (:func:`cavshield.env.safety.audit.audit_executed_actions` with the world's δ, the RSS cut-in
responsibility threaded through, and each CAV's actuation pipeline as part of the true state):
``unsafe_actions`` counts commands the true-state check rejects, ``cav_responsible_collisions`` collisions
with a CAV responsible, ``cav_attributable_outside_invariant`` CAV-steps outside the invariant that no HDV's
cut-in, start state or reveal excuses (:data:`PASS_COUNTS`). The compensated column must be 0; the
uncompensated one shows that the check can fail. Every other fault type is counted too (:data:`COUNTS`).

:func:`run_delay_campaign` is the long run: δ = 0.3 s, own-speed error 0.5 m/s, own-position error 0.5 m,
perception error and V2V age of the configuration, compensation on, in batches of :data:`UNIT_EPISODES`.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from cavshield.env.simulator import bounded_hdv_sim_config
from cavshield.verify.campaign import (
    V2VWorld,
    add_scripted_counts,
    count_lines,
    run_campaign_steps,
    run_counted_units,
    start_batch,
)
from cavshield.verify.config import CampaignTraffic, VerifyConfig
from cavshield.verify.fault_counts import CAV_FAULT_COUNTS, OBSERVED_STEP_COUNTS
from cavshield.verify.report import PartResult

#: Episodes per work unit (one simulator batch).
UNIT_EPISODES = 16
#: Counts of every cell (sums over its episodes); the first two must be 0 where compensated.
COUNTS = (*CAV_FAULT_COUNTS, *OBSERVED_STEP_COUNTS, "cav_steps")
#: The counts that must be 0 where compensated.
PASS_COUNTS = COUNTS[:3]
#: The table's rows: (δ [s], e_v [m/s], e_s [m]) of the world.
CELLS = ((0.1, 0.0, 0.0), (0.3, 0.0, 0.0), (0.5, 0.0, 0.0), (0.0, 0.5, 0.0), (0.0, 0.0, 0.5), (0.3, 0.5, 0.5))
#: The long campaign's world error (δ [s], e_v [m/s], e_s [m]).
CAMPAIGN_CELL = (0.3, 0.5, 0.5)


@dataclasses.dataclass(frozen=True)
class SensitivitySpec(CampaignTraffic):
    """Traffic of a sensitivity episode (:class:`cavshield.verify.config.CampaignTraffic`)."""


def _params(config: VerifyConfig, delay: float, e_v: float, e_s: float, compensated: bool) -> tuple[Any, Any, Any]:
    """``(world params, shield params, shield bounds)``: the world's δ; the shield's δ and own-state bounds."""
    world = dataclasses.replace(config.shield, actuation_delay=delay)
    shield = world if compensated else dataclasses.replace(config.shield, actuation_delay=0.0)
    own = (e_v, e_s) if compensated else (0.0, 0.0)
    bounds = dataclasses.replace(config.bounds, own_speed_error=own[0], own_position_error=own[1])
    return world, shield, bounds


def run_unit(
    config: VerifyConfig,
    spec: SensitivitySpec,
    cell: tuple[float, float, float],
    compensated: bool,
    episodes: int,
    seed: int,
) -> dict[str, int]:
    """``episodes`` episodes of one cell as one simulator batch; the summed counts (:data:`COUNTS`; with a
    :class:`cavshield.verify.combined.CombinedSpec` the combined world and its counts)."""
    from cavshield.env.safety.proven_shield import ShieldedHook
    from cavshield.env.vehicles.scripted import AdversarialDrivers, AdversaryParams
    from cavshield.verify.combined import CombinedSpec

    combined = isinstance(spec, CombinedSpec)  # the combined campaign's world (cavshield.verify.combined)
    delay, e_v, e_s = cell
    world, shield, bounds = _params(config, delay, e_v, e_s, compensated)
    noise = dataclasses.replace(config.bounds, own_speed_error=e_v, own_position_error=e_s)
    if combined:
        from cavshield.verify.combined import adversary_params, sim_config, world_bounds

        noise = world_bounds(config, spec)
        own = (e_v, e_s) if compensated else (0.0, 0.0)
        bounds = dataclasses.replace(noise, own_speed_error=own[0], own_position_error=own[1])
    sim = dataclasses.replace(bounded_hdv_sim_config(world, spec.n_lanes, cooperative=True), actuation_delay=delay)
    if combined:
        sim = sim_config(sim, world, spec)
    batch = start_batch(spec, world, episodes, seed, 6 if combined else 4)
    seeds = batch.seeds
    noise_seed = int(seeds[2].generate_state(1)[0])
    hook = ShieldedHook(shield, bounds, mpc=False, noise_seed=noise_seed, noise_bounds=noise)
    if combined:
        from cavshield.verify.falsify import ExtremeErrors

        hook._rng = ExtremeErrors(noise_seed)  # every measurement error exactly at its bound (random sign)
    adversaries = adversary_params(world) if combined else AdversaryParams()
    drivers = AdversarialDrivers(
        batch.state, spec.n_adversaries, seed=int(seeds[3].generate_state(1)[0]), params=adversaries
    )
    n_cav = batch.n_cav
    counts = dict.fromkeys(COUNTS, 0)
    v2v = None
    if combined:
        from cavshield.verify.combined import COUNTS as COMBINED_COUNTS
        from cavshield.verify.combined import count_hdv_braking, v2v_config

        counts = dict.fromkeys(COMBINED_COUNTS, 0)
        v2v_seed = int(seeds[4].generate_state(1)[0])
        v2v = V2VWorld(
            v2v_config(spec, sim.dt), world, episodes, n_cav, sim.dt, spec.attack_rate, v2v_seed, count_due=True
        )

    def count_cav_steps(counts: dict[str, int], state: Any, info: Any) -> None:
        counts["cav_steps"] += int(np.count_nonzero((state.is_cav & state.valid)[:, :n_cav]))
        if combined:
            count_hdv_braking(counts, state, info, world)

    run_campaign_steps(
        batch, spec.steps, sim, world, hook, drivers, counts, v2v=v2v, actuation=True, count_step=count_cav_steps
    )
    if combined:
        add_scripted_counts(counts, drivers)
        counts.update(v2v.counts())
    return counts


def _unit_seed(seed: int, tag: int, unit: int) -> int:
    return int(np.random.SeedSequence([seed, 1914, tag, unit]).generate_state(1)[0])


def _run_cell(
    config, spec, cell, compensated, n_episodes, workers, seed, tag, progress, failing_units=None, failing_keys=()
) -> dict[str, int]:
    """The summed counts of ``n_episodes`` episodes in units of :data:`UNIT_EPISODES`; each unit with a count of
    ``failing_keys`` above 0 is appended to ``failing_units`` (when a list) with its index, episodes and seed:
    ``run_unit(config, spec, cell, compensated, episodes, seed)`` replays it."""
    label = f"δ={cell[0]} e_v={cell[1]} e_s={cell[2]} {'on' if compensated else 'off'}"
    totals, units, outs = run_counted_units(
        run_unit,
        (config, spec, cell, compensated),
        n_episodes,
        UNIT_EPISODES,
        lambda u: _unit_seed(seed, tag, u),
        workers,
        label,
        progress,
    )
    for u, out in enumerate(outs):
        failed = {k: int(out[k]) for k in failing_keys if out.get(k, 0) > 0}
        if failing_units is not None and failed:
            failing_units.append({"unit": u, "episodes": units[u][4], "seed": units[u][5], "counts": failed})
    return totals


def run_sensitivity(
    config: VerifyConfig,
    n_episodes: int,
    workers: int = 1,
    seed: int = 0,
    progress: bool = True,
    spec: SensitivitySpec = SensitivitySpec(),
    cells: tuple[tuple[float, float, float], ...] = CELLS,
) -> PartResult:
    """The table: every cell of ``cells`` with the compensation on and off, ``n_episodes`` each.

    ``violations`` sums the compensated cells' :data:`PASS_COUNTS` (unsafe actions, CAV-responsible collisions,
    CAV-attributable steps outside the invariant); the part also fails if no uncompensated cell shows a
    failure (the check must be able to fail).
    """
    if n_episodes < 1:
        raise ValueError(f"--sensitivity must be >= 1 episode per cell, got {n_episodes}")
    began = time.perf_counter()
    rows = []
    for tag, cell in enumerate(cells):
        row: dict[str, Any] = {"actuation_delay": cell[0], "own_speed_error": cell[1], "own_position_error": cell[2]}
        for compensated in (True, False):
            counts = _run_cell(config, spec, cell, compensated, n_episodes, workers, seed, tag, progress)
            row["on" if compensated else "off"] = counts
        rows.append(row)
    violations = sum(r["on"][k] for r in rows for k in PASS_COUNTS)
    off_fails = sum(r["off"][k] for r in rows for k in PASS_COUNTS)
    details: dict[str, Any] = {
        "episodes_per_cell": n_episodes,
        "vehicle_steps_per_cell": n_episodes * spec.steps * spec.n_vehicles,
        "episode": dataclasses.asdict(spec),
        "rows": rows,
        "uncompensated_failures": off_fails,
    }
    error = None if off_fails > 0 else "the uncompensated runs show no failure: the check did not show it can fail"
    seconds = time.perf_counter() - began
    return PartResult(
        "sensitivity", 2 * len(cells) * n_episodes, violations, float("nan"), seconds, details, None, error
    )


def run_delay_campaign(
    config: VerifyConfig,
    vehicle_steps: int,
    workers: int = 1,
    seed: int = 0,
    progress: bool = True,
    spec: SensitivitySpec = SensitivitySpec(),
) -> PartResult:
    """At least ``vehicle_steps`` vehicle-steps at :data:`CAMPAIGN_CELL`, compensation on (module docstring)."""
    if vehicle_steps < 1:
        raise ValueError(f"--delay-campaign must be >= 1 vehicle-step, got {vehicle_steps}")
    per_episode = spec.steps * spec.n_vehicles
    n_episodes = -(-vehicle_steps // per_episode)
    began = time.perf_counter()
    counts = _run_cell(config, spec, CAMPAIGN_CELL, True, n_episodes, workers, seed, 99, progress)
    seconds = time.perf_counter() - began
    details = {
        "cell": dict(zip(("actuation_delay", "own_speed_error", "own_position_error"), CAMPAIGN_CELL)),
        "episodes": n_episodes,
        "vehicle_steps": n_episodes * per_episode,
        "counts": counts,
        "wall_seconds": seconds,
        "workers": workers,
    }
    violations = sum(counts[k] for k in PASS_COUNTS)
    return PartResult("delay-campaign", n_episodes, violations, float("nan"), seconds, details, None)


def format_table(result: PartResult) -> str:
    """The sensitivity table: per cell, with compensation on and off, unsafe actions / CAV-responsible collisions /
    CAV-attributable steps outside the invariant / ES share of CAV-steps."""
    lines = [
        f"sensitivity ({result.details['vehicle_steps_per_cell']:,} vehicle-steps per cell and column; unsafe "
        "actions / CAV-responsible collisions / CAV-attributable steps outside the invariant / ES share of CAV-steps)",
        f"  {'δ [s]':>6} {'e_v [m/s]':>9} {'e_s [m]':>7} | {'compensated':>30} | {'not compensated':>30}",
    ]
    for row in result.details["rows"]:
        cols = []
        for key in ("on", "off"):
            c = row[key]
            share = c["emergency_steps"] / max(c["cav_steps"], 1)
            cols.append(
                f"{c['unsafe_actions']:>6} / {c['cav_responsible_collisions']:>3} / "
                f"{c['cav_attributable_outside_invariant']:>5} / {100 * share:5.1f} %"
            )
        lines.append(
            f"  {row['actuation_delay']:>6} {row['own_speed_error']:>9} {row['own_position_error']:>7} | "
            f"{cols[0]:>30} | {cols[1]:>30}"
        )
    return "\n".join(lines)


def format_counts(result: PartResult) -> str:
    """The delay campaign's fault types and counts, one per line (:data:`PASS_COUNTS` must be 0)."""
    d = result.details
    lines = [
        f"delay campaign: {d['vehicle_steps']:,} vehicle-steps at {d['cell']}, {d['wall_seconds']:.1f} s wall "
        f"({d['workers']} workers)"
    ]
    return "\n".join(lines + count_lines({k: d["counts"][k] for k in COUNTS}, COUNTS, PASS_COUNTS, ">10,"))
