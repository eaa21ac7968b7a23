"""Hypothesis stress mode for hunting rare counterexamples before a CI run finds them by chance.

``CAVSHIELD_HYPOTHESIS_STRESS=20 python -m pytest tests/shield`` multiplies every property test's
``max_examples`` by 20 and lifts deadlines. Without the variable (CI, the README's command) each test
runs with its own settings.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

from tests._wheel import build_wheel, unpack

_STRESS = int(os.environ.get("CAVSHIELD_HYPOTHESIS_STRESS", "0") or 0)


def pytest_collection_modifyitems(config, items):
    """In stress mode, scale the settings hypothesis attached to each property test."""
    if _STRESS <= 1:
        return
    for item in items:
        test = getattr(item, "obj", None)
        own = getattr(test, "_hypothesis_internal_use_settings", None)
        if own is not None:
            test._hypothesis_internal_use_settings = settings(
                own, max_examples=own.max_examples * _STRESS, deadline=None
            )


@pytest.fixture(scope="session")
def unpacked_wheel(tmp_path_factory) -> Path:
    """The project's wheel, built once per test session and unpacked (``tests/_wheel.py``): the folder
    that holds ``cavshield/`` and ``cavshield-<version>.dist-info/``."""
    work = tmp_path_factory.mktemp("wheel")
    return unpack(build_wheel(work), work / "unpacked")
