"""The combined robustness campaign: every model error and attacker of the robustness issue in one world.

`cavshield verify --combined-campaign [VEHICLE_STEPS]`. The closed loop, traffic and fault counting are the
sensitivity campaign's (:func:`cavshield.verify.sensitivity.run_unit`: freeway ring, 3 lanes, half CAVs
proposing random actions with the cooperative law and the proven shield, RSS cut-in responsibility threaded,
the ground-truth audit with each CAV's actuation pipeline); :class:`CombinedSpec` adds, all at once:

* **actuation delay** δ = 0.3 s (the simulator's command pipeline of δ/ε steps);
* **own-state error**: the ego's own speed measured ±0.5 m/s off, its own position ±0.5 m off;
* **perception error at its bounds**: every measured gap / speed of a neighbour off by exactly ± the bound
  (:class:`cavshield.verify.falsify.ExtremeErrors`: random sign, magnitude = bound), the bounds being the
  larger of the configuration's and :attr:`CombinedSpec.perception_position_error` /
  :attr:`~CombinedSpec.perception_speed_error` (0.5 m, 0.5 m/s); the own-state errors are at their bounds too;
* **V2V** with packet loss 50 % and latency 1 s (10 steps; messages older than 2 s dropped), authenticated
  (:mod:`cavshield.env.sensing.authentication`: Ed25519, replay window, plausibility checks), the received
  leader accelerations feeding the cooperative law;
* **an attacker** on 20 % of the V2V links per step: forged "road clear" reports under a self-made
  certificate, verbatim replays of 0.5 s old authentic packets (stale commitments), refreshed replays,
  spoofed vehicle ids under an insider's key, and implausible content (speed jumps, shifted positions) under
  a compromised sender's own key;
* **HDV braking up to b_other**: the HDVs' physical braking limit is b_other, scripted brake-checks brake at
  up to b_other, and every non-scripted HDV has hard-braking events at b_other (rate 0.05 /s, mean 2 s);
* **scripted cut-ins** (:class:`cavshield.env.vehicles.scripted.AdversarialDrivers`): cut-ins into the
  smallest gap ahead of a CAV, brake-checks, brake-release, speeding up into closing gaps.

The shield is told δ, the own-state bounds, the perception bounds and the configuration's V2V age
(Lemmas L14, L15). It reads no V2V content itself: the channel carries no declared braking bounds here, and
with a 1 s latency none would be fresh enough (``declared_brake_max_age``), so every leader is bounded by
b_other; the messages reach the cooperative feed-forward and the observation.

Reported: every fault type with its count (:data:`COUNTS`, then the V2V counters: packets due and lost,
attacker packets per kind, rejections per reason, packets accepted per kind). PASS iff :data:`PASS_COUNTS`
are all 0: unsafe actions (ground-truth audit), CAV-responsible collisions, CAV-attributable steps outside
the invariant, and attacker packets that authentication must stop (forged / replayed / refreshed / spoofed)
accepted. Negative controls (planted bugs the tests require to fail): ``compensated=False`` (the shield told
δ = 0 and no own-state error) and ``authenticate=False`` (unsigned messages trusted).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from cavshield.env.sensing.authentication import AuthenticationLayer
from cavshield.verify.config import VerifyConfig
from cavshield.verify.report import PartResult
from cavshield.verify.sensitivity import CAMPAIGN_CELL, SensitivitySpec

#: The counts of the campaign (sums over its episodes) before the V2V counters; the first four must be 0.
COUNTS = (
    "unsafe_actions",
    "cav_responsible_collisions",
    "cav_attributable_outside_invariant",
    "attacker_packets_accepted",
    "insider_content_accepted",
    "collisions",
    "hdv_responsible_collisions",
    "outside_invariant",
    "outside_invariant_hdv_cut_in",
    "outside_invariant_start_state",
    "outside_invariant_revealed",
    "emergency_steps",
    "cav_steps",
    "scripted_cut_ins",
    "scripted_brake_steps",
    "scripted_speed_up_steps",
    "hdv_hard_brake_steps",
    "hdv_steps_braking_at_b_other",
    "v2v_packets_due",
    "v2v_packets_lost",
    "v2v_messages_verified",
)
#: The counts that must be 0.
PASS_COUNTS = COUNTS[:4]
#: Attacker packet kinds authentication must stop (an insider's authentic lie is counted apart).
OUTSIDER_KINDS = ("forged", "replayed", "refreshed", "spoofed")


@dataclasses.dataclass(frozen=True)
class CombinedSpec(SensitivitySpec):
    """The combined campaign's world (module docstring) on the sensitivity traffic."""

    cell: tuple[float, float, float] = CAMPAIGN_CELL
    """(δ [s], own-speed error [m/s], own-position error [m]) of the world."""
    perception_position_error: float = 0.5  # [m]
    """Smallest perception gap error bound of the world (the configuration's, if larger, wins)."""
    perception_speed_error: float = 0.5  # [m/s]
    """Smallest perception speed error bound of the world (the configuration's, if larger, wins)."""
    loss_prob: float = 0.5
    """V2V packet loss per link and step."""
    latency: float = 1.0  # [s]
    """V2V latency (a whole number of control periods)."""
    max_age: float = 2.0  # [s]
    """Messages older than this are dropped (>= latency)."""
    attack_rate: float = 0.2
    """Probability per V2V link and step of an attacker's packet."""
    hard_brake_rate: float = 0.05  # [1/s]
    """Rate of the non-scripted HDVs' hard-braking events at b_other."""
    authenticate: bool = True
    """Authenticated V2V (False: the negative control, unsigned messages trusted)."""
    compensated: bool = True
    """The shield told δ and its own-state error (False: the negative control, told δ = 0 and no own error)."""

    def __post_init__(self) -> None:
        for name in ("perception_position_error", "perception_speed_error", "hard_brake_rate"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"CombinedSpec.{name} must be finite and >= 0, got {value!r}")
        if not 0.0 <= self.loss_prob < 1.0:
            raise ValueError(f"CombinedSpec.loss_prob must be in [0, 1), got {self.loss_prob!r}")
        if not 0.0 <= self.attack_rate <= 1.0:
            raise ValueError(f"CombinedSpec.attack_rate must be in [0, 1], got {self.attack_rate!r}")
        if not (np.isfinite(self.latency) and 0 <= self.latency <= self.max_age):
            raise ValueError(f"CombinedSpec.latency must be in [0, max_age], got {self.latency!r}")


