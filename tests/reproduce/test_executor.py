"""The Ray executor: the cell cache resumes, a changed cell alone recomputes, a failed cell is kept apart."""

import dataclasses
import json

import pytest

from cavshield.reproduce.cells import EvalCell, HeadwayCell, SimulateCell, TrainCell, cell_hash
from cavshield.reproduce.executor import cache_path, execute_cell, run_grid

pytestmark = pytest.mark.usefixtures("local_ray")


def _sim(ratio, steps=20):
    return SimulateCell(cav_ratio=ratio, density=0.6, episodes=2, steps=steps)


def test_second_run_recomputes_nothing_and_a_changed_cell_alone(tmp_path):
    """A second run over the same grid runs no task; changing one cell's field runs exactly that cell."""
    cells = [_sim(0.0), _sim(0.5), _sim(1.0)]
    first = run_grid(cells, tmp_path, progress=False)
    assert sorted(first.computed) == sorted(cell_hash(c) for c in cells)
    assert all(r["status"] == "ok" for r in first.records.values())
    for c in cells:
        assert json.loads(cache_path(tmp_path, cell_hash(c)).read_text())["status"] == "ok"
    second = run_grid(cells, tmp_path, progress=False)
    assert second.computed == []
    assert {h: r["result"] for h, r in second.records.items()} == {h: r["result"] for h, r in first.records.items()}
    changed = [cells[0], dataclasses.replace(cells[1], steps=21), cells[2]]
    third = run_grid(changed, tmp_path, progress=False)
    assert third.computed == [cell_hash(changed[1])]


def test_a_failed_cell_is_reported_and_the_others_are_kept(tmp_path):
    """A cell that raises is recorded with its error and traceback, a cell that depends on it fails with that
    reason, the other cells succeed and stay cached, and the next run retries only the failed ones."""
    bad_training = TrainCell(
        algo="safe-ac", density=0.3, seed=1, episodes=1, steps=2, num_envs=1, overrides=(("hidden_size", -1),)
    )
    cells = [
        _sim(0.5),
        EvalCell(policy="no-such-policy", density=0.3, episodes=1, steps=2, num_envs=1),
        bad_training,
        HeadwayCell(policy=bad_training, density=0.3, steps=2),
    ]
    grid = run_grid(cells, tmp_path, progress=False)
    records = [grid.records[cell_hash(c)] for c in cells]
    assert records[0]["status"] == "ok"
    assert records[1]["status"] == "failed" and "no-such-policy" in records[1]["error"]
    assert "Traceback" in records[1]["traceback"]
    assert records[2]["status"] == "failed" and "Args.hidden_size" in records[2]["error"]
    assert records[3]["status"] == "failed" and records[3]["error"].startswith("dependency failed: train")
    assert len(grid.failed) == 3
    again = run_grid(cells, tmp_path, progress=False)
    assert sorted(again.computed) == sorted(cell_hash(c) for c in cells[1:])


def test_execute_cell_never_raises():
    """execute_cell turns any exception into a failed record (the task itself always returns)."""
    record = execute_cell(EvalCell(policy="nope", density=0.3, episodes=1, steps=1, num_envs=1), "/nonexistent")
    assert record["status"] == "failed" and record["kind"] == "evaluate" and record["wall_s"] >= 0
