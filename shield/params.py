"""Parameters of the safety shield (SI units), validated once at construction."""

from __future__ import annotations

import dataclasses
import math

#: ShieldParams fields that are switches, not numbers.
BOOL_FIELDS = ("use_declared_brake", "allow_unsound", "lane_change_plans", "shielded_followers")

#: Minimum headway of the paper (Arechiga 2019 via Han et al., AAAI-23, Sec. "Safety Guarantee"). [m]
PAPER_MIN_HEADWAY = 18.5
#: Largest actuation delay a configuration may state: the range the delay model is meant for (drive-by-wire
#: brake and powertrain latencies are 0.1-0.5 s); beyond it the a_max-during-δ bound is a poor model. [s]
MAX_ACTUATION_DELAY = 0.5


@dataclasses.dataclass(frozen=True)
class ShieldParams:
    """Physical and timing bounds under which the shield's guarantee is proven.

    Side conditions of the proof (see ``proofs/README.md``): ``brake_ego <= brake_other`` (the ego never
    needs to out-brake a neighbour's worst case), ``brake_normal <= brake_ego``,
    ``response_time >= control_period`` (the formula's latency covers the period the action is held) and
    ``follower_brake <= brake_ego`` (the RSS cut-in rule's follower never out-brakes the ego it follows;
    Lemma L8 needs it) and ``numeric_margin > 0`` (the float predicate's guard against round-off; the
    proofs are over the reals). Per leader, a declared braking bound b_l replaces ``brake_other`` only if
    ``brake_ego <= b_l <= brake_other`` (Lemma L11; :func:`cavshield.shield.safe_distance.leader_brake_bound`
    enforces it, so no configuration can break it).
    A configuration that breaks them raises ``ValueError`` unless ``allow_unsound=True``; that flag
    exists only so that verification runs can plant bugs and show that they are caught.
    """

    control_period: float = 0.1  # [s]
    """ε: period at which the shield runs and an acceleration is held constant."""
    response_time: float = 0.1  # [s]
    """Latency ρ the safe-distance formula assumes before the ego's braking starts (≥ ε)."""
    min_headway: float = PAPER_MIN_HEADWAY  # [m]
    """D_s: bumper-to-bumper headway to every forward one-hop neighbour that must hold at all times."""
    brake_ego: float = 6.0  # [m/s^2]
    """b_ego: braking the ego may use in an emergency stop (ES)."""
    brake_other: float = 6.0  # [m/s^2]
    """b_other: hardest braking any neighbour can perform."""
    brake_normal: float = 3.0  # [m/s^2]
    """b_normal: hardest (comfortable) braking allowed inside an action of A = {KL, CL, CR}."""
    accel_max: float = 3.0  # [m/s^2]
    """a_max: largest acceleration the ego uses inside an action."""
    accel_other_max: float = 3.0  # [m/s^2]
    """a_other_max: largest acceleration of any neighbour (reachable-set upper bounds)."""
    lane_change_duration: float = 2.0  # [s]
    """T_lc: fixed duration of a lane change, during which the ego occupies both lanes."""
    follower_response_time: float = 1.0  # [s]
    """ρ_f: reaction time of the target lane's follower in the RSS cut-in rule."""
    follower_brake: float = 4.0  # [m/s^2]
    """b_f: braking the target lane's follower is assumed to apply after reacting (RSS brake_min)."""
    follower_min_headway: float = PAPER_MIN_HEADWAY  # [m]
    """Headway the target lane's follower must keep behind the ego after a cut-in."""
    numeric_margin: float = 1e-6  # [m]
    """Margin added to every float safe distance so that float round-off never certifies an unsafe state."""
    declared_brake_max_age: float = 0.3  # [s]
    """Oldest V2V message of a CAV leader whose declared braking bound is used for that leader (Lemma L11);
    an older, lost or other-sender message falls back to b_other. 0.3 s = three 10 Hz messages."""
    use_declared_brake: bool = True
    """Use fresh declared leader bounds at all (False: every leader brakes up to b_other; comparison runs)."""
    shielded_followers: bool = True
    """Let a target-lane follower that is a shielded CAV (same parameters) be cut in front of by rule 2'
    (:func:`cavshield.shield.lane_change.is_safe_cut_in_shielded`, Lemma L16) instead of the RSS rule;
    False: every follower is held to the RSS rule (comparison runs)."""
    allow_unsound: bool = False
    """Skip the side conditions (only for planted-bug verification runs)."""
    lane_change_plans: bool = False
    """Plan the lane changes that rule 1 refuses (:mod:`cavshield.shield.lane_change_plan`): a plan that passes
    the per-step check is executed as a commitment, re-checked every step, ES as the fallback (Lemma L17).
    Off by default: it trades the rule-1 guarantee "no ES during a change, whatever the leaders do" for
    more lane changes (safety is unchanged; the batched fast path never calls the planner when off)."""
    actuation_delay: float = 0.0  # [s]
    """δ: time from a commanded acceleration to its effect (actuator / powertrain latency), 0 … 0.5 s.
    During δ the ego still executes the commands issued before, each at most a_max; the safe distance
    adds that travel (:func:`cavshield.shield.safe_distance.delay_travel`). 0: the ideal model."""

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            if field.name in BOOL_FIELDS:
                if not isinstance(getattr(self, field.name), bool):
                    raise ValueError(f"ShieldParams.{field.name} must be a bool, got {getattr(self, field.name)!r}")
                continue
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"ShieldParams.{field.name} must be a finite number, got {value!r}")
        positive = (
            "control_period",
            "brake_ego",
            "brake_other",
            "brake_normal",
            "lane_change_duration",
            "follower_brake",
        )
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"ShieldParams.{name} must be > 0, got {getattr(self, name)!r}")
        non_negative = (
            "response_time",
            "min_headway",
            "accel_max",
            "accel_other_max",
            "follower_response_time",
            "follower_min_headway",
            "numeric_margin",
            "declared_brake_max_age",
            "actuation_delay",
        )
        for name in non_negative:
            if getattr(self, name) < 0:
                raise ValueError(f"ShieldParams.{name} must be >= 0, got {getattr(self, name)!r}")
        if self.actuation_delay > MAX_ACTUATION_DELAY:
            raise ValueError(
                f"ShieldParams.actuation_delay must be <= {MAX_ACTUATION_DELAY} s, got {self.actuation_delay!r}"
            )
        if not self.allow_unsound:
            violations = self.side_condition_violations()
            if violations:
                raise ValueError("ShieldParams violates the proof's side conditions: " + "; ".join(violations))

    def side_condition_violations(self) -> list[str]:
        """Human-readable list of the proof's side conditions this configuration breaks (empty if none)."""
        violations = []
        if self.brake_ego > self.brake_other:
            violations.append(f"brake_ego ({self.brake_ego}) > brake_other ({self.brake_other})")
        if self.brake_normal > self.brake_ego:
            violations.append(f"brake_normal ({self.brake_normal}) > brake_ego ({self.brake_ego})")
        if self.numeric_margin <= 0:
            violations.append(f"numeric_margin ({self.numeric_margin}) must be > 0 (float round-off)")
        if self.follower_brake > self.brake_ego:
            violations.append(f"follower_brake ({self.follower_brake}) > brake_ego ({self.brake_ego})")
        if self.response_time < self.control_period:
            violations.append(f"response_time ({self.response_time}) < control_period ({self.control_period})")
        return violations