def world_bounds(config: VerifyConfig, spec: CombinedSpec) -> Any:
    """The world's perception bounds: the larger of the configuration's and the spec's (own errors: the cell)."""
    bounds = config.bounds
    return dataclasses.replace(
        bounds,
        position_error=max(bounds.position_error, spec.perception_position_error),
        speed_error=max(bounds.speed_error, spec.perception_speed_error),
        own_speed_error=spec.cell[1],
        own_position_error=spec.cell[2],
    )


def sim_config(sim: Any, world: Any, spec: CombinedSpec) -> Any:
    """``sim`` with HDV braking up to b_other: the physical limit, the hard-braking events and their rate."""
    idm = dataclasses.replace(sim.idm, accel_limit=world.brake_other)
    return dataclasses.replace(sim, idm=idm, hard_brake_rate=spec.hard_brake_rate, hard_brake_decel=world.brake_other)


def adversary_params(world: Any) -> Any:
    """Scripted drivers whose brake-checks brake at up to b_other."""
    from cavshield.env.vehicles.scripted import AdversaryParams

    default = AdversaryParams()
    return dataclasses.replace(default, brake=(min(default.brake[0], world.brake_other), world.brake_other))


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
    """The campaign's V2V: channel (loss, latency), authentication layer and attacker, stepped with the state."""

    def __init__(
        self,
        spec: CombinedSpec,
        world: Any,
        state: Any,
        neighbours: Any,
        n_cav: int,
        dt: float,
        seed: int,
        rng: np.random.Generator,
    ) -> None:
        from cavshield.env.sensing.attacks import Attacker
        from cavshield.env.sensing.plausibility import PlausibilityBounds
        from cavshield.env.sensing.sensors import SensorConfig
        from cavshield.env.sensing.v2v import V2VChannel, V2VConfig

        latency = int(round(spec.latency / dt))
        max_age = int(round(spec.max_age / dt))
        if abs(latency * dt - spec.latency) > 1e-9 or abs(max_age * dt - spec.max_age) > 1e-9:
            raise ValueError(f"CombinedSpec.latency / max_age must be multiples of the control period {dt} s")
        config = V2VConfig(
            latency_steps=latency, max_age_steps=max_age, loss_prob=spec.loss_prob, authenticate=spec.authenticate
        )
        self.dt = dt
        self.channel = V2VChannel(config, state.shape[0], n_cav, backend="numpy")
        self.guard = CountingLayer(
            self.channel,
            PlausibilityBounds.from_shield(world, SensorConfig()),
            dt,
            verify=spec.authenticate,
            attacker=Attacker(rate=spec.attack_rate, seed=seed),
        )
        self.channel.step(state, neighbours, rng)

    def broadcast(self) -> Any:
        """What the CAVs hold now (:class:`cavshield.env.vehicles.cooperative.LeaderBroadcast`)."""
        from cavshield.env.vehicles.cooperative import LeaderBroadcast

        return LeaderBroadcast.from_channel(self.channel, self.dt)

    def step(self, state: Any, neighbours: Any, rng: np.random.Generator) -> None:
        """Advance the channel to ``state`` (broadcast, loss, attacker, authentication)."""
        self.channel.step(state, neighbours, rng)

    def counts(self) -> dict[str, int]:
        """The V2V counters (module docstring)."""
        c = self.guard.counts
        out = {
            "attacker_packets_accepted": int(sum(c[f"accepted_{k}"] for k in OUTSIDER_KINDS)),
            "insider_content_accepted": int(
                sum(
                    v for k, v in c.items() if k.startswith("accepted_") and k[len("accepted_") :] not in OUTSIDER_KINDS
                )
            ),
            "v2v_packets_due": int(c.get("packets_due", 0)),
            "v2v_packets_lost": int(c.get("packets_lost", 0)),
            "v2v_messages_verified": int(c["verified"]),
        }
        for key, value in c.items():
            if key.startswith(("attack_", "rejected_", "accepted_")):
                out[f"v2v_{key}"] = int(value)
        return out


