"""Run a grid of cells as Ray tasks, with a cell cache that makes an interrupted grid resume.

Execution: every cell is one Ray task (``ray.remote`` with the cell's CPU count declared,
:data:`CELL_CPUS`), running :func:`cavshield.reproduce.cells.run_cell` with one torch thread. ``ray.init()``
starts a local cluster when no address is given (nothing to install or start by hand); ``address`` joins an
existing cluster (``ray start --head`` on one machine, ``ray start --address ...`` on the others), so the
same grid runs on many machines with no code change. A cell that needs another's result receives it as a
Ray object reference (or, when cached, as the value), so Ray orders them.

Cache: each finished cell is written by the driver, atomically, to ``<out>/cells/<hash>.json``
(:func:`cavshield.reproduce.cells.cell_hash`): its kind, label, canonical configuration, status, result or
error with traceback, and wall time. A later run reads every ``ok`` record back instead of running the cell,
so an interrupted run resumes and a changed configuration recomputes only the cells whose hash changed.
A failed cell (its exception, or a worker that died) is recorded with its traceback, does not stop the
others, and is retried by the next run; a cell whose dependency failed fails with that reason.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
import traceback
from pathlib import Path
from typing import Any

from cavshield.env.ray_pool import init_local_ray as init_ray
from cavshield.reproduce.cells import canonical, cell_hash, dependencies
from cavshield.shield.files import write_json_atomic

#: Folder of the cell cache inside the output directory.
CELLS_DIR = "cells"
#: CPUs each kind of cell declares to Ray (every cell runs one torch thread and one simulator).
CELL_CPUS: dict[str, float] = {"simulate": 1, "train": 1, "evaluate": 1, "headway": 1, "perception": 1}
#: Submission rank of each kind (lower first): the longest cells, which need no other cell, start first, so the
#: grid does not end on one long cell while the other CPUs idle.
SUBMIT_RANK: dict[str, int] = {"perception": 0, "train": 1, "simulate": 2, "evaluate": 2, "headway": 2}


def submission_order(cells: list[Any]) -> list[Any]:
    """``cells`` by :data:`SUBMIT_RANK`, stable; a dependency still precedes the cells that need it, because
    no kind of a lower rank needs a cell of a higher one."""
    return sorted(cells, key=lambda cell: SUBMIT_RANK[type(cell).kind])


@dataclasses.dataclass
class GridRun:
    """Outcome of :func:`run_grid`: every cell's record by hash, and which were computed now."""

    records: dict[str, dict[str, Any]]
    """Hash → record (``status`` ``ok`` with ``result``, or ``failed`` with ``error`` and ``traceback``)."""
    computed: list[str]
    """Hashes of the cells run in this call (the others came from the cache)."""
    wall_seconds: float
    """Wall time of the call [s]."""

    @property
    def failed(self) -> list[dict[str, Any]]:
        """Records of the failed cells."""
        return [r for r in self.records.values() if r["status"] != "ok"]

    def result(self, cell: Any) -> dict[str, Any] | None:
        """The result of ``cell``, or None when it failed or was not run."""
        record = self.records.get(cell_hash(cell))
        return record["result"] if record is not None and record["status"] == "ok" else None


def cache_path(out: Path, digest: str) -> Path:
    """Cache file of the cell with hash ``digest``."""
    return Path(out) / CELLS_DIR / f"{digest}.json"


def read_cached(out: Path, digest: str) -> dict[str, Any] | None:
    """The cached ``ok`` record of ``digest``, or None (missing, failed, or unreadable: run it again)."""
    path = cache_path(out, digest)
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return record if record.get("status") == "ok" and record.get("hash") == digest else None


