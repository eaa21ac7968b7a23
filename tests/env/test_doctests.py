"""The doctests of the env-core modules pass (pytest's --doctest-modules does not collect env/)."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = [
    "cavshield.env.vehicles.idm",
    "cavshield.env.vehicles.dynamics",
    "cavshield.env.vehicles.lane_change",
    "cavshield.env.road",
    "cavshield.env.metrics",
    "cavshield.env.neighbours",
    "cavshield.env.vehicles.mobil",
    "cavshield.env.safety.collision",
    "cavshield.env.simulator",
    "cavshield.env.scenarios.freeway",
    "cavshield.env.highway_env_adapter",
]


@pytest.mark.parametrize("name", MODULES)
def test_module_doctests(name):
    """Every example in the module's docstrings reproduces its printed result."""
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0
