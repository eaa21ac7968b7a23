"""Behaviour actions shared by the shield, the simulator and the planner.

``A = {KL, CL, CR}`` are the actions a policy may propose; ``ES`` (emergency stop) is not in A: only the
shield applies it. Lane 0 is the leftmost lane, so CL goes to lane - 1 and CR to lane + 1
(highway-env's convention).
"""

from __future__ import annotations

import enum

import numpy as np


class Behaviour(enum.IntEnum):
    """Integer codes of the behaviour actions (stored in int arrays)."""

    KL = 0
    """Keep lane."""
    CL = 1
    """Change left: to lane - 1."""
    CR = 2
    """Change right: to lane + 1."""
    ES = 3
    """Emergency stop: applied by the shield only, never proposed."""


#: Number of actions a policy can propose (|A| = 3).
NUM_PROPOSABLE = 3

#: Lane offset of each action code (KL 0, CL -1, CR +1, ES 0).
LANE_OFFSET = np.array([0, -1, 1, 0], dtype=np.int64)