def run_combined_campaign(
    config: VerifyConfig,
    vehicle_steps: int,
    workers: int = 1,
    seed: int = 0,
    progress: bool = True,
    spec: CombinedSpec = CombinedSpec(),
) -> PartResult:
    """At least ``vehicle_steps`` vehicle-steps of the combined world (module docstring), in units of
    :data:`cavshield.verify.sensitivity.UNIT_EPISODES` episodes; ``violations`` the sum of :data:`PASS_COUNTS`."""
    from cavshield.verify.sensitivity import _run_cell

    if vehicle_steps < 1:
        raise ValueError(f"--combined-campaign must be >= 1 vehicle-step, got {vehicle_steps}")
    per_episode = spec.steps * spec.n_vehicles
    n_episodes = -(-vehicle_steps // per_episode)
    began = time.perf_counter()
    failing_units: list[dict[str, Any]] = []
    counts = _run_cell(
        config, spec, spec.cell, spec.compensated, n_episodes, workers, seed, 190, progress, failing_units, PASS_COUNTS
    )
    seconds = time.perf_counter() - began
    bounds = world_bounds(config, spec)
    failing = {k: counts[k] for k in PASS_COUNTS if counts[k] > 0}
    details: dict[str, Any] = {
        "world": {
            "actuation_delay": spec.cell[0],
            "own_speed_error": spec.cell[1],
            "own_position_error": spec.cell[2],
            "perception_position_error": bounds.position_error,
            "perception_speed_error": bounds.speed_error,
            "v2v_loss": spec.loss_prob,
            "v2v_latency": spec.latency,
            "attack_rate": spec.attack_rate,
            "hdv_brake_max": config.shield.brake_other,
            "authenticate": spec.authenticate,
            "compensated": spec.compensated,
        },
        "episode": dataclasses.asdict(spec),
        "episodes": n_episodes,
        "vehicle_steps": n_episodes * per_episode,
        "counts": counts,
        "failing": failing,
        "failing_units": failing_units,
        "wall_seconds": seconds,
        "workers": workers,
    }
    if failing:
        details["counterexample_summary"] = "combined campaign: " + ", ".join(f"{k} {v}" for k, v in failing.items())
    return PartResult("combined-campaign", n_episodes, sum(failing.values()), float("nan"), seconds, details, None)


def format_counts(result: PartResult) -> str:
    """The campaign's world, then every fault type with its count (:data:`PASS_COUNTS` must be 0)."""
    d = result.details
    w = d["world"]
    lines = [
        f"combined campaign: {d['vehicle_steps']:,} vehicle-steps ({d['episodes']:,} episodes), "
        f"{d['wall_seconds']:.1f} s wall ({d['workers']} workers)",
        f"  world: delta {w['actuation_delay']} s, own error {w['own_speed_error']} m/s / {w['own_position_error']} m, "
        f"perception error {w['perception_position_error']} m / {w['perception_speed_error']} m/s at the bounds, "
        f"V2V loss {100 * w['v2v_loss']:.0f} % latency {w['v2v_latency']} s, attacker on "
        f"{100 * w['attack_rate']:.0f} % of links, HDV braking up to {w['hdv_brake_max']} m/s^2, scripted cut-ins"
        + ("" if w["authenticate"] else "; NEGATIVE CONTROL: unsigned messages trusted")
        + ("" if w["compensated"] else "; NEGATIVE CONTROL: the shield ignores delta and own error"),
    ]
    counts = d["counts"]
    keys = list(COUNTS) + sorted(k for k in counts if k not in COUNTS)
    width = max(len(k) for k in keys)
    for key in keys:
        if key in counts:
            mark = " (must be 0)" if key in PASS_COUNTS else ""
            lines.append(f"  {key:<{width}}  {counts[key]:>12,}{mark}")
    for unit in d.get("failing_units", []):
        found = ", ".join(f"{k} {v}" for k, v in unit["counts"].items())
        lines.append(
            f"  FAILING unit {unit['unit']} ({unit['episodes']} episodes, seed {unit['seed']}): {found}; replay: "
            f"cavshield.verify.sensitivity.run_unit(config, spec, spec.cell, {w['compensated']}, "
            f"{unit['episodes']}, {unit['seed']}) with the campaign's CombinedSpec"
        )
    return "\n".join(lines)
