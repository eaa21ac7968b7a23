"""The fault counts of one control step of a campaign (the cut-in, sensitivity and combined campaigns).

From the ground-truth audit (:func:`cavshield.env.safety.audit.audit_executed_actions`, with the RSS
responsibility state) and the simulator's step info, over the CAV slots ``0 .. C-1``:

* ``unsafe_actions``: executed actions the exact predicate rejects;
* ``outside_invariant``: CAV-steps outside the invariant, split into ``outside_invariant_hdv_cut_in`` (an HDV
  cut in and holds the responsibility), ``outside_invariant_start_state`` (inherited from the initial state),
  ``outside_invariant_revealed`` (a vehicle between left the lane) and ``cav_attributable_outside_invariant``
  (none of these: the CAV's own);
* ``emergency_steps``: CAV-steps in ES;
* ``collisions`` (onsets: a pair newly in contact counts once), ``cav_responsible_collisions`` and
  ``hdv_responsible_collisions`` (the simulator's fault rule at the onset).
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: The keys :func:`add_step_counts` adds to.
STEP_COUNTS = (
    "unsafe_actions",
    "outside_invariant",
    "outside_invariant_hdv_cut_in",
    "outside_invariant_start_state",
    "outside_invariant_revealed",
    "cav_attributable_outside_invariant",
    "emergency_steps",
    "collisions",
    "cav_responsible_collisions",
    "hdv_responsible_collisions",
)
#: The step counts that must be 0 where the CAVs and their shield are sound (a campaign's pass condition).
CAV_FAULT_COUNTS = ("unsafe_actions", "cav_responsible_collisions", "cav_attributable_outside_invariant")
#: The other step counts, in the order the campaigns report them (not faults of the CAVs).
OBSERVED_STEP_COUNTS = (
    "collisions",
    "hdv_responsible_collisions",
    "outside_invariant",
    "outside_invariant_hdv_cut_in",
    "outside_invariant_start_state",
    "outside_invariant_revealed",
    "emergency_steps",
)


def add_step_counts(
    counts: dict[str, int], audit: Any, info: Any, new_state: Any, in_contact: np.ndarray, n_cav: int
) -> np.ndarray:
    """Add one step's counts (module docstring) to ``counts``; returns the new ``in_contact`` (bool ``(B, N)``,
    the vehicles in contact after the step, for the next step's collision onsets)."""
    cav = slice(0, n_cav)
    outside = audit.outside_invariant[:, cav]
    attributable = audit.cav_attributable[:, cav]
    cut_in, start = audit.cut_in[:, cav], audit.start_state[:, cav]
    counts["unsafe_actions"] += int(np.count_nonzero(audit.unsafe[:, cav]))
    counts["outside_invariant"] += int(np.count_nonzero(outside))
    counts["outside_invariant_hdv_cut_in"] += int(np.count_nonzero(cut_in & ~attributable))
    counts["outside_invariant_start_state"] += int(np.count_nonzero(start))
    counts["outside_invariant_revealed"] += int(np.count_nonzero(outside & ~cut_in & ~start & ~attributable))
    counts["cav_attributable_outside_invariant"] += int(np.count_nonzero(attributable))
    counts["emergency_steps"] += int(np.count_nonzero(info.emergency[:, cav]))
    onset = info.collision & ~in_contact  # a vehicle newly in contact
    counts["collisions"] += int((np.count_nonzero(onset) + 1) // 2)
    counts["cav_responsible_collisions"] += int(np.count_nonzero(onset & info.cav_at_fault))
    counts["hdv_responsible_collisions"] += int(np.count_nonzero(onset & info.at_fault & ~new_state.is_cav))
    return info.collision
