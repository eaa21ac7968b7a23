"""Scalar logging for training runs: long-format CSV (always), TensorBoard (``--tensorboard``), reward PNG.

``scalars.csv`` has the columns ``key,value,step`` (``step`` = decision steps of the batch so far),
one row per logged scalar, like TensorBoard's event stream, so a plot or a resume can filter it by
key and step. The keys are fixed and defined in ``planner/LOGGING.md``.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

from cavshield.shield.files import write_text_atomic

#: Name of the long-format scalar log inside a run directory.
SCALARS_FILE = "scalars.csv"
#: Name of the reward-curve figure inside a run directory.
REWARD_CURVE_FILE = "reward_curve.png"
#: Hyper-parameter table written once per run.
HYPERPARAMETERS_FILE = "hyperparameters.md"
#: TensorBoard event folder inside a run directory (``cavshield train --tensorboard``).
TENSORBOARD_DIR = "tensorboard"


class ScalarLogger:
    """Append ``(key, value, step)`` rows to ``scalars.csv`` and, with ``tensorboard``, to TensorBoard events
    under ``RUN_DIR/tensorboard`` (``ValueError`` when the tensorboard package is missing)."""

    def __init__(self, run_dir: str | Path, tensorboard: bool = False) -> None:
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.run_dir / SCALARS_FILE
        new = not self.path.exists()
        self._handle = open(self.path, "a", newline="", encoding="utf-8")
        self._csv = csv.writer(self._handle)
        if new:
            self._csv.writerow(["key", "value", "step"])
        self._tb = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter  # needs the `tensorboard` package
            except ImportError as error:
                self._handle.close()
                raise ValueError("--tensorboard needs the tensorboard package (pip install tensorboard)") from error
            self._tb = SummaryWriter(str(self.run_dir / TENSORBOARD_DIR))

    def scalar(self, key: str, value: float, step: int) -> None:
        """Log one scalar."""
        value = float(value)
        self._csv.writerow([key, repr(value), int(step)])
        if self._tb is not None:
            self._tb.add_scalar(key, value, int(step))

    def hyperparameters(self, table: dict) -> None:
        """Write the hyper-parameter table once (Markdown file, and TensorBoard text when available)."""
        lines = ["| parameter | value |", "|---|---|"]
        lines += [f"|{key}|{json.dumps(value)}|" for key, value in table.items()]
        text = "\n".join(lines) + "\n"
        write_text_atomic(self.run_dir / HYPERPARAMETERS_FILE, text)
        if self._tb is not None:
            self._tb.add_text("hyperparameters", text)

    def flush(self) -> None:
        """Flush the CSV (and TensorBoard) to disk."""
        self._handle.flush()
        if self._tb is not None:
            self._tb.flush()

    def close(self) -> None:
        """Flush and close."""
        self.flush()
        self._handle.close()
        if self._tb is not None:
            self._tb.close()


def truncate_scalars(run_dir: str | Path, max_step: int) -> None:
    """Drop the rows logged after ``max_step`` (a killed run's tail past its last checkpoint), atomically."""
    path = Path(run_dir) / SCALARS_FILE
    if not path.exists():
        return
    with open(path, newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    kept = [rows[0]] + [row for row in rows[1:] if len(row) == 3 and int(row[2]) <= max_step]
    lines = [",".join(row) for row in kept]
    write_text_atomic(path, "\n".join(lines) + "\n")


def read_scalars(run_dir: str | Path, key: str) -> list[tuple[int, float]]:
    """``[(step, value), ...]`` of one key from ``scalars.csv``, in logging order."""
    path = Path(run_dir) / SCALARS_FILE
    out = []
    with open(path, newline="", encoding="utf-8") as handle:
        for row in csv.DictReader(handle):
            if row["key"] == key:
                out.append((int(row["step"]), float(row["value"])))
    return out


def plot_reward_curve(run_dir: str | Path, key: str = "charts/episodic_return", title: str | None = None) -> Path:
    """Save ``reward_curve.png`` (matplotlib, Agg back-end) of ``key`` against the step; return its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    points = [(s, v) for s, v in read_scalars(run_dir, key) if math.isfinite(v)]
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    if points:
        steps, values = zip(*points)
        ax.plot(steps, values, lw=1.2)
    ax.set_xlabel("decision steps (all environments of the batch together)")
    ax.set_ylabel("episodic return")
    ax.set_title(title or key)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = run_dir / REWARD_CURVE_FILE
    tmp = run_dir / f".{REWARD_CURVE_FILE}.tmp.png"
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)
    return path
