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

import numpy as np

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


#: A run's per-episode training log (columns :data:`EPISODE_COLUMNS`).
EPISODES_FILE = "episodes.csv"
#: Columns of ``episodes.csv`` (one row per training episode).
EPISODE_COLUMNS = (
    "episode",
    "global_step",
    "episodic_return",
    "mean_speed",
    "comfort",
    "unsafe",
    "intervention_rate",
    "collisions",
    "emergency",
    "min_headway",
    "epsilon",
)


def truncate_episodes_csv(path: Path, episodes: int) -> None:
    """Keep the header and the first ``episodes`` rows (drop a killed run's tail past its checkpoint)."""
    if not path.exists():
        return
    lines = path.read_text(encoding="utf-8").splitlines()
    write_text_atomic(path, "\n".join(lines[: 1 + episodes]) + "\n")


#: Scalar key (``planner/LOGGING.md``) → column of the episode row it logs, in logging order.
EPISODE_SCALARS = {
    "charts/episodic_return": "episodic_return",
    "charts/mean_speed": "mean_speed",
    "charts/comfort": "comfort",
    "charts/epsilon": "epsilon",
    "shield/intervention_rate": "intervention_rate",
    "shield/unsafe_actions": "unsafe",
    "shield/emergency_stops": "emergency",
    "safety/collisions": "collisions",
    "safety/min_headway": "min_headway",
}


def log_episode(logger: ScalarLogger, episodes_csv, row: dict) -> None:
    """Log one training episode's ``row`` (the columns :data:`EPISODE_COLUMNS`): its scalars
    (:data:`EPISODE_SCALARS`) at step ``row['global_step']``, and a line of ``episodes.csv`` (floats as
    ``repr``, so that a resumed run writes the same bytes)."""
    for key, column in EPISODE_SCALARS.items():
        logger.scalar(key, row[column], row["global_step"])
    episodes_csv.write(
        ",".join(repr(row[c]) if isinstance(row[c], float) else str(row[c]) for c in EPISODE_COLUMNS) + "\n"
    )
    episodes_csv.flush()


class EpisodeStatistics:
    """Sums over one training episode of ``num_envs`` environments, and the episode's row of ``episodes.csv``."""

    def __init__(self, num_envs: int) -> None:
        self.running_return = np.zeros(num_envs)
        self.finished_returns: list[float] = []
        self.sums = dict(speed=0.0, comfort=0.0, unsafe=0, changed=0, proposals=0, collisions=0, emergency=0)
        self.min_headway = math.inf

    def add(self, mask, reward, done, info: dict, unsafe, changed, collision) -> None:
        """One decision step: ``mask`` ``(E, C)`` valid CAV slots, ``reward`` ``(E,)``, ``done`` ``(E,)`` (the
        episode of that environment ended), ``info`` the environment's step info, ``unsafe`` ``(E, C)`` unsafe
        actions executed, ``changed`` ``(E, C)`` proposals Φ changed, ``collision`` ``(E,)``."""
        valid = np.asarray(mask, dtype=bool)
        self.running_return += reward
        self.finished_returns += self.running_return[done].tolist()
        self.running_return[done] = 0.0
        self.sums["speed"] += float(np.mean(info["mean_speed"]))
        self.sums["comfort"] += float(np.mean(info["comfort"]))
        self.sums["unsafe"] += int(unsafe[valid].sum())
        self.sums["changed"] += int(changed[valid].sum())
        self.sums["proposals"] += int(valid.sum())
        self.sums["collisions"] += int(collision.sum())
        self.sums["emergency"] += int(np.asarray(info["emergency"], dtype=bool)[valid].sum())
        self.min_headway = min(self.min_headway, float(np.min(info["min_headway"])))

    def row(self, episode: int, global_step: int, steps: int, epsilon: float) -> dict:
        """The columns :data:`EPISODE_COLUMNS` of an episode of ``steps`` decisions: mean return of the
        episodes that ended, per-step means of speed [m/s] and comfort, counts, the minimum headway [m]."""
        sums, returns = self.sums, self.finished_returns
        return {
            "episode": episode,
            "global_step": global_step,
            "episodic_return": float(np.mean(returns)) if returns else float("nan"),
            "mean_speed": sums["speed"] / steps,
            "comfort": sums["comfort"] / steps,
            "unsafe": sums["unsafe"],
            "intervention_rate": sums["changed"] / max(1, sums["proposals"]),
            "collisions": sums["collisions"],
            "emergency": sums["emergency"],
            "min_headway": self.min_headway,
            "epsilon": epsilon,
        }