def execute_cell(cell: Any, workdir: str, *deps: dict[str, Any]) -> dict[str, Any]:
    """Run one cell and return its record; never raises (a failure is a ``failed`` record).

    ``deps``: the records of the cell's dependencies, in order. Runs with ``torch.set_num_threads(1)``."""
    started = time.perf_counter()
    record: dict[str, Any] = {
        "hash": cell_hash(cell),
        "kind": type(cell).kind,
        "label": cell.label(),
        "config": canonical(cell),
        "host": os.uname().nodename,
    }
    broken = [d for d in deps if d.get("status") != "ok"]
    if broken:
        record.update(
            status="failed",
            error=f"dependency failed: {broken[0]['label']} ({broken[0]['hash']}): {broken[0].get('error')}",
            traceback=None,
            wall_s=0.0,
        )
        return record
    try:
        try:
            import torch

            torch.set_num_threads(1)
        except ImportError:  # a simulate-only install has no torch; its cells need none
            pass
        from cavshield.reproduce.cells import run_cell

        result = run_cell(cell, workdir, tuple(d["result"] for d in deps))
        record.update(status="ok", result=result, error=None, traceback=None)
    except Exception as error:  # a failed cell is reported, the grid goes on
        record.update(status="failed", result=None, error=f"{type(error).__name__}: {error}")
        record["traceback"] = traceback.format_exc()
    record["wall_s"] = time.perf_counter() - started
    return record


def run_grid(
    cells: list[Any],
    out: str | Path,
    address: str | None = None,
    num_cpus: int | None = None,
    progress: bool = True,
) -> GridRun:
    """Run every cell of ``cells`` not in the cache of ``out`` as a Ray task (module docstring).

    ``cells`` must list each dependency before the cells that need it
    (:func:`cavshield.reproduce.grids.all_cells`); ``address``: a Ray cluster to join (None: a local one of
    ``num_cpus`` CPUs). Training cells write their runs to ``<out>/runs/<hash>`` on the worker's machine."""
    import ray
    from tqdm import tqdm

    started = time.perf_counter()
    out = Path(out).resolve()
    (out / CELLS_DIR).mkdir(parents=True, exist_ok=True)
    records: dict[str, dict[str, Any]] = {}
    for cell in cells:
        cached = read_cached(out, cell_hash(cell))
        if cached is not None:
            records[cell_hash(cell)] = cached
    todo = submission_order([c for c in cells if cell_hash(c) not in records])
    owned = init_ray(address, num_cpus) if todo else False
    computed: list[str] = []
    try:
        remote = ray.remote(execute_cell) if todo else None
        pending: dict[Any, str] = {}
        refs: dict[str, Any] = {}
        for cell in todo:
            digest = cell_hash(cell)
            args = []
            for dep in dependencies(cell):
                dep_digest = cell_hash(dep)
                if dep_digest in records:
                    args.append(records[dep_digest])
                elif dep_digest in refs:
                    args.append(refs[dep_digest])
                else:
                    raise ValueError(f"run_grid: dependency {dep.label()} of {cell.label()} is not listed before it")
            ref = remote.options(num_cpus=CELL_CPUS[type(cell).kind], max_retries=0).remote(cell, str(out), *args)
            refs[digest] = ref
            pending[ref] = digest
            computed.append(digest)
        labels = {cell_hash(c): c.label() for c in cells}
        bar = tqdm(total=len(cells), initial=len(cells) - len(todo), unit="cell", disable=not progress, desc="cells")
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                digest = pending.pop(ref)
                try:
                    record = ray.get(ref)
                except Exception as error:  # the worker died, or Ray could not run the task
                    record = {
                        "hash": digest,
                        "label": labels[digest],
                        "status": "failed",
                        "result": None,
                        "error": f"{type(error).__name__}: {error}",
                        "traceback": traceback.format_exc(),
                        "wall_s": None,
                    }
                records[digest] = record
                write_json_atomic(cache_path(out, digest), record)
                bar.update(1)
                if record["status"] != "ok":
                    bar.write(f"cell failed: {record['label']}: {record['error']}")
        bar.close()
    finally:
        if owned:
            ray.shutdown()
    return GridRun(records, computed, time.perf_counter() - started)
