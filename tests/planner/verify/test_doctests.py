"""The doctests of planner/verify (pytest's --doctest-modules only covers tests/, shield/, proofs/)."""
from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = ["planner.verify.kinematics", "planner.verify.lane_grid", "planner.verify.config",
           "planner.verify.report"]


@pytest.mark.parametrize("name", MODULES)
def test_module_doctests(name):
    """Every example in the module's docstrings evaluates to what it shows."""
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.failed == 0
