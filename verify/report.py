"""Results of the verification parts, the final table, the JSON report and the counterexample files.

Every part returns a :class:`PartResult`. ``margin`` is the smallest safety margin the part found
(metres: headway minus D_s, or the invariant's slack; negative means violated). A violating part
carries ``counterexample``: a JSON object with the part's name under ``"part"`` and everything
``cavshield verify --replay`` needs to re-run that exact case (:mod:`cavshield.verify.replay`).
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

from cavshield.shield import files


@dataclasses.dataclass
class PartResult:
    """Outcome of one verification part."""

    part: str
    """Name of the part (``proofs``, ``grid``, ``properties``, ``falsify``, ``cut-in``)."""
    cases: int
    """Number of cases checked (lemmas, (point, neighbour behaviour, action) triples, examples, episodes)."""
    violations: int
    """Number of cases that failed."""
    margin: float  # [m]
    """Smallest margin found (NaN where the part has none, e.g. proofs)."""
    seconds: float  # [s]
    """Wall-clock time of the part."""
    details: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Part-specific extra information (JSON-serialisable)."""
    counterexample: dict[str, Any] | None = None
    """The worst violating case, replayable, or ``None``."""
    error: str | None = None
    """Set when the part could not run at all (counts as a failure)."""

    @property
    def ok(self) -> bool:
        """No violation and no error."""
        return self.violations == 0 and self.error is None

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (NaN margins become ``null``)."""
        out = dataclasses.asdict(self)
        out["margin"] = None if not math.isfinite(self.margin) else self.margin
        out["ok"] = self.ok
        return out


def _format_margin(margin: float) -> str:
    if math.isnan(margin):
        return "-"
    if math.isinf(margin):
        return "inf"
    return f"{margin:.3g} m"


def format_table(results: list[PartResult]) -> str:
    """The final report table: part, cases checked, violations, smallest margin, time."""
    header = ("part", "cases checked", "violations", "smallest margin", "time")
    rows = [header]
    for result in results:
        violations = str(result.violations) if result.error is None else f"{result.violations} (error)"
        rows.append(
            (result.part, f"{result.cases:,}", violations, _format_margin(result.margin), f"{result.seconds:.1f} s")
        )
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    lines = []
    for index, row in enumerate(rows):
        lines.append(
            "  ".join(cell.ljust(widths[i]) if i == 0 else cell.rjust(widths[i]) for i, cell in enumerate(row))
        )
        if index == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def write_json_atomic(path: str | os.PathLike[str], data: Any) -> None:
    """Write ``data`` as strict JSON (no NaN) to ``path`` atomically (:func:`cavshield.shield.files.write_json_atomic`)."""
    files.write_json_atomic(path, data, sort_keys=False, allow_nan=False, default=_json_default)


def _json_default(value: Any) -> Any:
    """numpy scalars / arrays and non-finite floats in JSON."""
    import numpy as np

    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")


def sanitize(value: Any) -> Any:
    """Replace non-finite floats by strings ("inf", "-inf", "nan") recursively, so that JSON is strict."""
    import numpy as np

    if isinstance(value, dict):
        return {k: sanitize(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [sanitize(v) for v in value]
    if isinstance(value, np.ndarray):
        return sanitize(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value
