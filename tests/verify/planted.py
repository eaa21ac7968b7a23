"""The planted-bug configurations every verification part must catch (``allow_unsound`` shields)."""

from __future__ import annotations

import pytest

from cavshield.shield.params import ShieldParams

PLANTED = {
    # The ε term removed: the formula's hold time is 0 while the simulation period stays ε = 0.1 s.
    "no_epsilon": ShieldParams(response_time=0.0, allow_unsound=True),
    # b_ego above b_other: the gap is no longer unimodal, the invariant not inductive.
    "brake_ego_above_brake_other": ShieldParams(brake_ego=8.0, allow_unsound=True),
}

#: ``@planted_bugs`` parametrises a test's ``params`` argument over :data:`PLANTED` (ids: its keys).
planted_bugs = pytest.mark.parametrize("params", list(PLANTED.values()), ids=list(PLANTED))
