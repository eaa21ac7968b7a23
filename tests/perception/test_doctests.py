"""Run the doctests of the perception modules (pytest's --doctest-modules does not cover perception/)."""
import doctest
import importlib

import pytest

MODULES = ["perception.scene", "perception.sensors", "perception.boxes", "perception.metrics",
           "perception.prune", "perception.voxel", "perception.fusion"]


@pytest.mark.parametrize("name", MODULES)
def test_module_doctests(name):
    """Every doctest example in the module holds."""
    result = doctest.testmod(importlib.import_module(name))
    assert result.failed == 0
