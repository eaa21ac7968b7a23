"""UncertaintyBounds: the one holder of the perception error bounds and the message age."""

from __future__ import annotations

import dataclasses
import math

import pytest

from cavshield.shield.uncertainty import UncertaintyBounds


def test_defaults_are_exact_information():
    """The default bounds are zero: exact, current information."""
    bounds = UncertaintyBounds()
    assert (bounds.position_error, bounds.speed_error, bounds.message_age) == (0.0, 0.0, 0.0)
    assert bounds.is_zero


@pytest.mark.parametrize("name", ["position_error", "speed_error", "message_age"])
def test_any_nonzero_field_is_not_zero(name):
    """One positive field is enough to make the bounds non-zero."""
    assert not UncertaintyBounds(**{name: 0.1}).is_zero


@pytest.mark.parametrize("name", ["position_error", "speed_error", "message_age"])
@pytest.mark.parametrize("value", [-0.1, math.nan, math.inf, True, "0.5", None])
def test_bad_value_names_the_field(name, value):
    """A negative, non-finite, boolean or non-numeric bound raises ValueError naming the field."""
    with pytest.raises(ValueError, match=rf"UncertaintyBounds\.{name}"):
        UncertaintyBounds(**{name: value})


def test_frozen_and_positional_order():
    """Positional order is (position_error [m], speed_error [m/s], message_age [s], own_speed_error [m/s],
    own_position_error [m]); the bounds are frozen."""
    bounds = UncertaintyBounds(0.5, 0.2, 0.1)
    assert dataclasses.astuple(bounds) == (0.5, 0.2, 0.1, 0.0, 0.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        bounds.position_error = 1.0  # type: ignore[misc]
