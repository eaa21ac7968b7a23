"""The multi-lane cut-in campaign: scripted adversarial HDVs and V2V attackers against shielded, cooperative CAVs.

Each episode is the freeway scenario (:mod:`cavshield.env.scenarios.freeway`, 3 lanes) stepped by the env
simulator (:func:`cavshield.env.simulator.step`) with

* the proven shield (:class:`cavshield.env.safety.proven_shield.ShieldedHook`) on every CAV, the CAVs
  proposing uniformly random behaviour actions and following with the cooperative law (V2V feed-forward);
* scripted HDVs (:class:`cavshield.env.vehicles.scripted.AdversarialDrivers` through the simulator's
  ``scripted`` hook): cut-ins into the smallest gap ahead of a CAV, brake-checks after the cut-in,
  brake-release cycles, speeding up into closing gaps;
* a V2V attacker (:class:`cavshield.env.sensing.authentication.Attacker`) putting forged, replayed,
  refreshed, spoofed and implausible packets on the CAVs' links, against the authentication layer
  (``authenticate=False`` is the negative control: unsigned messages trusted);
* RSS cut-in responsibility (:class:`cavshield.env.safety.responsibility.CutInResponsibility`) threaded
  through the steps: collisions are attributed and invariant violations audited with it.

Reported per campaign, every fault type with its count (:data:`COUNTS`). The campaign passes iff there
are 0 collisions with a CAV responsible, 0 CAV-steps outside the invariant attributable to a CAV, 0
unsafe actions (the ground-truth audit) and 0 forged, replayed, refreshed or spoofed packets accepted
by a receiver (what authentication must stop). Implausible content signed with a compromised sender's
own key is rejected where the receiver can contradict it (own detection, the sender's previous
message); what it cannot contradict (a first message from beyond sensor range) is accepted and listed
as ``insider_content_accepted``, not a failure: no check can reject an authentic lie it cannot measure. Episodes run in
units of :data:`UNIT_EPISODES` with seeds derived from (seed, unit): results are identical for any
``workers``.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from cavshield.env.simulator import bounded_hdv_sim_config
from cavshield.verify.campaign import (
    SCRIPTED_COUNTS,
    V2V_ATTACK_COUNTS,
    V2VWorld,
    add_scripted_counts,
    count_lines,
    failing_counts,
    run_campaign_steps,
    run_counted_units,
    start_batch,
)
from cavshield.verify.config import CampaignTraffic, VerifyConfig
from cavshield.verify.fault_counts import OBSERVED_STEP_COUNTS
from cavshield.verify.report import PartResult

#: Episodes per work unit (one simulator batch).
UNIT_EPISODES = 8

#: The counts the campaign reports (sums over all episodes); the first four must be 0 to pass (PASS_COUNTS).
COUNTS = (
    "cav_responsible_collisions",
    "cav_attributable_outside_invariant",
    "unsafe_actions",
    *V2V_ATTACK_COUNTS,
    *OBSERVED_STEP_COUNTS,
    *SCRIPTED_COUNTS,
    "cav_lane_changes",
)
#: The counts that must be 0.
PASS_COUNTS = COUNTS[:4]


@dataclasses.dataclass(frozen=True)
class CutInSpec(CampaignTraffic):
    """The traffic (:class:`cavshield.verify.config.CampaignTraffic`) and adversaries of a cut-in episode."""

    attack_rate: float = 0.2
    """Probability per V2V link and step of an attacker's packet."""
    authenticate: bool = True
    """Authenticated V2V (False: the negative control, unsigned messages trusted)."""
    shielded: bool = True
    """The proven shield on every CAV (False: the unshielded negative control, physical clipping only)."""


def run_unit(config: VerifyConfig, spec: CutInSpec, episodes: int, seed: int) -> dict[str, int]:
    """Run ``episodes`` cut-in episodes as one simulator batch; the summed counts (:data:`COUNTS`)."""
    from cavshield.env.safety.proven_shield import ShieldedHook
    from cavshield.env.sensing.v2v import V2VConfig
    from cavshield.env.vehicles.scripted import AdversarialDrivers

    params, bounds = config.shield, config.bounds
    sim = bounded_hdv_sim_config(config.shield, spec.n_lanes, cooperative=True)
    batch = start_batch(spec, params, episodes, seed, 4)
    n_cav = batch.n_cav
    if spec.shielded:
        hook = ShieldedHook(params, bounds, sim_config=sim)
    else:
        from cavshield.env.safety.hook import Unshielded

        hook = Unshielded(brake_max=params.brake_ego, accel_max=params.accel_max)
    seed_of = [int(s.generate_state(1)[0]) for s in batch.seeds[2:]]
    v2v = V2VWorld(
        V2VConfig(authenticate=spec.authenticate), params, episodes, n_cav, sim.dt, spec.attack_rate, seed_of[0]
    )
    drivers = AdversarialDrivers(batch.state, spec.n_adversaries, seed=seed_of[1])
    counts = dict.fromkeys(COUNTS, 0)

    def count_lane_changes(counts: dict[str, int], _state: Any, info: Any) -> None:
        counts["cav_lane_changes"] += int(np.count_nonzero(info.lane_change_started[:, :n_cav]))

    run_campaign_steps(batch, spec.steps, sim, params, hook, drivers, counts, v2v=v2v, count_step=count_lane_changes)
    add_scripted_counts(counts, drivers)
    counts.update(v2v.counts())
    return counts


def _unit_seed(seed: int, unit: int) -> int:
    return int(np.random.SeedSequence([seed, 19, unit]).generate_state(1)[0])


def run_cut_in(
    config: VerifyConfig,
    n_episodes: int,
    workers: int = 1,
    seed: int = 0,
    progress: bool = True,
    spec: CutInSpec = CutInSpec(),
) -> PartResult:
    """The campaign of ``n_episodes`` episodes (module docstring); one case per episode, ``violations`` the sum
    of the :data:`PASS_COUNTS`, ``details["counts"]`` every count."""
    if n_episodes < 1:
        raise ValueError(f"run_cut_in: n_episodes must be >= 1, got {n_episodes}")
    began = time.perf_counter()
    head = (config, spec)
    totals, _, _ = run_counted_units(
        run_unit, head, n_episodes, UNIT_EPISODES, lambda u: _unit_seed(seed, u), workers, "cut-in campaign", progress
    )
    failing = failing_counts(totals, PASS_COUNTS)
    details: dict[str, Any] = {
        "episodes": n_episodes,
        "vehicle_steps": n_episodes * spec.steps * spec.n_vehicles,
        "episode": dataclasses.asdict(spec),
        "counts": totals,
        "failing": failing,
    }
    if failing:
        details["counterexample_summary"] = "cut-in campaign: " + ", ".join(f"{k} {v}" for k, v in failing.items())
    return PartResult(
        "cut-in", n_episodes, sum(failing.values()), float("nan"), time.perf_counter() - began, details, None
    )


def format_counts(result: PartResult) -> str:
    """The campaign's fault types and counts, one per line (the first four must be 0)."""
    counts = result.details.get("counts", {})
    lines = [f"cut-in campaign: {result.details.get('vehicle_steps', 0):,} vehicle-steps"]
    return "\n".join(lines + count_lines(counts, COUNTS, PASS_COUNTS, ">8"))
