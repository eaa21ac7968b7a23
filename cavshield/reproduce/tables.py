"""Tables of the reproduction report: mean ± standard error, Markdown tables, and one artefact's section."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from cavshield.reproduce.executor import GridRun
from cavshield.reproduce.grids import Artefact


def mean_se(values) -> tuple[float, float]:
    """Mean and standard error (sample std / √n; NaN for n < 2) of the finite values; NaN, NaN if none.

    >>> mean_se([1.0, 2.0, 3.0])
    (2.0, 0.5773502691896258)
    """
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if x.size == 0:
        return math.nan, math.nan
    return float(x.mean()), float(x.std(ddof=1) / math.sqrt(x.size)) if x.size > 1 else math.nan


def fmt(mean: float, se: float = math.nan, digits: int = 2) -> str:
    """``mean ± se`` (``–`` for a missing mean, no ``±`` for a missing SE)."""
    if mean is None or not math.isfinite(mean):
        return "–"
    return f"{mean:.{digits}f}" + (f" ± {se:.{digits}f}" if se is not None and math.isfinite(se) else "")


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


@dataclasses.dataclass
class Section:
    """One artefact's part of the report."""

    text: str
    rows: list[dict[str, Any]]
    figure: Any = None  # a matplotlib Figure, or None
    differences: list[str] = dataclasses.field(default_factory=list)


def results(artefact: Artefact, grid: GridRun) -> list[tuple[dict, Any]]:
    """(coords, result) of each entry whose cell succeeded."""
    out = []
    for entry in artefact.entries:
        result = grid.result(entry.cell)
        if result is not None:
            out.append((entry.coords, result))
    return out
