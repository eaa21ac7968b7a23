"""Default training recipes (data-set sizes, seeds, epochs) shared by the CLI and the benchmark.

Seeds: training sets use ``TRAIN_SEED_*``; every evaluation uses the disjoint ``HELDOUT_SEED`` (frame
``i`` of seed ``s`` is drawn from ``default_rng([s, i])``, so the sets share no scene). Sizes are
chosen so that each model trains from scratch in well under 30 minutes on two CPU cores (one
training thread) — measured timings are in ``perception/README.md``.
"""

from __future__ import annotations

import dataclasses

from cavshield.perception.detector import DetectorConfig
from cavshield.perception.lane_prune import LanePruneConfig
from cavshield.perception.lanes import LaneConfig
from cavshield.perception.prune import PruneConfig
from cavshield.perception.train import TrainConfig

TRAIN_SEED_LANES = 11
TRAIN_SEED_DETECTOR = 1
HELDOUT_SEED = 1000


@dataclasses.dataclass(frozen=True)
class Recipe:
    """Frames and optimiser settings of one model."""

    frames: int
    """Training frames generated."""
    train: TrainConfig
    """Optimiser settings."""
    seed: int
    """Data-set seed."""


LANE_RECIPE = Recipe(frames=1500, train=TrainConfig(epochs=8, batch_size=16, lr=2e-3), seed=TRAIN_SEED_LANES)
DETECTOR_RECIPE = Recipe(frames=800, train=TrainConfig(epochs=8, batch_size=4, lr=2e-3), seed=TRAIN_SEED_DETECTOR)
PRUNE_CONFIG = PruneConfig(admm_epochs=2, finetune_epochs=4)
LANE_PRUNE_CONFIG = LanePruneConfig(conv_keep_ratio=0.5, hidden_keep_ratio=0.25, admm_epochs=2, finetune_epochs=3)
LANE_CONFIG = LaneConfig()
DETECTOR_CONFIG = DetectorConfig()
