"""The one place where a shield maps CAV behaviour proposals and clips their acceleration.

The simulator calls a :class:`ShieldHook` at every control step (period ε = dt) with the ground-truth
state, the neighbour table of that state, the proposed behaviour codes and the car-following
controller's desired acceleration. The hook returns the behaviour that is executed and the acceleration
that is applied (held constant for the step). Only CAV entries of the output are used.

:class:`Unshielded` is a pass-through: it claims **no** safety. It runs the simulator without a shield
(unshielded runs, MADDPG, ``cavshield simulate --unshielded``); the proven shield is
``cavshield.env.safety.proven_shield.ShieldedHook``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Protocol

import numpy as np

from cavshield.env.neighbours import Neighbours
from cavshield.env.state import TrafficState
from cavshield.shield.actions import Behaviour


@dataclasses.dataclass(frozen=True)
class ShieldOutput:
    """What the hook decided for every vehicle slot; all fields ``(B, N)``.

    Fields:
        behaviour: int64, executed behaviour code (``Behaviour``: KL/CL/CR/ES).
        accel: float64, acceleration applied during the control step. [m/s^2]
        changed: bool, the hook replaced the proposed behaviour (Φ(a) != a).
        emergency: bool, the executed behaviour is an emergency stop (ES).
    """

    behaviour: np.ndarray
    accel: np.ndarray
    changed: np.ndarray
    emergency: np.ndarray


class ShieldHook(Protocol):
    """Maps proposals to executed behaviours and accelerations, every control step."""

    def __call__(
        self, state: TrafficState, neighbours: Neighbours, proposed: np.ndarray, desired_accel: np.ndarray
    ) -> ShieldOutput:
        """Decide for every CAV.

        Args:
            state: ground-truth state before the step.
            neighbours: :func:`cavshield.env.neighbours.find_neighbours` of ``state``.
            proposed: int64 ``(B, N)`` proposed behaviour codes; for a vehicle mid-lane-change its running
                CL/CR.
            desired_accel: float64 ``(B, N)`` acceleration wanted by the car-following controller. [m/s^2]

        Returns:
            :class:`ShieldOutput` (only CAV entries are used).
        """
        ...


def hook_inputs(hook_name: str, state: TrafficState, proposed, desired_accel) -> tuple[np.ndarray, np.ndarray]:
    """``(proposed int64, desired_accel float64)`` of a hook call, or ``ValueError`` if a shape differs from the state's."""
    proposed = np.asarray(proposed, dtype=np.int64)
    desired_accel = np.asarray(desired_accel, dtype=np.float64)
    if proposed.shape != state.shape or desired_accel.shape != state.shape:
        raise ValueError(
            f"{hook_name}: proposed {proposed.shape} and desired_accel {desired_accel.shape} "
            f"must have the state's shape {state.shape}"
        )
    return proposed, desired_accel


@dataclasses.dataclass(frozen=True)
class Unshielded:
    """Pass-through hook with NO safety claim: proposals are executed as proposed.

    The acceleration is only clipped to the vehicle's physical limits ``[-brake_max, accel_max]``;
    nothing is checked against the neighbours. Use it for baselines ("unshielded") and tests.
    """

    brake_max: float = 6.0  # [m/s^2]
    """Hardest physical braking (b_ego of ShieldParams)."""
    accel_max: float = 3.0  # [m/s^2]
    """Largest physical acceleration (a_max of ShieldParams)."""

    name = "UNSHIELDED"

    def __post_init__(self) -> None:
        for field in ("brake_max", "accel_max"):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"Unshielded.{field} must be a finite number >= 0, got {value!r}")

    def __call__(
        self, state: TrafficState, neighbours: Neighbours, proposed: np.ndarray, desired_accel: np.ndarray
    ) -> ShieldOutput:
        """Return ``proposed`` unchanged and ``desired_accel`` clipped to the physical limits."""
        proposed, desired_accel = hook_inputs("Unshielded", state, proposed, desired_accel)
        accel = np.clip(desired_accel, -self.brake_max, self.accel_max)
        return ShieldOutput(
            behaviour=proposed.copy(),
            accel=accel,
            changed=np.zeros(state.shape, dtype=bool),
            emergency=proposed == int(Behaviour.ES),
        )
