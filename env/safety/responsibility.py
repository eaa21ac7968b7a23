"""Cut-in responsibility as RSS defines it, as a per-pair state carried from step to step.

Rule (Shalev-Shwartz et al., arXiv:1708.06374v6, Sec. 3, "Responsibility" and the cut-in discussion:
the vehicle that enters a lane at an unsafe distance is responsible; ``docs/design.md`` "Responsibility"):

* **Set.** When vehicle ``c`` starts a lane change into lane ``k`` (from then on it occupies ``k``) and its
  new follower ``f`` in ``k`` is inside the shield's safe distance towards it -- the invariant
  ``gap > D_s + max(0, v_f² / (2 b_ego) - v_c² / (2 b_other))``
  (:func:`cavshield.shield.safe_distance.invariant_holds`, ``f`` the ego, ``c`` its leader) fails --
  then ``c`` is responsible for the danger to ``f``: ``responsible[b, c, f]``.
* **Keep.** The pair stays responsible, also after the lane change completes, while ``c`` is ``f``'s
  leader in a lane ``f`` occupies and the invariant from ``f`` to ``c`` still fails; it ends when the
  safe distance is restored (or the two are no longer leader and follower in a shared lane).
* **Order flips.** Footprints may overlap along the lane without touching laterally: a fast ``f`` and a
  slow ``c`` that change into the same lane from both sides drive alongside while ``f`` brakes, and ``f``'s
  centre can pass ``c``'s. Then ``c`` is the follower of ``f``, and the pair stays ``responsible[b, c, f]``
  (``c`` still entered ``f``'s lane at an unsafe distance) while the invariant from ``c`` to ``f`` fails. In
  a collision of such a flipped pair the rear one ``c`` is at fault, not the faster front one that "came
  from behind" (:mod:`cavshield.env.safety.collision`).
* **Proper response.** The follower's proper response is braking within its bounds: while
  ``responsible[b, c, f]`` holds, ``f`` is not at fault in a collision with ``c`` as long as its
  acceleration is ``<= 0`` (:func:`proper_response`; the simulator never brakes beyond a vehicle's bound). A
  CAV also responds properly while its command is ``<= 0`` and its actuator still applies earlier commands
  (actuation delay δ: its response time is ρ + δ, as in the shield's model).
* **Start states.** Pairs outside the invariant in an episode's initial state are ``inherited``: nobody
  entered; the scenario put them there. They follow the same keep rule and are reported separately; in a
  collision of such a pair the braking follower is not at fault (nor the leader).
* **Revealed.** A pair that becomes leader and follower outside the invariant without the follower
  starting a lane change and without the leader cutting in -- the vehicle between them left the lane
  (a cut-out: the follower could not see the leader behind it, occlusion), or the new leader came from
  behind through the follower or the one between (a collision, which this simulator does not stop) --
  is ``revealed`` (also in the follower's source lane when it starts a lane change in that step; the
  gap it changes into is its own choice): the follower is not responsible for that gap until it is restored (in a collision: not
  at fault while it brakes). Same keep rule.

Arrays are ``(B, N, N)`` bool, indexed ``[episode, front vehicle, rear vehicle]`` (for ``responsible``: the
vehicle that entered, then the one it endangered -- front and rear unless the order flipped); the update is vectorised
over the ``(B, N, 2)`` (follower, occupied lane) pairs, no loop over vehicles.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cavshield.env.neighbours import Neighbours
from cavshield.env.state import TrafficState
from cavshield.shield.params import ShieldParams
from cavshield.shield.safe_distance import invariant_holds

#: Largest acceleration of a follower that still counts as braking (its proper response). [m/s^2]
PROPER_RESPONSE_ACCEL = 0.0


def broken_pairs(state: TrafficState, neighbours: Neighbours, params: ShieldParams) -> tuple[np.ndarray, np.ndarray]:
    """Each vehicle's leader in its lane and (while changing) its target lane, ``(B, N, 2)`` int64 (-1 none),
    and ``broken`` ``(B, N, 2)``: the invariant from the vehicle to that leader fails (False without a leader)."""
    k = neighbours.n_lanes
    lanes = np.clip(np.stack([state.lane, state.target_lane], -1), 0, k - 1)
    leader = np.take_along_axis(neighbours.leader_index, lanes, -1)
    gap = np.take_along_axis(neighbours.leader_gap, lanes, -1)
    leader = np.where(state.valid[..., None], leader, -1)
    leader[..., 1] = np.where(state.target_lane != state.lane, leader[..., 1], -1)  # one lane when keeping it
    present = leader >= 0
    batch = state.shape[0]
    v_lead = np.take_along_axis(state.speed, np.maximum(leader, 0).reshape(batch, -1), -1).reshape(leader.shape)
    holds = invariant_holds(np.where(present, gap, 1e9), state.speed[..., None], v_lead, params)
    return leader, present & ~holds


def _scatter(shape: tuple[int, int], leader: np.ndarray, flag: np.ndarray) -> np.ndarray:
    """``(B, N, N)`` bool with ``out[b, leader[b, f, m], f] = True`` where ``flag[b, f, m]``."""
    out = np.zeros((shape[0], shape[1], shape[1]), dtype=bool)
    b, f, m = np.nonzero(flag & (leader >= 0))
    out[b, leader[b, f, m], f] = True
    return out


def _gather(matrix: np.ndarray, leader: np.ndarray) -> np.ndarray:
    """``matrix[b, leader[b, f, m], f]`` ``(B, N, 2)`` (False where ``leader < 0``)."""
    batch, n = matrix.shape[:2]
    b = np.arange(batch)[:, None, None]
    f = np.arange(n)[None, :, None]
    return np.where(leader >= 0, matrix[b, np.maximum(leader, 0), f], False)


@dataclasses.dataclass(frozen=True)
class CutInResponsibility:
    """Per-pair RSS responsibility state (module docstring); ``(B, N, N)`` bool ``[episode, front, rear]``.

    Fields:
        responsible: the front vehicle cut in inside the rear one's safe distance, not yet restored.
        inherited: the pair was outside the invariant in the initial state, not yet restored.
        params: the shield parameters of the safe distance (D_s, b_ego, b_other).
        revealed: the pair became leader and follower outside the invariant because the vehicle between
            them left the lane (a cut-out) or the leader came from behind through a collision, not yet restored.
        leader: ``(B, N, 2)`` every vehicle's leaders in its occupied lanes in the state this describes.
    """

    responsible: np.ndarray
    inherited: np.ndarray
    params: ShieldParams
    revealed: np.ndarray | None = None
    leader: np.ndarray | None = None

    @classmethod
    def start(cls, state: TrafficState, neighbours: Neighbours, params: ShieldParams) -> CutInResponsibility:
        """State of an episode's start (or of a state seen without history): running lane changes inside the
        follower's safe distance are responsible cut-ins, every other broken pair is inherited."""
        if not isinstance(params, ShieldParams):
            raise ValueError(f"CutInResponsibility.params must be ShieldParams, got {type(params).__name__}")
        leader, broken = broken_pairs(state, neighbours, params)
        cut = broken & _entering(state, leader)
        shape = state.shape
        return cls(
            _scatter(shape, leader, cut),
            _scatter(shape, leader, broken & ~cut),
            params,
            revealed=np.zeros(shape + shape[1:], dtype=bool),
            leader=leader,
        )

    def update(
        self,
        state_after: TrafficState,
        neighbours_after: Neighbours,
        started: np.ndarray,
        reset: np.ndarray | None = None,
        chosen: np.ndarray | None = None,
    ) -> CutInResponsibility:
        """The state after a simulator step (module docstring: set, keep).

        Args:
            state_after, neighbours_after: the state after the step and its neighbour table.
            started: bool ``(B, N)``, the vehicle started a lane change in this step.
            reset: bool ``(B,)``, episodes to restart from :meth:`start` (auto-reset), or None.
            chosen: int ``(B, N)``, for a vehicle that started a lane change, the leader it saw in its target
                lane when it decided (the neighbour table before the step; -1 none). A different leader there
                after the step, revealed by that one leaving, is not its choice. None: every leader in the
                target lane of a started change is its choice.
        """
        leader, broken = broken_pairs(state_after, neighbours_after, self.params)
        started = np.asarray(started, dtype=bool)
        # A new lane change: the vehicle now ahead of f in f's lane, which started changing into it.
        front_started = _gather(np.broadcast_to(started[:, :, None], self.responsible.shape), leader)
        entered = broken & front_started & _entering(state_after, leader)
        # A new leader that f did not choose by a lane change and that did not cut in: the vehicle between
        # left the lane, or the new leader came from behind through f (a collision the simulator does not stop).
        before = self.leader if self.leader is not None else leader
        new = (leader >= 0) & ~np.any(leader[..., :, None] == before[..., None, :], -1)
        # The follower's own choice is the gap it changes into (slot 1, the target lane), not its source lane's.
        chose = started[..., None] & (np.arange(2) == 1)
        if chosen is not None:
            chose = chose & (leader == np.asarray(chosen)[..., None])
        exposed = broken & new & ~entered & ~chose
        old_revealed = self.revealed if self.revealed is not None else np.zeros_like(self.responsible)
        keep = broken & ~entered
        # A responsible pair whose order flipped (module docstring): f is now behind the c it endangered.
        flipped = broken & _gather(self.responsible.transpose(0, 2, 1), leader)
        responsible = _scatter(state_after.shape, leader, broken & (_gather(self.responsible, leader) | entered))
        responsible |= _scatter(state_after.shape, leader, flipped).transpose(0, 2, 1)
        out = dataclasses.replace(
            self,
            responsible=responsible,
            inherited=_scatter(state_after.shape, leader, keep & _gather(self.inherited, leader)),
            revealed=_scatter(state_after.shape, leader, keep & (_gather(old_revealed, leader) | exposed)),
            leader=leader,
        )
        if reset is not None and np.any(reset):
            out = out.restart(state_after, neighbours_after, reset)
        return out

    def restart(self, state: TrafficState, neighbours: Neighbours, rows: np.ndarray) -> CutInResponsibility:
        """The episodes ``rows`` (bool ``(B,)``) restarted from :meth:`start` on ``state`` (auto-reset)."""
        fresh = CutInResponsibility.start(state, neighbours, self.params)
        mask = np.asarray(rows, dtype=bool)
        old_revealed = self.revealed if self.revealed is not None else fresh.revealed
        old_leader = self.leader if self.leader is not None else fresh.leader
        return dataclasses.replace(
            self,
            responsible=np.where(mask[:, None, None], fresh.responsible, self.responsible),
            inherited=np.where(mask[:, None, None], fresh.inherited, self.inherited),
            revealed=np.where(mask[:, None, None], fresh.revealed, old_revealed),
            leader=np.where(mask[:, None, None], fresh.leader, old_leader),
        )


def _entering(state: TrafficState, leader: np.ndarray) -> np.ndarray:
    """``(B, N, 2)``: the leader changes lane into the follower's lane of that pair (its target is that lane)."""
    batch, n = state.shape
    j = np.maximum(leader, 0).reshape(batch, -1)
    lead_lane = np.take_along_axis(state.lane, j, -1).reshape(leader.shape)
    lead_target = np.take_along_axis(state.target_lane, j, -1).reshape(leader.shape)
    own = np.stack([state.lane, state.target_lane], -1)
    return (leader >= 0) & (lead_target != lead_lane) & (lead_target == own)


def proper_response(accel: np.ndarray) -> np.ndarray:
    """bool: the vehicle brakes (or holds still), ``accel <= PROPER_RESPONSE_ACCEL`` [m/s^2]: RSS's proper response."""
    return np.asarray(accel) <= PROPER_RESPONSE_ACCEL
