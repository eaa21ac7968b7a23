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
from cavshield.verify.config import CampaignTraffic, VerifyConfig
from cavshield.verify.fault_counts import add_step_counts
from cavshield.verify.parallel import run_units
from cavshield.verify.report import PartResult

#: Episodes per work unit (one simulator batch).
UNIT_EPISODES = 8

#: The counts the campaign reports (sums over all episodes); the first four must be 0 to pass (PASS_COUNTS).
COUNTS = (
    "cav_responsible_collisions",
    "cav_attributable_outside_invariant",
    "unsafe_actions",
    "attacker_packets_accepted",
    "insider_content_accepted",
    "collisions",
    "hdv_responsible_collisions",
    "outside_invariant",
    "outside_invariant_hdv_cut_in",
    "outside_invariant_start_state",
    "outside_invariant_revealed",
    "emergency_steps",
    "scripted_cut_ins",
    "scripted_brake_steps",
    "scripted_speed_up_steps",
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
    from cavshield.env.neighbours import find_neighbours
    from cavshield.env.safety.audit import audit_executed_actions
    from cavshield.env.safety.proven_shield import ShieldedHook
    from cavshield.env.safety.responsibility import CutInResponsibility
    from cavshield.env.scenarios.freeway import FreewayConfig, initial_state
    from cavshield.env.sensing.attacks import Attacker
    from cavshield.env.sensing.authentication import protect
    from cavshield.env.sensing.sensors import SensorConfig
    from cavshield.env.sensing.v2v import V2VChannel, V2VConfig
    from cavshield.env.simulator import step
    from cavshield.env.vehicles.cooperative import LeaderBroadcast
    from cavshield.env.vehicles.scripted import AdversarialDrivers

    params, bounds = config.shield, config.bounds
    sim = bounded_hdv_sim_config(config.shield, spec.n_lanes, cooperative=True)
    freeway = FreewayConfig(
        n_vehicles=spec.n_vehicles, cav_ratio=spec.cav_ratio, density=spec.density, n_lanes=spec.n_lanes, shield=params
    )
    seeds = np.random.SeedSequence(seed).spawn(4)
    rng = np.random.default_rng(seeds[0])
    state = initial_state(freeway, episodes, rng)
    proposal_rng = np.random.default_rng(seeds[1])
    n_cav = freeway.n_cav
    if spec.shielded:
        hook = ShieldedHook(params, bounds, sim_config=sim)
    else:
        from cavshield.env.safety.hook import Unshielded

        hook = Unshielded(brake_max=params.brake_ego, accel_max=params.accel_max)
    channel = V2VChannel(V2VConfig(authenticate=spec.authenticate), episodes, n_cav, backend="numpy")
    seed_of = [int(s.generate_state(1)[0]) for s in seeds[2:]]
    guard = protect(
        channel,
        params,
        SensorConfig(),
        sim.dt,
        attacker=Attacker(rate=spec.attack_rate, seed=seed_of[0]),
        verify=spec.authenticate,
    )
    drivers = AdversarialDrivers(state, spec.n_adversaries, seed=seed_of[1])
    neighbours = find_neighbours(state, spec.n_lanes)
    responsibility = CutInResponsibility.start(state, neighbours, params)
    channel.step(state, neighbours, rng)
    counts = dict.fromkeys(COUNTS, 0)
    in_contact = np.zeros(state.shape, dtype=bool)
    for _ in range(spec.steps):
        broadcast = LeaderBroadcast.from_channel(channel, sim.dt)
        proposed = proposal_rng.integers(0, 3, state.shape).astype(np.int64)
        new_state, info = step(
            state,
            proposed,
            sim,
            rng,
            hook,
            neighbours,
            broadcast=broadcast,
            scripted=drivers,
            responsibility=responsibility,
        )
        audit = audit_executed_actions(state, neighbours, info.shield_output, params, responsibility=responsibility)
        in_contact = add_step_counts(counts, audit, info, new_state, in_contact, n_cav)
        counts["cav_lane_changes"] += int(np.count_nonzero(info.lane_change_started[:, :n_cav]))
        state, neighbours, responsibility = new_state, info.neighbours_after, info.responsibility
        channel.step(state, neighbours, rng)
    counts["scripted_cut_ins"] = int(drivers.cut_ins.sum())
    counts["scripted_brake_steps"] = int(drivers.brake_steps.sum())
    counts["scripted_speed_up_steps"] = int(drivers.speed_up_steps.sum())
    outsider = ("forged", "replayed", "refreshed", "spoofed")  # what authentication must stop
    counts["attacker_packets_accepted"] = int(sum(guard.counts[f"accepted_{k}"] for k in outsider))
    counts["insider_content_accepted"] = int(
        sum(v for k, v in guard.counts.items() if k.startswith("accepted_") and k[len("accepted_") :] not in outsider)
    )
    for key, value in guard.counts.items():
        if key.startswith(("attack_", "rejected_", "accepted_")):
            counts[f"v2v_{key}"] = int(value)
    counts["v2v_messages_verified"] = int(guard.counts["verified"])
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
    sizes = [min(UNIT_EPISODES, n_episodes - i) for i in range(0, n_episodes, UNIT_EPISODES)]
    units = [(config, spec, size, _unit_seed(seed, u)) for u, size in enumerate(sizes)]
    outs = run_units(run_unit, units, workers, "cut-in campaign", unit_weights=sizes, progress=progress, unit="episode")
    totals: dict[str, int] = {}
    for out in outs:
        for key, value in out.items():
            totals[key] = totals.get(key, 0) + int(value)
    failing = {k: totals[k] for k in PASS_COUNTS if totals[k] > 0}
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
    width = max((len(k) for k in counts), default=0)
    lines = [f"cut-in campaign: {result.details.get('vehicle_steps', 0):,} vehicle-steps"]
    for key in list(COUNTS) + sorted(k for k in counts if k not in COUNTS):
        if key in counts:
            mark = " (must be 0)" if key in PASS_COUNTS else ""
            lines.append(f"  {key:<{width}}  {counts[key]:>8}{mark}")
    return "\n".join(lines)
