"""``cavshield reproduce``: the paper's experiments beside ours, every cell a Ray task, one REPORT.md.

``cavshield reproduce [--quick | --standard | --full] [--out DIR] [--address HOST:PORT] [--num-cpus N]``
builds the preset's artefacts (:mod:`cavshield.reproduce.grids`), runs the cells that are not cached in
``DIR/cells/`` on Ray (:mod:`cavshield.reproduce.executor`; a local cluster unless ``--address``), and writes
``DIR/REPORT.md`` with its plots, data and configuration (:mod:`cavshield.reproduce.report`). Exit status 0
when every cell ran and every safety invariant held, 1 otherwise (the report says which).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path


def register(subparsers) -> None:
    """Add the ``reproduce`` sub-command."""
    parser = subparsers.add_parser(
        "reproduce",
        help="the paper's experiments beside ours (Ray grid, cell cache, REPORT.md)",
        description=__doc__.split("\n\n")[0].replace("``", ""),
    )
    size = parser.add_mutually_exclusive_group()
    size.add_argument(
        "--quick", dest="preset", action="store_const", const="quick", help="tiny cells, the CI path (default)"
    )
    size.add_argument(
        "--standard", dest="preset", action="store_const", const="standard", help="the shapes with error bars (hours)"
    )
    size.add_argument("--full", dest="preset", action="store_const", const="full", help="the paper's grid (a cluster)")
    parser.set_defaults(preset="quick")
    parser.add_argument("--out", type=Path, default=None, help="report folder (default reports/<preset>)")
    parser.add_argument("--address", default=None, help="join the Ray cluster at HOST:PORT (default: a local one)")
    parser.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray cluster (default: all)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=_run)


def reproduce(
    preset_name: str,
    out: Path,
    address: str | None = None,
    num_cpus: int | None = None,
    progress: bool = True,
    command: str = "cavshield reproduce",
):
    """Run the preset's grid and write the report; ``(report path, GridRun, invariants)``."""
    from cavshield.reproduce.executor import run_grid
    from cavshield.reproduce.grids import PRESETS, all_cells, build_artefacts
    from cavshield.reproduce.report import invariants, write_report

    if preset_name not in PRESETS:
        raise ValueError(f"preset must be one of {', '.join(PRESETS)}, got {preset_name!r}")
    if num_cpus is not None and address is not None:
        raise ValueError("--num-cpus sizes a local cluster; it cannot be combined with --address")
    preset = PRESETS[preset_name]
    artefacts = build_artefacts(preset)
    grid = run_grid(all_cells(artefacts), out, address=address, num_cpus=num_cpus, progress=progress)
    path = write_report(out, preset, artefacts, grid, command, address)
    return path, grid, invariants(artefacts, grid)


def _run(args: argparse.Namespace) -> int:
    out = args.out or Path("reports") / args.preset
    command = "cavshield " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:] else "cavshield reproduce"
    path, grid, checks = reproduce(args.preset, out, args.address, args.num_cpus, not args.no_progress, command)
    for name, ok, detail in checks:
        print(f"[{'PASS' if ok else 'FAIL'}] {name}: {detail}")
    print(
        f"{len(grid.records)} cells ({len(grid.computed)} computed, {len(grid.failed)} failed) in {grid.wall_seconds:.0f} s"
    )
    print(f"report: {path}")
    return 0 if all(ok for _, ok, _ in checks) else 1
