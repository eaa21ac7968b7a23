"""The closed loop of the freeway campaigns (cut-in, sensitivity / delay, combined): one loop, their V2V, their sums.

:func:`start_batch` draws the initial states of ``B`` episodes of the freeway ring; :func:`run_campaign_steps`
steps them together for ``n_steps`` control periods ε (simulator ``dt``), the CAVs (slots ``0 .. C-1``)
under the campaign's hook (the proven shield, or a negative control) among scripted adversarial HDVs.
Before the first step the neighbour table and the RSS cut-in responsibility of the initial state are found, the CAVs' actuation
pipeline (when the world has one) starts holding each CAV's current acceleration (at most a_max), and the
V2V channel (when there is one) takes the initial broadcast. Each control step then:

1. every vehicle slot gets a behaviour proposal drawn uniformly from A = {KL, CL, CR} (the HDVs' are ignored);
2. :func:`cavshield.env.simulator.step` advances the world with the shield hook on the CAVs, the scripted
   drivers, the responsibility threaded through, the leaders' V2V accelerations the CAVs hold (None without
   V2V) and the actuation pipeline (None: commands act at once);
3. what every CAV executed is re-checked on the true state before the step
   (:func:`cavshield.env.safety.audit.audit_executed_actions` under the *world's* shield parameters, with the
   responsibility and the pipeline's pending commands as part of the true state);
4. the step's fault counts (:func:`cavshield.verify.fault_counts.add_step_counts`) and the campaign's own
   per-step counters (``count_step``) are added;
5. state, neighbours, responsibility and pipeline move on, and the V2V channel broadcasts the new state
   (loss, latency, attacker, authentication).

:class:`V2VWorld` is the campaigns' V2V: a channel, the authentication layer (Ed25519, replay window,
plausibility against the shield's bounds) and an attacker on a fraction of the links; :meth:`V2VWorld.counts`
splits the attacker's accepted packets into those authentication must stop (:data:`OUTSIDER_KINDS`) and
an insider's authentic content, and lists every attack / rejection / acceptance counter.

:func:`run_counted_units` runs a campaign in work units of a fixed number of episodes and sums their
counts; :func:`count_lines` prints them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from cavshield.env.sensing.authentication import AuthenticationLayer
from cavshield.verify.config import CampaignTraffic
from cavshield.verify.fault_counts import add_step_counts
from cavshield.verify.parallel import run_units

#: Attacker packet kinds authentication must stop (an insider's authentic lie is counted apart).
OUTSIDER_KINDS = ("forged", "replayed", "refreshed", "spoofed")
#: The attacker's packets accepted: the kinds authentication must stop, and an insider's authentic content.
V2V_ATTACK_COUNTS = ("attacker_packets_accepted", "insider_content_accepted")
#: The scripted drivers' counters, summed over the episodes by :func:`add_scripted_counts`.
SCRIPTED_COUNTS = ("scripted_cut_ins", "scripted_brake_steps", "scripted_speed_up_steps")
#: Behaviour proposals are drawn uniformly from the codes 0 .. N_PROPOSALS - 1 (KL, CL, CR).
N_PROPOSALS = 3


class CountingLayer(AuthenticationLayer):
    """The authentication layer that also counts the genuine packets due on the links and those lost."""

    def filter(self, channel, state, neighbours, sender, success, rows):  # noqa: D102 (the layer's filter)
        sent = channel.tick - channel.config.latency_steps
        due = (sender >= 0) & (sent >= channel.episode_start)[:, None, None]
        if rows is not None:
            due &= np.asarray(rows, dtype=bool)[:, None, None]
        self.counts["packets_due"] = self.counts.get("packets_due", 0) + int(np.count_nonzero(due))
        self.counts["packets_lost"] = self.counts.get("packets_lost", 0) + int(np.count_nonzero(due & ~success))
        return super().filter(channel, state, neighbours, sender, success, rows)


class V2VWorld:
    """A campaign's V2V (module docstring): ``config``'s channel (latency, loss, authentication) among
    ``n_cav`` CAVs in each of ``n_episodes`` episodes, plausibility bounds from the shield parameters
    ``params``, an attacker on ``attack_rate`` of the links per step (seeded by ``seed``); ``count_due``: the
    genuine packets due and lost are counted too (:class:`CountingLayer`). ``dt`` [s] is the control period."""

    def __init__(
        self,
        config: Any,
        params: Any,
        n_episodes: int,
        n_cav: int,
        dt: float,
        attack_rate: float,
        seed: int,
        *,
        count_due: bool = False,
    ) -> None:
        from cavshield.env.sensing.attacks import Attacker
        from cavshield.env.sensing.plausibility import PlausibilityBounds
        from cavshield.env.sensing.sensors import SensorConfig
        from cavshield.env.sensing.v2v import V2VChannel

        self.dt = dt
        self.count_due = count_due
        self.channel = V2VChannel(config, n_episodes, n_cav, backend="numpy")
        self.guard = (CountingLayer if count_due else AuthenticationLayer)(
            self.channel,
            PlausibilityBounds.from_shield(params, SensorConfig()),
            dt,
            verify=config.authenticate,
            attacker=Attacker(rate=attack_rate, seed=seed),
        )

    def broadcast(self) -> Any:
        """What the CAVs hold now (:class:`cavshield.env.vehicles.cooperative.LeaderBroadcast`)."""
        from cavshield.env.vehicles.cooperative import LeaderBroadcast

        return LeaderBroadcast.from_channel(self.channel, self.dt)

    def step(self, state: Any, neighbours: Any, rng: np.random.Generator) -> None:
        """Advance the channel to ``state`` (broadcast, loss, attacker, authentication)."""
        self.channel.step(state, neighbours, rng)

    def counts(self) -> dict[str, int]:
        """``attacker_packets_accepted`` (kinds of :data:`OUTSIDER_KINDS`), ``insider_content_accepted`` (the
        other kinds), ``v2v_packets_due`` / ``v2v_packets_lost`` (with ``count_due``), every attack, rejection
        and acceptance counter as ``v2v_<counter>``, and ``v2v_messages_verified``."""
        c = self.guard.counts
        accepted = {k[len("accepted_") :]: v for k, v in c.items() if k.startswith("accepted_")}
        out = {
            "attacker_packets_accepted": int(sum(c[f"accepted_{k}"] for k in OUTSIDER_KINDS)),
            "insider_content_accepted": int(sum(v for k, v in accepted.items() if k not in OUTSIDER_KINDS)),
        }
        if self.count_due:
            out["v2v_packets_due"] = int(c.get("packets_due", 0))
            out["v2v_packets_lost"] = int(c.get("packets_lost", 0))
        for key, value in c.items():
            if key.startswith(("attack_", "rejected_", "accepted_")):
                out[f"v2v_{key}"] = int(value)
        out["v2v_messages_verified"] = int(c["verified"])
        return out


@dataclasses.dataclass(frozen=True)
class Batch:
    """``B`` episodes of a campaign at their start (:func:`start_batch`)."""

    state: Any
    """The initial :class:`cavshield.env.state.TrafficState` ``(B, N)`` of the freeway ring."""
    n_cav: int
    """C, the CAVs (slots ``0 .. C-1``)."""
    rng: np.random.Generator
    """The simulator's generator (initial state, hard braking, V2V loss)."""
    proposal_rng: np.random.Generator
    """The generator of the behaviour proposals."""
    seeds: list[np.random.SeedSequence]
    """The run's seed sequences: ``[0]`` seeds ``rng``, ``[1]`` ``proposal_rng``, the rest the campaign's own."""


