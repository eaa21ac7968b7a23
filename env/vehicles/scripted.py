"""Scripted (adversarial) human drivers: the simulator hook that overrides selected HDVs.

:func:`cavshield.env.simulator.step` calls ``scripted(state, neighbours, config) -> ScriptedCommand`` after
IDM / MOBIL / hard braking; where ``command.active`` is set for an HDV, its acceleration becomes
``command.accel`` (clipped by the simulator to ``[-idm.accel_limit, idm.accel_comfort]``, i.e. inside the
shield's ``[-b_other, a_other_max]``; NaN keeps the simulator's own) and its lane-change start ``command.lane_offset`` (-1 left, +1 right,
0 none; MOBIL's own start is suppressed).

:class:`AdversarialDrivers` is the adversary of the multi-lane cut-in campaign. Per episode it picks
``n_adversaries`` HDVs (seeded) and gives each a mode and a parameter row (``(B, N)`` arrays, drawn once):

* **CUT_IN** -- from ``start`` on, at the first control step at which an adjacent lane has a CAV as the
  would-be follower with a gap of at least ``min_gap`` to it and to the would-be leader, the HDV starts a
  lane change into the lane of the *smallest* such follower gap (cut-ins into small gaps, well inside
  the CAV's safe distance); then a **brake-check**: ``brake_delay`` after the start it brakes at
  ``brake`` (up to b_other) for ``brake_on`` seconds, releases (IDM) for ``brake_off`` seconds, for
  ``cycles`` **brake-release** cycles; ``cooldown`` after the last cycle it may cut in again.
* **SPEED_UP** -- from ``start`` on, whenever the vehicle ahead of it in its lane is a CAV and the gap
  closes (the CAV is slower, or it is changing lane into this lane), the HDV accelerates at
  ``idm.accel_comfort`` = a_other_max into the closing gap (a gap-closing, tailgating driver), down to a
  bumper gap of ``min_gap + TAILGATE_TIME * v``; below it IDM drives again.

The decision is the pure function :func:`adversarial_command` of (parameters, memory, state,
neighbours); the memory is one ``(B, N)`` array, the time of the running cut-in (-inf none).
:class:`AdversarialDrivers` holds both and advances the memory at each call (the hook's only state),
so the same seed and the same states give the same commands. Everything is vectorised over ``(B, N)``.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any, Protocol

import numpy as np

from cavshield.env.neighbours import Neighbours
from cavshield.env.state import TrafficState

#: Time gap down to which a SPEED_UP driver keeps accelerating towards the vehicle ahead (an aggressive
#: tailgater: half the 1 s of highway-env's IDM time gap; below it IDM takes over again). [s]
TAILGATE_TIME = 0.5


class Mode(enum.IntEnum):
    """What a scripted HDV does (module docstring); NONE: not scripted (IDM + MOBIL)."""

    NONE = 0
    CUT_IN = 1
    SPEED_UP = 2


@dataclasses.dataclass(frozen=True)
class ScriptedCommand:
    """Overrides of one control step; arrays ``(B, N)``.

    Fields:
        active: bool, the override applies to this vehicle (HDVs only; the simulator ignores CAV entries).
        accel: float64, acceleration to hold during the step (NaN: keep the simulator's own). [m/s^2]
        lane_offset: int64, lane change to start (-1 left, +1 right, 0 none).
    """

    active: np.ndarray
    accel: np.ndarray
    lane_offset: np.ndarray


class ScriptedDrivers(Protocol):
    """The simulator's hook for scripted human drivers."""

    def __call__(self, state: TrafficState, neighbours: Neighbours, config: Any) -> ScriptedCommand:
        """Overrides for the step from ``state`` (``config``: the :class:`cavshield.env.simulator.SimConfig`)."""
        ...


@dataclasses.dataclass(frozen=True)
class AdversaryParams:
    """Ranges of the per-vehicle parameters drawn by :class:`AdversarialDrivers` (uniform)."""

    start: tuple[float, float] = (0.0, 8.0)  # [s]
    """Time from which the adversary acts."""
    min_gap: tuple[float, float] = (0.5, 6.0)  # [m]
    """Smallest bumper gap to the would-be follower and leader a cut-in accepts."""
    brake_delay: tuple[float, float] = (0.0, 2.5)  # [s]
    """Time from the cut-in start to the first braking."""
    brake: tuple[float, float] = (3.0, 6.0)  # [m/s^2]
    """Braking of a brake-check (clipped to idm.accel_limit = b_other by the simulator)."""
    brake_on: tuple[float, float] = (0.3, 3.0)  # [s]
    """Duration of one braking phase."""
    brake_off: tuple[float, float] = (0.3, 3.0)  # [s]
    """Duration of one release phase."""
    cycles: tuple[int, int] = (1, 4)  # []
    """Brake-release cycles per cut-in (inclusive range)."""
    cooldown: tuple[float, float] = (1.0, 5.0)  # [s]
    """Time after the last cycle before the next cut-in."""
    speed_up_share: float = 0.3
    """Fraction of the adversaries in SPEED_UP mode (the others CUT_IN)."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "speed_up_share":
                if not 0.0 <= value <= 1.0:
                    raise ValueError(f"AdversaryParams.speed_up_share must be in [0, 1], got {value!r}")
                continue
            lo, hi = value
            if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo <= hi):
                raise ValueError(f"AdversaryParams.{f.name} must be a range 0 <= lo <= hi, got {value!r}")
        if self.brake[0] <= 0 or self.brake_on[0] <= 0 or self.cycles[0] < 1:
            raise ValueError("AdversaryParams: brake, brake_on and cycles must be > 0")


def draw_adversaries(
    state: TrafficState, n_adversaries: int, params: AdversaryParams, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    """Per-vehicle parameter table ``(B, N)`` (``mode`` and the fields of :class:`AdversaryParams`).

    Picks ``min(n_adversaries, HDVs)`` valid HDVs per episode uniformly (seeded by ``rng``).
    """
    if isinstance(n_adversaries, bool) or not isinstance(n_adversaries, (int, np.integer)) or n_adversaries < 0:
        raise ValueError(f"draw_adversaries: n_adversaries must be an int >= 0, got {n_adversaries!r}")
    shape = state.shape
    hdv = state.valid & ~state.is_cav
    keys = np.where(hdv, rng.random(shape), np.inf)
    rank = np.argsort(np.argsort(keys, axis=1, kind="stable"), axis=1, kind="stable")
    chosen = hdv & (rank < n_adversaries)
    speed_up = rng.random(shape) < params.speed_up_share
    table = {"mode": np.where(chosen, np.where(speed_up, int(Mode.SPEED_UP), int(Mode.CUT_IN)), int(Mode.NONE))}
    for f in dataclasses.fields(params):
        if f.name == "speed_up_share":
            continue
        lo, hi = getattr(params, f.name)
        if f.name == "cycles":
            table[f.name] = rng.integers(lo, hi + 1, size=shape).astype(np.float64)
        else:
            table[f.name] = rng.uniform(lo, hi, size=shape)
    return table


def adversarial_command(
    table: dict[str, np.ndarray], cut_time: np.ndarray, state: TrafficState, neighbours: Neighbours
) -> tuple[ScriptedCommand, np.ndarray]:
    """The commands of the step from ``state`` and the new cut-in memory (module docstring). Pure.

    Args:
        table: :func:`draw_adversaries`'s parameters ``(B, N)``.
        cut_time: ``(B, N)`` time of the running cut-in [s], ``-inf`` none.
        state, neighbours: the current state and its neighbour table.

    Returns:
        ``(command, cut_time')``; ``command.accel`` for braking is ``-brake``, for speeding up ``+inf``
        (the simulator clips it to a_other_max), NaN at a cut-in start without braking (IDM keeps acting).
    """
    t = state.time[:, None]
    mode = table["mode"]
    on = (mode != int(Mode.NONE)) & (t >= table["start"]) & state.valid & ~state.is_cav
    changing = state.target_lane != state.lane
    n_lanes = neighbours.n_lanes
    # Brake-release cycles after the running cut-in.
    since = np.where(np.isfinite(cut_time), t - np.where(np.isfinite(cut_time), cut_time, 0.0), -1.0)
    period = table["brake_on"] + table["brake_off"]
    phase = since - table["brake_delay"]
    cycle = np.floor(np.where(phase >= 0, phase / period, -1.0))
    braking = on & (mode == int(Mode.CUT_IN)) & (phase >= 0) & (cycle < table["cycles"])
    braking &= phase - cycle * period < table["brake_on"]
    finished = table["brake_delay"] + table["cycles"] * period + table["cooldown"]
    cut_time = np.where(np.isfinite(cut_time) & (since > finished), -np.inf, cut_time)
    # A new cut-in: the adjacent lane with a CAV follower and the smallest gap that is still >= min_gap.
    best_gap = np.full(state.shape, np.inf)
    best_offset = np.zeros(state.shape, dtype=np.int64)
    for offset in (-1, 1):  # two lanes, not a loop over vehicles
        lane = state.lane + offset
        exists = (lane >= 0) & (lane < n_lanes)
        k = np.clip(lane, 0, n_lanes - 1)[..., None]
        follower = np.take_along_axis(neighbours.follower_index, k, -1)[..., 0]
        f_gap = np.take_along_axis(neighbours.follower_gap, k, -1)[..., 0]
        l_gap = np.take_along_axis(neighbours.leader_gap, k, -1)[..., 0]
        f_cav = np.take_along_axis(state.is_cav, np.maximum(follower, 0), -1) & (follower >= 0)
        ok = exists & f_cav & (f_gap >= table["min_gap"]) & (l_gap >= table["min_gap"]) & (f_gap < best_gap)
        best_gap = np.where(ok, f_gap, best_gap)
        best_offset = np.where(ok, offset, best_offset)
    start = on & (mode == int(Mode.CUT_IN)) & ~changing & ~np.isfinite(cut_time) & (best_offset != 0)
    cut_time = np.where(start, state.time[:, None], cut_time)
    # Speeding up into a closing gap behind a CAV.
    own = state.lane[..., None]
    ahead = np.take_along_axis(neighbours.leader_index, own, -1)[..., 0]
    j = np.maximum(ahead, 0)
    ahead_cav = (ahead >= 0) & np.take_along_axis(state.is_cav, j, -1)
    closing = np.take_along_axis(state.speed, j, -1) < state.speed
    closing |= np.take_along_axis(state.target_lane != state.lane, j, -1)
    gap_ahead = np.take_along_axis(neighbours.leader_gap, own, -1)[..., 0]
    room = gap_ahead >= table["min_gap"] + TAILGATE_TIME * state.speed  # tailgates, never rams
    speeding = on & (mode == int(Mode.SPEED_UP)) & ahead_cav & closing & room
    accel = np.where(braking, -table["brake"], np.where(speeding, np.inf, 0.0))
    command = ScriptedCommand(
        active=braking | speeding | start,
        accel=np.where(start & ~braking, np.nan, accel),
        lane_offset=np.where(start, best_offset, 0).astype(np.int64),
    )
    return command, cut_time


class AdversarialDrivers:
    """:class:`ScriptedDrivers` of the cut-in campaign (module docstring).

    Args:
        state: an initial state ``(B, N)`` (which HDVs exist).
        n_adversaries: scripted HDVs per episode.
        seed: seed of the parameter draw.
        params: the parameter ranges.
    """

    def __init__(
        self, state: TrafficState, n_adversaries: int = 3, seed: int = 0, params: AdversaryParams = AdversaryParams()
    ) -> None:
        if not isinstance(params, AdversaryParams):
            raise ValueError(f"AdversarialDrivers.params must be AdversaryParams, got {params!r}")
        self.table = draw_adversaries(state, n_adversaries, params, np.random.default_rng([seed, 19]))
        self.cut_time = np.full(state.shape, -np.inf)
        self.cut_ins = np.zeros(state.shape, dtype=np.int64)
        self.brake_steps = np.zeros(state.shape, dtype=np.int64)
        self.speed_up_steps = np.zeros(state.shape, dtype=np.int64)

    def __call__(self, state: TrafficState, neighbours: Neighbours, config: Any) -> ScriptedCommand:
        """The commands of this step (and the memory update)."""
        command, self.cut_time = adversarial_command(self.table, self.cut_time, state, neighbours)
        self.cut_ins += command.lane_offset != 0
        self.brake_steps += command.active & (command.accel < 0)
        self.speed_up_steps += command.active & (command.accel > 0)
        return command
