"""Run the doctests of the perception modules (pytest's --doctest-modules does not cover perception/)."""

import doctest
import importlib

import pytest

MODULES = [
    "cavshield.perception.scene",
    "cavshield.perception.sensors",
    "cavshield.perception.boxes",
    "cavshield.perception.metrics",
    "cavshield.perception.prune",
    "cavshield.perception.voxel",
    "cavshield.perception.fusion",
]


@pytest.mark.parametrize("name", MODULES)
def test_module_doctests(name):
    """Every doctest example in the module holds."""
    result = doctest.testmod(importlib.import_module(name))
    assert result.failed == 0
