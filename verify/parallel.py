"""Spread independent work units over Ray tasks (:func:`cavshield.env.ray_pool.map_tasks`, one CPU each).

Work is always cut into the same units whatever the number of workers (the unit boundaries depend on
the problem size only), every unit is a pure function of its arguments (seeds included), and results
are returned in unit order: a run gives identical results for any ``--workers K``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from tqdm import tqdm


def run_units(
    function: Callable[..., Any],
    units: Sequence[tuple],
    workers: int,
    description: str,
    unit_weights: Sequence[int] | None = None,
    progress: bool = True,
    unit: str = "case",
) -> list[Any]:
    """``[function(*unit) for unit in units]``, over ``workers`` Ray tasks at a time, with a tqdm progress bar.

    Args:
        function: a module-level (picklable) function.
        units: argument tuples, one per work unit.
        workers: CPUs of the local Ray cluster (the units run as Ray tasks of one CPU each); ``1`` runs them
            in this process.
        description: label of the progress bar.
        unit_weights: progress increment of each unit (e.g. its number of cases); default 1 each.
        progress: show the progress bar (on stderr).
        unit: what one weight counts (progress bar label).
    """
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    weights = list(unit_weights) if unit_weights is not None else [1] * len(units)
    results: list[Any] = [None] * len(units)
    with tqdm(
        total=sum(weights),
        desc=description,
        unit=unit,
        unit_scale=bool(unit_weights),
        disable=not progress,
        leave=True,
        dynamic_ncols=True,
    ) as bar:
        if workers == 1 or len(units) <= 1:
            for index, unit in enumerate(units):
                results[index] = function(*unit)
                bar.update(weights[index])
            return results
        from cavshield.env.ray_pool import map_tasks

        def advance(index: int, _result: Any) -> None:
            bar.update(weights[index])

        results = map_tasks(function, units, workers, on_result=advance)
    return results
