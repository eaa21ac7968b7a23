"""Known-free road (:mod:`cavshield.env.sensing.free_space`): memory, sharing, knowledge."""

from __future__ import annotations

import numpy as np
import pytest

from cavshield.env.neighbours import find_neighbours
from cavshield.env.safety.proven_shield import ShieldedHook
from cavshield.env.scenarios import registry
from cavshield.env.sensing.free_space import FreeSpaceConfig, KnownFreeRoad
from cavshield.env.simulator import SimConfig, step
from cavshield.shield.params import ShieldParams


def _run(share: bool, steps: int = 150, seed: int = 7):
    cfg = registry.make_config("obstacle-corner", n_vehicles=30, cav_ratio=0.6, density=0.3, n_lanes=3)
    sim = SimConfig(n_lanes=3)
    rng = np.random.default_rng(seed)
    state = registry.initial_state(cfg, 2, rng)
    road = KnownFreeRoad(cfg.road, 2, cfg.n_cav, FreeSpaceConfig(share=share))
    hook = ShieldedHook(ShieldParams(), sim_config=sim, visibility=road, mpc=False)
    nb = find_neighbours(state, 3)
    proposed = np.zeros(state.shape, dtype=np.int64)
    history = []
    for _ in range(steps):
        front = (state.s + state.length / 2)[:, : cfg.n_cav]
        state, info = step(state, proposed, sim, rng, hook, neighbours=nb)
        nb = info.neighbours_after
        history.append((front, road.free.copy(), road.known.copy(), road.own_known.copy()))
    return history, state


@pytest.fixture(scope="module")
def runs():
    return _run(False), _run(True)


def test_known_free_never_shrinks_faster_than_the_ego_travels(runs):
    """F(t + 1) >= F(t) - travel for every CAV and lane: the premise of Lemma L13 (memory)."""
    for history, state in runs:
        ring = state.road_length[:, None, None]
        for (f0, free0, *_), (f1, free1, *_) in zip(history, history[1:]):
            travel = np.mod(f1 - f0 + ring[..., 0] / 2, ring[..., 0]) - ring[..., 0] / 2
            assert np.all(free1 >= free0 - travel[..., None] - 1e-9)


def test_sharing_extends_what_is_known(runs):
    """Same seeds: shared reports give at least the own knowledge, and strictly more somewhere."""
    (off, _), (on, _) = runs
    free_off = np.stack([h[1] for h in off])
    free_on = np.stack([h[1] for h in on])
    assert free_on.mean() > free_off.mean()
    known_off = np.stack([h[2] for h in off])
    assert np.array_equal(known_off, np.stack([h[3] for h in off]))  # off: own sensors only
    assert np.stack([h[2] for h in on]).sum() > np.stack([h[3] for h in on]).sum()


def test_invalid_config():
    """Bad fields raise ValueError naming them."""
    with pytest.raises(ValueError, match="hops"):
        FreeSpaceConfig(hops=0)
    with pytest.raises(ValueError, match="latency_steps"):
        FreeSpaceConfig(latency_steps=0)
