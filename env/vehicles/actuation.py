"""Actuation delay: a per-vehicle command pipeline between the CAV's controller and its longitudinal actuator.

Model (``SimConfig.actuation_delay`` = δ, ``m = round(δ / dt)`` control steps): the acceleration a CAV
commands at step k (the shield hook's output) acts during step k + m; meanwhile the m commands issued
before it act, oldest first::

    a_applied(k) = u(k - m)          pending = [u(k - m), ..., u(k - 1)]  ->  [u(k - m + 1), ..., u(k)]

Only the longitudinal acceleration is delayed (the lateral manoeuvre starts when it is decided). HDVs act
at once (their reaction time is part of IDM's time gap). With m = 0 the pipeline is empty and the step is
exactly the undelayed one. The shield's matching assumption (``ShieldParams.actuation_delay``,
:func:`cavshield.shield.safe_distance.delay_travel`): each pending command lies in [-b_ego, a_max], true for
every command the shield ever issues (Lemma L12 and the a_max clip).
"""

from __future__ import annotations

import dataclasses

import numpy as np


def delay_steps(delay: float, dt: float) -> int:
    """m = round(δ / dt): the pipeline's length in control steps (δ [s], dt [s] > 0).

    >>> delay_steps(0.3, 0.1)
    3
    """
    return int(round(delay / dt))


@dataclasses.dataclass(frozen=True)
class ActuationPipeline:
    """The commands issued but not yet acting, per vehicle slot, oldest first.

    Fields:
        pending: float64 ``(B, N, m)``, commanded accelerations; ``pending[..., 0]`` acts in the next step. [m/s^2]
    """

    pending: np.ndarray

    @property
    def steps(self) -> int:
        """m, the delay in control steps."""
        return int(self.pending.shape[-1])

    @staticmethod
    def initial(accel: np.ndarray, steps: int) -> ActuationPipeline:
        """A pipeline of ``steps`` commands, each the acceleration ``accel`` ``(B, N)`` being applied now
        (e.g. ``TrafficState.accel`` at reset: the vehicle keeps doing what it did). [m/s^2]"""
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
            raise ValueError(f"ActuationPipeline.initial: steps must be an int >= 0, got {steps!r}")
        accel = np.asarray(accel, dtype=np.float64)
        return ActuationPipeline(np.repeat(accel[..., None], int(steps), axis=-1))

    def push(self, command: np.ndarray) -> tuple[np.ndarray, ActuationPipeline]:
        """``(applied, pipeline')``: the acceleration that acts in this step and the pipeline after ``command``
        ``(B, N)`` joins it. With m = 0, ``applied`` is ``command`` itself."""
        command = np.asarray(command, dtype=np.float64)
        if self.pending.shape[:-1] != command.shape:
            raise ValueError(f"ActuationPipeline.push: command must have shape {self.pending.shape[:-1]}")
        if self.steps == 0:
            return command, self
        queue = np.concatenate([self.pending, command[..., None]], axis=-1)
        return queue[..., 0].copy(), ActuationPipeline(queue[..., 1:])

    def reset_where(self, done: np.ndarray, accel: np.ndarray) -> ActuationPipeline:
        """Episodes ``done`` ``(B,)`` restart with :meth:`initial` of ``accel`` ``(B, N)``; the others keep theirs."""
        fresh = ActuationPipeline.initial(accel, self.steps).pending
        return ActuationPipeline(np.where(np.asarray(done, dtype=bool)[:, None, None], fresh, self.pending))