def start_batch(traffic: CampaignTraffic, params: Any, episodes: int, seed: int, n_seeds: int) -> Batch:
    """``episodes`` episodes of ``traffic`` on the freeway ring (:mod:`cavshield.env.scenarios.freeway`) of a
    world with the shield parameters ``params``; ``seed`` spawns ``n_seeds`` (>= 2) seed sequences."""
    from cavshield.env.scenarios.freeway import FreewayConfig, initial_state

    freeway = FreewayConfig(
        n_vehicles=traffic.n_vehicles,
        cav_ratio=traffic.cav_ratio,
        density=traffic.density,
        n_lanes=traffic.n_lanes,
        shield=params,
    )
    seeds = np.random.SeedSequence(seed).spawn(n_seeds)
    rng = np.random.default_rng(seeds[0])
    state = initial_state(freeway, episodes, rng)
    return Batch(state, freeway.n_cav, rng, np.random.default_rng(seeds[1]), seeds)


def run_campaign_steps(
    batch: Batch,
    n_steps: int,
    sim: Any,
    params: Any,
    hook: Any,
    drivers: Any,
    counts: dict[str, int],
    *,
    v2v: V2VWorld | None = None,
    actuation: bool = False,
    count_step: Callable[[dict[str, int], Any, Any], None] | None = None,
) -> None:
    """Run the closed loop (module docstring) from ``batch`` for ``n_steps`` control steps, adding every step's
    counts to ``counts``.

    Args:
        batch: the episodes at their start and the random streams (:func:`start_batch`).
        n_steps: control steps.
        sim: the world's :class:`cavshield.env.simulator.SimConfig`.
        params: the world's :class:`cavshield.shield.params.ShieldParams` (responsibility, audit, a_max).
        hook: the shield hook on the CAVs.
        drivers: the scripted adversarial drivers (:class:`cavshield.env.vehicles.scripted.AdversarialDrivers`).
        counts: the sums, holding every key of :data:`cavshield.verify.fault_counts.STEP_COUNTS`.
        v2v: the V2V, or None (no broadcast: the cooperative law follows with its own sensors).
        actuation: the CAVs act through a command pipeline of ``sim.actuation_delay_steps`` steps.
        count_step: called as ``count_step(counts, state_before, info)`` after each step's fault counts.
    """
    from cavshield.env.neighbours import find_neighbours
    from cavshield.env.safety.audit import audit_executed_actions
    from cavshield.env.safety.responsibility import CutInResponsibility
    from cavshield.env.simulator import step
    from cavshield.env.vehicles.actuation import ActuationPipeline

    state, n_cav, rng, proposal_rng = batch.state, batch.n_cav, batch.rng, batch.proposal_rng
    neighbours = find_neighbours(state, sim.n_lanes)
    responsibility = CutInResponsibility.start(state, neighbours, params)
    pipeline = None
    if actuation:
        pipeline = ActuationPipeline.initial(np.minimum(state.accel, params.accel_max), sim.actuation_delay_steps)
    if v2v is not None:
        v2v.step(state, neighbours, rng)
    in_contact = np.zeros(state.shape, dtype=bool)
    for _ in range(n_steps):
        proposed = proposal_rng.integers(0, N_PROPOSALS, state.shape).astype(np.int64)
        new_state, info = step(
            state,
            proposed,
            sim,
            rng,
            hook,
            neighbours,
            broadcast=None if v2v is None else v2v.broadcast(),
            scripted=drivers,
            responsibility=responsibility,
            actuation=pipeline,
        )
        pending = None if pipeline is None else pipeline.pending
        audit = audit_executed_actions(
            state, neighbours, info.shield_output, params, responsibility=responsibility, pending=pending
        )
        in_contact = add_step_counts(counts, audit, info, new_state, in_contact, n_cav)
        if count_step is not None:
            count_step(counts, state, info)
        state, neighbours, responsibility = new_state, info.neighbours_after, info.responsibility
        pipeline = info.actuation
        if v2v is not None:
            v2v.step(state, neighbours, rng)


