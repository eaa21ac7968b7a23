"""The reproduction report: ``REPORT.md`` with the paper's figures beside ours, plots, data and provenance.

For each artefact (:mod:`cavshield.reproduce.grids`) the writer builds a table (the paper's numbers from
:mod:`cavshield.reproduce.paper` beside ours), a PNG plot, the raw rows as ``data/<name>.csv`` and
``data/<name>.json``, and a "where we differ" list computed from the measured numbers (no sentence states a
result that the data does not show). Statistics: mean ± standard error (sample std / √n; "–" for n = 1) over
seeds for trained cells, over episodes for rule cells.

The report also lists the safety invariants (:func:`invariants`), every failed cell with its error, the
preset and every cell's configuration (``config.json``), the git revision and the wall time.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import subprocess
from pathlib import Path
from typing import Any

import numpy as np

from cavshield.reproduce.cells import canonical, cell_hash
from cavshield.reproduce.executor import GridRun
from cavshield.reproduce.grids import Artefact, Preset
from cavshield.reproduce.sections import SECTIONS
from cavshield.shield.files import write_json_atomic, write_text_atomic


# ----- invariants, provenance, writing -----------------------------------------------------------------------
def invariants(artefacts: list[Artefact], grid: GridRun) -> list[tuple[str, bool, str]]:
    """The safety invariants every preset checks: (name, held, measurement).

    1. no cell of a shielded run (sweep, safe-ac training and evaluation, rule baselines) executed an unsafe
       action (ground-truth audit);
    2. no collision with a CAV at fault in any shielded run;
    3. every cell ran (none failed).
    """
    unsafe, fault = 0, 0
    checked = 0
    for artefact in artefacts:
        for entry in artefact.entries:
            r = grid.result(entry.cell)
            if r is None:
                continue
            kind = type(entry.cell).kind
            if kind == "simulate":
                unsafe += int(sum(r["per_episode"]["unsafe"]))
                fault += int(sum(r["per_episode"]["cav_at_fault_collision"]))
                checked += 1
            elif kind == "train" and entry.cell.algo == "safe-ac":
                unsafe += int(r["summary"]["unsafe_total"])
                checked += 1
            elif kind == "evaluate" and r.get("shielded"):
                unsafe += int(r["unsafe_actions"])
                fault += int(r["cav_at_fault_collisions"])
                checked += 1
    failed = grid.failed
    return [
        ("shielded runs execute no unsafe action", unsafe == 0, f"{unsafe} unsafe actions in {checked} shielded cells"),
        ("no collision with a CAV at fault in shielded runs", fault == 0, f"{fault} CAV-at-fault collisions"),
        ("every cell ran", not failed, f"{len(failed)} failed of {len(grid.records)}"),
    ]


def git_revision(where: Path | None = None) -> str:
    """``git rev-parse HEAD`` of the source (with ``-dirty`` when the tree has changes), or ``unknown``."""
    import cavshield

    where = where or Path(cavshield.__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return "unknown (not a git checkout)"
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=where,
            capture_output=True,
            text=True,
            timeout=10,
        )
        return head.stdout.strip() + ("-dirty" if status.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown (git not available)"


def _csv(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return ""
    keys = list(dict.fromkeys(k for r in rows for k in r))
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=keys)
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()


def _clean(x: Any) -> Any:
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return _clean(x.item())
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


def write_report(
    out: str | Path, preset: Preset, artefacts: list[Artefact], grid: GridRun, command: str, ray_address: str | None
) -> Path:
    """Write ``REPORT.md``, ``config.json``, ``data/*.csv|json`` and the PNG plots into ``out``; the report's path."""
    out = Path(out)
    (out / "data").mkdir(parents=True, exist_ok=True)
    revision = git_revision()
    checks = invariants(artefacts, grid)
    lines = [
        f"# Reproduction report ({preset.name})",
        "",
        "Han et al., *Shared Information-Based Safe And Efficient Behavior Planning For Connected Autonomous "
        "Vehicles* (AAAI-23), Section 'Experiment', beside cavshield.",
        "",
        f"- command: `{command}`",
        f"- git revision: `{revision}`",
        f"- Ray: {'cluster at ' + ray_address if ray_address else 'local cluster (ray.init())'}",
        f"- cells: {len(grid.records)} ({len(grid.computed)} computed in this run, "
        f"{len(grid.records) - len(grid.computed)} from the cache `cells/`), {len(grid.failed)} failed",
        f"- wall time of this run: {grid.wall_seconds:.0f} s",
        "- configuration: `config.json` (the preset and every cell's configuration and hash)",
        "",
        "Absolute numbers come from a different simulator (our vectorised ring-road freeway with IDM/MOBIL "
        "human drivers, not CARLA) and, for learning, from much shorter training: ratios and shapes are what "
        "should match. Numbers of the paper's figures are not in its source (empty `\\includegraphics`): where "
        "only its text states them, they are marked so.",
        "",
        "## Safety invariants",
        "",
    ]
    lines += [f"- [{'PASS' if ok else 'FAIL'}] {name}: {detail}" for name, ok, detail in checks]
    lines.append("")
    for artefact in artefacts:
        lines += [f"## {artefact.title}", ""]
        if artefact.unavailable:
            lines += [artefact.unavailable, ""]
            continue
        section = SECTIONS[artefact.name](artefact, grid, preset)
        lines += [section.text, ""]
        if section.figure is not None:
            section.figure.savefig(out / f"{artefact.name}.png", dpi=110)
            import matplotlib.pyplot as plt

            plt.close(section.figure)
            lines += [f"![{artefact.name}]({artefact.name}.png)", ""]
        write_text_atomic(out / "data" / f"{artefact.name}.csv", _csv(section.rows))
        write_json_atomic(out / "data" / f"{artefact.name}.json", _clean(section.rows))
        lines.append(f"Data: [`data/{artefact.name}.csv`](data/{artefact.name}.csv), `data/{artefact.name}.json`.")
        missing = [e.cell.label() for e in artefact.entries if grid.result(e.cell) is None]
        if missing:
            lines.append(f"Missing (failed) cells: {', '.join(missing)}.")
        lines.append("")
        if section.differences:
            lines += ["**Where we differ and why** (from the numbers above):", ""]
            lines += [f"- {d}" for d in section.differences]
            lines.append("")
    failed = grid.failed
    lines += ["## Failed cells", ""]
    if not failed:
        lines += ["none", ""]
    for record in failed:
        lines += [f"- `{record['hash']}` {record['label']}: {record['error']}"]
        if record.get("traceback"):
            lines += [
                "  <details><summary>traceback</summary>",
                "",
                "  ```",
                *("  " + t for t in record["traceback"].splitlines()),
                "  ```",
                "  </details>",
            ]
    lines.append("")
    config = {
        "preset": _clean(dataclasses.asdict(preset)),
        "git_revision": revision,
        "artefacts": {
            a.name: {
                "unavailable": a.unavailable,
                "cells": [
                    {"coords": e.coords, "hash": cell_hash(e.cell), "config": canonical(e.cell)} for e in a.entries
                ],
            }
            for a in artefacts
        },
    }
    write_json_atomic(out / "config.json", _clean(config))
    path = out / "REPORT.md"
    write_text_atomic(path, "\n".join(lines))
    return path
