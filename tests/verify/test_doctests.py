"""The doctests of verify (pytest's --doctest-modules only covers tests/, shield/, proofs/)."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = [
    "cavshield.verify.kinematics",
    "cavshield.verify.lane_grid",
    "cavshield.verify.config",
    "cavshield.verify.report",
]


@pytest.mark.parametrize("name", MODULES)
def test_module_doctests(name):
    """Every example in the module's docstrings evaluates to what it shows."""
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.failed == 0