def add_scripted_counts(counts: dict[str, int], drivers: Any) -> None:
    """Set :data:`SCRIPTED_COUNTS` from the scripted drivers' counters, summed over every episode."""
    counts["scripted_cut_ins"] = int(drivers.cut_ins.sum())
    counts["scripted_brake_steps"] = int(drivers.brake_steps.sum())
    counts["scripted_speed_up_steps"] = int(drivers.speed_up_steps.sum())


def run_counted_units(
    run_unit: Callable[..., dict[str, int]],
    head: tuple,
    n_episodes: int,
    unit_episodes: int,
    unit_seed: Callable[[int], int],
    workers: int,
    label: str,
    progress: bool,
) -> tuple[dict[str, int], list[tuple], list[dict[str, int]]]:
    """``n_episodes`` episodes in units of at most ``unit_episodes``: unit ``u`` of ``size`` episodes is
    ``run_unit(*head, size, unit_seed(u))``, run over ``workers`` (:func:`cavshield.verify.parallel.run_units`).

    Returns:
        ``(totals, units, outs)``: the counts summed over the units, each unit's arguments, each unit's counts.
    """
    sizes = [min(unit_episodes, n_episodes - i) for i in range(0, n_episodes, unit_episodes)]
    units = [(*head, size, unit_seed(u)) for u, size in enumerate(sizes)]
    outs = run_units(run_unit, units, workers, label, unit_weights=sizes, progress=progress, unit="episode")
    totals: dict[str, int] = {}
    for out in outs:
        for key, value in out.items():
            totals[key] = totals.get(key, 0) + int(value)
    return totals, units, outs


def failing_counts(counts: dict[str, int], pass_counts: Sequence[str]) -> dict[str, int]:
    """The counts of ``pass_counts`` above 0 (those that fail a campaign)."""
    return {k: counts[k] for k in pass_counts if counts[k] > 0}


def count_lines(counts: dict[str, int], order: Sequence[str], pass_counts: Sequence[str], number: str) -> list[str]:
    """One line per count: those of ``order`` first, then the others sorted, each ``number``-formatted
    (e.g. ``">12,"``); a count of ``pass_counts`` is marked ``(must be 0)``."""
    keys = [k for k in list(order) + sorted(k for k in counts if k not in order) if k in counts]
    width = max((len(k) for k in keys), default=0)
    return [f"  {k:<{width}}  {counts[k]:{number}}{' (must be 0)' if k in pass_counts else ''}" for k in keys]
