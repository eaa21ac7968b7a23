"""RSS cut-in responsibility (cavshield.env.safety.responsibility), its use in fault attribution and the audit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cavshield.env.neighbours import find_neighbours
from cavshield.env.safety.audit import audit_executed_actions
from cavshield.env.safety.collision import DEFAULT_BACKEND, detect_collisions
from cavshield.env.safety.hook import ShieldOutput
from cavshield.env.safety.responsibility import CutInResponsibility, proper_response
from cavshield.shield.params import ShieldParams
from tests.env._states import freeze, make_state

PARAMS = ShieldParams()
BACKENDS = ["numpy"] + (["numba"] if DEFAULT_BACKEND == "numba" else [])
# Equal speeds of 20 m/s: the invariant is gap > D_s + max(0, v^2/(2 b_ego) - v^2/(2 b_other)) = 18.5 m
# (b_ego <= b_other; with the defaults b_ego = b_other = 6 the max term is 0).


def _pair(cutter_s, *, changing, started_lane=1, speed=(20.0, 20.0), elapsed=0.5):
    """Follower (slot 0) in lane 0 at s = 0; cutter (slot 1) at ``cutter_s``, changing 1 -> 0 or done (lane 0)."""
    lane = [[0, started_lane if changing else 0]]
    state = make_state([[0.0, cutter_s]], lane, target_lane=[[0, 0]], speed=[list(speed)], lane_change_elapsed=elapsed)
    return state, find_neighbours(state, 2)


def test_cut_in_inside_the_safe_distance_sets_responsibility():
    """A vehicle starting a lane change 10 m (bumper gap 5 m < 18.5 m) ahead of a follower is responsible for it."""
    state, nb = _pair(10.0, changing=False)
    empty = CutInResponsibility.start(*_pair(200.0, changing=False), PARAMS)
    assert not empty.responsible.any() and not empty.inherited.any()
    after, nb_after = _pair(10.0, changing=True)
    out = empty.update(after, nb_after, started=np.array([[False, True]]))
    assert out.responsible[0, 1, 0] and out.responsible.sum() == 1 and not out.inherited.any()


def test_safe_cut_in_sets_nothing():
    """Entering with bumper gap 35 m > 18.5 m: the follower is responsible for its headway from then on."""
    empty = CutInResponsibility.start(*_pair(200.0, changing=False), PARAMS)
    out = empty.update(*_pair(40.0, changing=True), started=np.array([[False, True]]))
    assert not out.responsible.any()


def test_responsibility_kept_after_completion_until_restored():
    """After the lane change completes the pair stays responsible while the gap is unsafe, and ends once it is."""
    empty = CutInResponsibility.start(*_pair(200.0, changing=False), PARAMS)
    resp = empty.update(*_pair(10.0, changing=True), started=np.array([[False, True]]))
    kept = resp.update(*_pair(12.0, changing=False), started=np.zeros((1, 2), bool))
    assert kept.responsible[0, 1, 0]  # lane change done, gap 7 m still unsafe
    restored = kept.update(*_pair(30.0, changing=False), started=np.zeros((1, 2), bool))
    assert not restored.responsible.any()  # gap 25 m > 18.5 m
    again = restored.update(*_pair(12.0, changing=False), started=np.zeros((1, 2), bool))
    assert not again.responsible.any()  # closing in again later is the follower's own business


def test_start_state_is_inherited_not_a_cut_in():
    """A pair outside the invariant in the initial state is inherited; a running lane change there is a cut-in."""
    keeping = CutInResponsibility.start(*_pair(10.0, changing=False), PARAMS)
    assert keeping.inherited[0, 1, 0] and not keeping.responsible.any()
    running = CutInResponsibility.start(*_pair(10.0, changing=True), PARAMS)
    assert running.responsible[0, 1, 0] and not running.inherited.any()
    with pytest.raises(ValueError, match="params"):
        CutInResponsibility.start(*_pair(10.0, changing=False), params=None)


@pytest.mark.parametrize("backend", BACKENDS)
def test_collision_fault_follows_the_pair_state(backend):
    """Overlap after a completed cut-in: the cutter is at fault (stateless rule: the follower); the braking
    follower is not, an accelerating one is too."""
    state, nb = _pair(3.0, changing=False)
    freeze(state)
    stateless = detect_collisions(state, nb, backend=backend)
    assert stateless.collided[0].all() and stateless.at_fault[0].tolist() == [True, False]
    resp = np.zeros((1, 2, 2), bool)
    resp[0, 1, 0] = True
    braking = detect_collisions(state, nb, backend=backend, responsible=resp, proper=proper_response([[-6.0, 0.0]]))
    assert braking.at_fault[0].tolist() == [False, True]
    pushing = detect_collisions(state, nb, backend=backend, responsible=resp, proper=proper_response([[1.0, 0.0]]))
    assert pushing.at_fault[0].tolist() == [True, True]
    none = detect_collisions(state, nb, backend=backend, responsible=np.zeros((1, 2, 2), bool), proper=[[True, True]])
    assert none.at_fault[0].tolist() == [True, False]
    with pytest.raises(ValueError, match="responsible"):
        detect_collisions(state, nb, backend=backend, responsible=resp)


def _audit(cutter_is_cav, resp=None):
    state = make_state([[0.0, 10.0]], [[0, 0]], is_cav=[[True, cutter_is_cav]])
    nb = find_neighbours(state, 2)
    out = ShieldOutput(
        behaviour=np.array([[3, 0]]),
        accel=np.array([[-6.0, 0.0]]),
        changed=np.zeros((1, 2), bool),
        emergency=np.array([[True, False]]),
    )
    return audit_executed_actions(state, nb, out, PARAMS, responsibility=resp)


def test_audit_attributes_invariant_violations():
    """A CAV 5 m behind its leader is outside the invariant: an HDV's cut-in or a start state excuses it, its own
    loss or a CAV's cut-in does not; the stateless rule only knows the leader's type."""
    zeros = np.zeros((1, 2, 2), bool)
    cut = zeros.copy()
    cut[0, 1, 0] = True
    by_hdv = _audit(False, CutInResponsibility(cut, zeros, PARAMS))
    assert by_hdv.outside_invariant[0, 0] and by_hdv.cut_in[0, 0] and not by_hdv.cav_attributable[0, 0]
    start = _audit(False, CutInResponsibility(zeros, cut, PARAMS))
    assert start.start_state[0, 0] and not start.cut_in[0, 0] and not start.cav_attributable[0, 0]
    own = _audit(False, CutInResponsibility(zeros, zeros, PARAMS))
    assert own.cav_attributable[0, 0] and not own.cut_in[0, 0]
    by_cav = _audit(True, CutInResponsibility(cut, zeros, PARAMS))
    assert by_cav.cut_in[0, 0] and by_cav.cav_attributable[0, 0]
    stateless = _audit(False)
    assert stateless.cut_in[0, 0] and not stateless.cav_attributable[0, 0] and not stateless.start_state[0, 0]
    assert not any(a.unsafe[0, 0] for a in (by_hdv, start, own, by_cav, stateless))  # full ES: best effort


def test_simulator_threads_responsibility():
    """step(..., responsibility=) returns the updated pair state in StepInfo (None without it)."""
    from cavshield.env.safety.hook import Unshielded
    from cavshield.env.simulator import SimConfig, step

    state, nb = _pair(10.0, changing=True, elapsed=0.1)
    state = dataclasses.replace(state, is_cav=np.array([[True, False]]))
    sim = SimConfig(n_lanes=2, hdv_lane_changes=False)
    hook = Unshielded()
    _, info = step(state, np.zeros((1, 2), np.int64), sim, np.random.default_rng(0), hook)
    assert info.responsibility is None
    resp = CutInResponsibility.start(state, nb, PARAMS)
    _, info = step(state, np.zeros((1, 2), np.int64), sim, np.random.default_rng(0), hook, responsibility=resp)
    assert info.responsibility.responsible[0, 1, 0]


def test_cut_out_reveals_a_close_leader():
    """When the vehicle between leaves the lane, a close leader behind it is revealed (not the follower's gap);
    a follower that itself changes lane into a close gap gets no such excuse."""
    # 0 at s = 0, 1 at s = 8, 2 at s = 16, all 20 m/s in lane 0 (the start state: inherited pairs). Once 1 is in
    # lane 1, 0's leader is 2 at bumper gap 16 - 5 = 11 m < 18.5 m: revealed.
    before = make_state([[0.0, 8.0, 16.0]], [[0, 0, 0]], target_lane=[[0, 0, 0]])
    resp = CutInResponsibility.start(before, find_neighbours(before, 2), PARAMS)
    after = make_state([[0.0, 8.0, 16.0]], [[0, 1, 0]])  # vehicle 1 completed its change to lane 1
    out = resp.update(after, find_neighbours(after, 2), started=np.zeros((1, 3), bool))
    assert out.revealed[0, 2, 0] and not out.responsible[0, 2, 0]
    keeping = make_state([[0.0, 8.0, 16.0]], [[1, 1, 0]])  # 0 behind 1 in lane 1, 2 alone in lane 0
    start = CutInResponsibility.start(keeping, find_neighbours(keeping, 2), PARAMS)
    own = make_state([[0.0, 8.0, 16.0]], [[1, 1, 0]], target_lane=[[0, 1, 0]], lane_change_elapsed=0.1)
    mine = start.update(own, find_neighbours(own, 2), started=np.array([[True, False, False]]))
    assert not mine.revealed[0, 2, 0] and not mine.responsible[0, 2, 0]


@pytest.mark.parametrize("backend", BACKENDS)
def test_faster_front_vehicle_came_from_behind(backend):
    """In an overlapping pair the faster front vehicle overtook into the other (or passed through it): it alone is
    at fault, even against a stopped rear vehicle."""
    state = make_state([[0.0, 3.0]], [[0, 0]], speed=[[0.0, 15.0]])
    nb = find_neighbours(state, 1)
    out = detect_collisions(
        state, nb, backend=backend, responsible=np.zeros((1, 2, 2), bool), proper=proper_response([[0.0, -6.0]])
    )
    assert out.collided[0].all() and out.at_fault[0].tolist() == [False, True]


@dataclasses.dataclass(frozen=True)
class _Command:
    """A hook commanding one constant acceleration to every CAV (the test's controller). [m/s^2]"""

    accel: float

    def __call__(self, state, neighbours, proposed, desired_accel):
        return ShieldOutput(
            behaviour=np.zeros(state.shape, np.int64),
            accel=np.full(state.shape, self.accel),
            changed=np.zeros(state.shape, bool),
            emergency=np.zeros(state.shape, bool),
        )


def _closing_pair():
    """CAV 0 at 20 m/s 1.5 m (bumper) behind a standing HDV 1 in lane 0: after one 0.1 s step at any
    acceleration >= -b_ego their footprints overlap (20 * 0.1 - 6 * 0.1^2 / 2 = 1.97 m > 1.5 m)."""
    state = make_state([[0.0, 6.5]], [[0, 0]], speed=[[20.0, 0.0]], is_cav=[[True, False]], desired_speed=[[30.0, 0.0]])
    return state, find_neighbours(state, 1)


def _step_fault(state, nb, resp, accel, delay=0.0, pending=None):
    from cavshield.env.simulator import SimConfig, step
    from cavshield.env.vehicles.actuation import ActuationPipeline

    sim = SimConfig(n_lanes=1, hdv_lane_changes=False, actuation_delay=delay)
    pipeline = None
    if sim.actuation_delay_steps > 0:
        pipeline = ActuationPipeline.initial(np.full(state.shape, pending), sim.actuation_delay_steps)
    _, info = step(
        state, np.zeros((1, 2), np.int64), sim, np.random.default_rng(0), _Command(accel), nb,
        responsibility=resp, actuation=pipeline,
    )  # fmt: skip
    assert info.collision[0].all()
    return info


def test_revealed_or_start_state_pair_does_not_blame_the_braking_follower():
    """A pair inside the safe distance that nobody entered (the start state: inherited; a vehicle between
    left the lane or was driven through: revealed) is nobody's fault while the follower brakes at b_ego; an
    accelerating follower is at fault; a pair with no such excuse blames the follower (the check can fail).
    (Regression: the delay campaign blamed CAVs braking fully behind a revealed standing vehicle.)"""
    state, nb = _closing_pair()
    start = CutInResponsibility.start(state, nb, PARAMS)
    assert start.inherited[0, 1, 0]
    info = _step_fault(state, nb, start, -6.0)
    assert not info.at_fault[0].any() and info.responsibility.inherited[0, 1, 0]
    zeros = np.zeros((1, 2, 2), bool)
    revealed = CutInResponsibility(zeros, zeros, PARAMS, revealed=start.inherited, leader=start.leader)
    info = _step_fault(state, nb, revealed, -6.0)
    assert not info.at_fault[0].any() and info.responsibility.revealed[0, 1, 0]
    assert _step_fault(state, nb, revealed, 1.0).cav_at_fault[0, 0]
    own = CutInResponsibility(zeros, zeros, PARAMS, revealed=zeros, leader=start.leader)
    assert _step_fault(state, nb, own, -6.0).cav_at_fault[0, 0]


@pytest.mark.parametrize("backend", BACKENDS)
def test_excused_pairs_in_detect_collisions(backend):
    """``excused`` clears a braking rear vehicle and never blames the front one; it needs ``responsible``."""
    state, nb = _pair(3.0, changing=False)
    zeros = np.zeros((1, 2, 2), bool)
    excused = zeros.copy()
    excused[0, 1, 0] = True
    braking = detect_collisions(state, nb, backend=backend, responsible=zeros, proper=[[True, True]], excused=excused)
    assert braking.collided[0].all() and not braking.at_fault.any()
    pushing = detect_collisions(state, nb, backend=backend, responsible=zeros, proper=[[False, True]], excused=excused)
    assert pushing.at_fault[0].tolist() == [True, False]
    with pytest.raises(ValueError, match="excused"):
        detect_collisions(state, nb, backend=backend, excused=excused)
    with pytest.raises(ValueError, match="excused"):
        detect_collisions(state, nb, backend=backend, responsible=zeros, proper=[[True, True]], excused=excused[0])


@pytest.mark.parametrize("backend", BACKENDS)
def test_rear_vehicle_moving_sideways_into_a_faster_one_is_at_fault(backend):
    """An HDV changing from lane 1 into lane 0 slides into the side of a faster CAV that passed it in lane 0:
    the HDV moved into it and is at fault, the CAV (front, faster, keeping its lane) is not. (Regression: the
    faster-front rule blamed the CAV as having come from behind.) The same overlap with the rear one keeping its
    lane stays the front one's (test_faster_front_vehicle_came_from_behind)."""
    state = make_state(
        [[1.0, 0.0]], [[0, 1]], target_lane=[[0, 0]], speed=[[17.0, 8.0]], is_cav=[[True, False]],
        lane_change_elapsed=1.6, readonly=False,
    )  # fmt: skip
    state = freeze(dataclasses.replace(state, d=np.array([[0.0, 1.63]])))  # 1.63 m < (2 + 2) / 2: overlapping
    nb = find_neighbours(state, 2)
    zeros = np.zeros((1, 2, 2), bool)
    out = detect_collisions(state, nb, backend=backend, responsible=zeros, proper=proper_response([[0.0, -5.3]]))
    assert out.collided[0].all() and out.at_fault[0].tolist() == [False, True] and not out.cav_at_fault.any()
    stateless = detect_collisions(state, nb, backend=backend)
    assert stateless.at_fault[0].tolist() == [False, True]


def test_delayed_cav_braking_by_command_is_its_proper_response():
    """With actuation delay δ = 0.3 s a CAV that commands full braking when an HDV has cut in front of it still
    applies its earlier +3 m/s^2 commands: it responds properly (response time ρ + δ) and is not at fault; one
    that commands +1 m/s^2 is. (Regression: the proper response was judged on the applied acceleration.)"""
    state, nb = _closing_pair()
    cut = np.zeros((1, 2, 2), bool)
    cut[0, 1, 0] = True
    zeros = np.zeros((1, 2, 2), bool)
    resp = CutInResponsibility(
        cut, zeros, PARAMS, revealed=zeros, leader=CutInResponsibility.start(state, nb, PARAMS).leader
    )
    braking = _step_fault(state, nb, resp, -6.0, delay=0.3, pending=3.0)
    assert braking.accel[0, 0] == pytest.approx(3.0) and braking.at_fault[0].tolist() == [False, True]
    pushing = _step_fault(state, nb, resp, 1.0, delay=0.3, pending=3.0)
    assert pushing.at_fault[0].tolist() == [True, True]


def test_cut_out_in_the_source_lane_is_revealed_when_the_follower_starts_a_change():
    """The vehicle between leaves the lane in the very step the follower starts its own lane change: the close
    leader revealed in the follower's source lane is still revealed (the follower chose only the gap it changes
    into). (Regression: any started change denied the excuse; the delay campaign then counted a CAV braking
    behind a standing CAV revealed by an HDV's cut-out as outside the invariant by its own doing.)"""
    before = make_state([[0.0, 8.0, 16.0]], [[0, 0, 0]], target_lane=[[0, 0, 0]])
    resp = CutInResponsibility.start(before, find_neighbours(before, 2), PARAMS)
    after = make_state([[0.0, 8.0, 16.0]], [[0, 1, 0]], target_lane=[[1, 1, 0]], lane_change_elapsed=0.1)
    out = resp.update(after, find_neighbours(after, 2), started=np.array([[True, False, False]]))
    assert out.leader[0, 0].tolist() == [2, 1] and out.revealed[0, 2, 0]


@pytest.mark.parametrize("backend", BACKENDS)
def test_came_from_behind_compares_the_speeds_over_the_step(backend):
    """An HDV rams a CAV from behind while braking hard, ending the step 0.2 m/s slower than it: over the step it
    was the faster one and is at fault, not the CAV. (Regression: the end-of-step speeds made the CAV the
    'faster front vehicle that came from behind'.)"""
    state = make_state([[4.995, 0.0]], [[0, 0]], speed=[[21.4, 21.2]], is_cav=[[True, False]])
    nb = find_neighbours(state, 1)
    zeros = np.zeros((1, 2, 2), bool)
    proper = proper_response([[0.8, -6.0]])
    ends = detect_collisions(state, nb, backend=backend, responsible=zeros, proper=proper)
    assert ends.collided[0].all() and ends.at_fault[0].tolist() == [True, False]  # by end speeds: the CAV
    over = detect_collisions(state, nb, backend=backend, responsible=zeros, proper=proper, mean_speed=[[21.36, 21.5]])
    assert over.at_fault[0].tolist() == [False, True] and not over.cav_at_fault.any()
    with pytest.raises(ValueError, match="mean_speed"):
        detect_collisions(state, nb, backend=backend, responsible=zeros, proper=proper, mean_speed=[[1.0]])


def test_leader_revealed_in_the_target_lane_is_not_the_followers_choice():
    """The follower starts a change into lane 1 behind vehicle 1 (its choice); in the same step 1 leaves lane 1,
    revealing a slow vehicle 2 close ahead: revealed, not the follower's own gap. Had it seen 2 when deciding, 2
    is its choice (no excuse). (Regression: the delay campaign counted such a CAV as outside the invariant by its
    own doing.)"""
    speed = [[20.0, 20.0, 5.0]]  # 2 at 25 m (bumper) and 5 m/s: the invariant needs 49.7 m
    before = make_state([[0.0, 20.0, 30.0]], [[0, 1, 1]], target_lane=[[0, 1, 1]], speed=speed)
    resp = CutInResponsibility.start(before, find_neighbours(before, 3), PARAMS)
    after = make_state([[0.0, 20.0, 30.0]], [[0, 2, 1]], target_lane=[[1, 2, 1]], speed=speed, lane_change_elapsed=0.1)
    started = np.array([[True, False, False]])
    seen = resp.update(after, find_neighbours(after, 3), started=started, chosen=np.array([[1, -1, -1]]))
    assert seen.leader[0, 0].tolist() == [-1, 2] and seen.revealed[0, 2, 0]
    mine = resp.update(after, find_neighbours(after, 3), started=started, chosen=np.array([[2, -1, -1]]))
    assert not mine.revealed[0, 2, 0]


def _alongside(cav_s, hdv_s, cav_d, hdv_d):
    """CAV 0 changing 0 -> 1 at 17 m/s and HDV 1 changing 2 -> 1 at 9 m/s, both into lane 1, at the given
    arc positions and lateral offsets (3 lanes)."""
    state = make_state(
        [[cav_s, hdv_s]], [[0, 2]], target_lane=[[1, 1]], speed=[[17.0, 9.0]], is_cav=[[True, False]],
        lane_change_elapsed=1.0, readonly=False,
    )  # fmt: skip
    state = freeze(dataclasses.replace(state, d=np.array([[cav_d, hdv_d]])))
    return state, find_neighbours(state, 3)


def test_cut_in_stays_responsible_when_the_pair_flips_alongside():
    """The slow HDV cut into lane 1 just ahead of the fast CAV changing into it too; the braking CAV drives
    alongside and its centre passes the HDV's (no lateral contact yet). The HDV is now the follower, and it
    stays responsible towards the CAV until the distance is restored. (Regression: the combined campaign at
    10^7 vehicle-steps lost the pair at the flip and blamed the CAV for the side collision that followed.)"""
    before, nb_before = _alongside(0.0, 6.0, 1.0, 7.0)  # HDV ahead, bumper gap 1 m
    assert nb_before.leader_index[0, 0, 1] == 1
    cut = np.zeros((1, 2, 2), bool)
    cut[0, 1, 0] = True  # [cutter, endangered]
    resp = CutInResponsibility(cut, np.zeros_like(cut), PARAMS, revealed=np.zeros_like(cut), leader=None)
    resp = dataclasses.replace(resp, leader=CutInResponsibility.start(before, nb_before, PARAMS).leader)
    after, nb_after = _alongside(8.0, 7.0, 2.0, 6.0)  # the CAV's centre 1 m ahead; |d| 4 m: no contact
    assert nb_after.leader_index[0, 1, 1] == 0  # the HDV now follows the CAV in lane 1
    flipped = resp.update(after, nb_after, started=np.zeros((1, 2), bool))
    assert flipped.responsible[0, 1, 0] and flipped.responsible.sum() == 1
    far, nb_far = _alongside(80.0, 7.0, 4.0, 4.0)  # CAV 68 m ahead at 17 m/s of a 9 m/s HDV: restored
    assert not flipped.update(far, nb_far, started=np.zeros((1, 2), bool)).responsible.any()


@pytest.mark.parametrize("backend", BACKENDS)
def test_flipped_pair_collision_blames_the_cutter(backend):
    """The HDV that cut in slides into the side of the faster CAV that passed it alongside while braking: the HDV
    (rear, ``responsible[b, rear, front]``) is at fault, the braking CAV is not; a CAV that did not brake is at
    fault too; without the pair state the faster front CAV 'came from behind' and alone is at fault."""
    state, nb = _alongside(8.0, 7.0, 3.0, 4.5)  # |d| 1.5 m < 2 m: overlapping
    flipped = np.zeros((1, 2, 2), bool)
    flipped[0, 1, 0] = True
    braking = detect_collisions(state, nb, backend=backend, responsible=flipped, proper=proper_response([[-6, 2.7]]))
    assert braking.collided[0].all() and braking.at_fault[0].tolist() == [False, True]
    assert not braking.cav_at_fault.any()
    pushing = detect_collisions(state, nb, backend=backend, responsible=flipped, proper=proper_response([[1.0, 2.7]]))
    assert pushing.at_fault[0].tolist() == [True, True]
    zeros = np.zeros((1, 2, 2), bool)
    unaware = detect_collisions(state, nb, backend=backend, responsible=zeros, proper=proper_response([[-6, 2.7]]))
    assert unaware.at_fault[0].tolist() == [True, False]
