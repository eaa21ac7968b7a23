"""The combined robustness campaign: every model error and attacker of the robustness issue in one world.

`cavshield verify --combined-campaign [VEHICLE_STEPS]`. The closed loop, traffic and fault counting are the
sensitivity campaign's (:func:`cavshield.verify.sensitivity.run_unit` on
:func:`cavshield.verify.campaign.run_campaign_steps`: freeway ring, 3 lanes, half CAVs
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
accepted (:class:`cavshield.verify.campaign.V2VWorld`). Negative controls (planted bugs the tests require to
fail): ``compensated=False`` (the shield told δ = 0 and no own-state error) and ``authenticate=False``
(unsigned messages trusted).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from cavshield.verify.campaign import SCRIPTED_COUNTS, V2V_ATTACK_COUNTS, count_lines, failing_counts
from cavshield.verify.config import VerifyConfig
from cavshield.verify.fault_counts import CAV_FAULT_COUNTS, OBSERVED_STEP_COUNTS
from cavshield.verify.report import PartResult
from cavshield.verify.sensitivity import CAMPAIGN_CELL, SensitivitySpec

#: The counts of the campaign (sums over its episodes) before the V2V counters; the first four must be 0.
COUNTS = (
    *CAV_FAULT_COUNTS,
    *V2V_ATTACK_COUNTS,
    *OBSERVED_STEP_COUNTS,
    "cav_steps",
    *SCRIPTED_COUNTS,
    "hdv_hard_brake_steps",
    "hdv_steps_braking_at_b_other",
    "v2v_packets_due",
    "v2v_packets_lost",
    "v2v_messages_verified",
)
#: The counts that must be 0.
PASS_COUNTS = COUNTS[:4]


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


def v2v_config(spec: CombinedSpec, dt: float) -> Any:
    """The world's V2V channel (:class:`cavshield.env.sensing.v2v.V2VConfig`): latency and maximum age in whole
    control periods of ``dt`` [s], the spec's loss and authentication."""
    from cavshield.env.sensing.v2v import V2VConfig

    latency = int(round(spec.latency / dt))
    max_age = int(round(spec.max_age / dt))
    if abs(latency * dt - spec.latency) > 1e-9 or abs(max_age * dt - spec.max_age) > 1e-9:
        raise ValueError(f"CombinedSpec.latency / max_age must be multiples of the control period {dt} s")
    return V2VConfig(
        latency_steps=latency, max_age_steps=max_age, loss_prob=spec.loss_prob, authenticate=spec.authenticate
    )


def count_hdv_braking(counts: dict[str, int], state: Any, info: Any, world: Any) -> None:
    """Add the step's HDV-steps in a hard-braking event (``hdv_hard_brake_steps``) and HDV-steps braking at
    b_other (``hdv_steps_braking_at_b_other``, acceleration <= -b_other within 1e-9 m/s^2)."""
    hdv = state.valid & ~state.is_cav
    counts["hdv_hard_brake_steps"] += int(np.count_nonzero(info.hard_braking & hdv))
    counts["hdv_steps_braking_at_b_other"] += int(np.count_nonzero(hdv & (info.accel <= -world.brake_other + 1e-9)))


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
    failing = failing_counts(counts, PASS_COUNTS)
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
    lines += count_lines(d["counts"], COUNTS, PASS_COUNTS, ">12,")
    for unit in d.get("failing_units", []):
        found = ", ".join(f"{k} {v}" for k, v in unit["counts"].items())
        lines.append(
            f"  FAILING unit {unit['unit']} ({unit['episodes']} episodes, seed {unit['seed']}): {found}; replay: "
            f"cavshield.verify.sensitivity.run_unit(config, spec, spec.cell, {w['compensated']}, "
            f"{unit['episodes']}, {unit['seed']}) with the campaign's CombinedSpec"
        )
    return "\n".join(lines)
