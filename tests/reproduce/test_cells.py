"""Cells: validation, and a hash that is stable and changes with every configuration field."""

import dataclasses
import json
import os
import subprocess
import sys

import pytest

from cavshield.reproduce.cells import (
    CELL_TYPES,
    EvalCell,
    HeadwayCell,
    PerceptionCell,
    SimulateCell,
    TrainCell,
    canonical,
    cell_hash,
)

TRAIN = TrainCell(algo="safe-ac", density=0.3, seed=1, episodes=2, steps=5, num_envs=2, overrides=(("hidden_size", 8),))
CELLS = [
    SimulateCell(cav_ratio=0.5, density=0.3, episodes=2, steps=10),
    TRAIN,
    EvalCell(policy="idm-gap", density=0.3, episodes=2, steps=5, num_envs=2),
    EvalCell(policy=TRAIN, density=0.3, episodes=2, steps=5, num_envs=2),
    HeadwayCell(policy=TRAIN, density=0.6, steps=5),
    PerceptionCell(heldout=3, repeats=1),
]
#: A different valid value for every field of every cell type.
OTHER = {
    "cav_ratio": 0.25,
    "density": 0.45,
    "episodes": 3,
    "steps": 7,
    "seed": 9,
    "controller": "idm",
    "cav_lanes": "keep",
    "n_vehicles": 12,
    "algo": "maddpg",
    "num_envs": 3,
    "overrides": (("hidden_size", 16),),
    "policy": "keep-lane",
    "scenario": "obstacle-corner",
    "sharing": False,
    "heldout": 4,
    "repeats": 2,
}


@pytest.mark.parametrize("cell", CELLS, ids=lambda c: type(c).kind)
def test_hash_changes_with_every_field(cell):
    """Replacing any one field by another valid value gives another hash."""
    for field in dataclasses.fields(cell):
        value = OTHER[field.name]
        if isinstance(cell, HeadwayCell) and field.name == "policy":
            value = dataclasses.replace(TRAIN, seed=2)
        changed = dataclasses.replace(cell, **{field.name: value})
        assert cell_hash(changed) != cell_hash(cell), field.name


def test_hash_follows_nested_cells_and_normalises_numbers():
    """An evaluation's hash changes with its training cell's; density 1 and 1.0 are one cell."""
    evaluation = EvalCell(policy=TRAIN, density=0.3, episodes=2, steps=5, num_envs=2)
    other = dataclasses.replace(evaluation, policy=dataclasses.replace(TRAIN, overrides=(("hidden_size", 9),)))
    assert cell_hash(other) != cell_hash(evaluation)
    assert cell_hash(SimulateCell(cav_ratio=1, density=1, episodes=1, steps=1)) == cell_hash(
        SimulateCell(cav_ratio=1.0, density=1.0, episodes=1, steps=1)
    )
    # kinds are part of the identity: the same numbers under two kinds are two cells
    assert canonical(TRAIN)["kind"] == "train" and set(CELL_TYPES) == {type(c).kind for c in CELLS}


def test_hash_is_stable_across_processes():
    """The hash is a function of the configuration alone (same in a fresh interpreter, other hash seed)."""
    code = (
        "import json; from tests.reproduce.test_cells import CELLS; from cavshield.reproduce.cells import cell_hash; "
        "print(json.dumps([cell_hash(c) for c in CELLS]))"
    )
    env = dict(os.environ, PYTHONHASHSEED="12345")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == [cell_hash(c) for c in CELLS]


@pytest.mark.parametrize(
    "build, field",
    [
        (lambda: SimulateCell(cav_ratio=1.5, density=0.3, episodes=1, steps=1), "SimulateCell.cav_ratio"),
        (lambda: SimulateCell(cav_ratio=0.5, density=0.0, episodes=1, steps=1), "SimulateCell.density"),
        (lambda: SimulateCell(cav_ratio=0.5, density=0.3, episodes=0, steps=1), "SimulateCell.episodes"),
        (lambda: dataclasses.replace(TRAIN, algo="dqn"), "TrainCell.algo"),
        (lambda: dataclasses.replace(TRAIN, overrides=(("seed", 3),)), "TrainCell.overrides"),
        (lambda: dataclasses.replace(TRAIN, overrides=(("z", 1), ("a", 2))), "TrainCell.overrides"),
        (lambda: EvalCell(policy=3, density=0.3, episodes=1, steps=1, num_envs=1), "EvalCell.policy"),
        (lambda: HeadwayCell(policy="idm-gap", density=0.3, steps=1), "HeadwayCell.policy"),
        (lambda: PerceptionCell(heldout=0), "PerceptionCell.heldout"),
    ],
)
def test_bad_cells_raise_naming_the_field(build, field):
    """An invalid cell raises ValueError naming the field."""
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        build()


def test_doctests():
    """The examples in the docstrings of cells and report hold."""
    import doctest

    from cavshield.reproduce import cells, report

    for module in (cells, report):
        assert doctest.testmod(module).failed == 0
