"""Optional numba compilation of the simulator's hot loops.

Each compiled kernel has a pure-numpy twin that is the reference (tests check they agree); numba only
makes the per-step loops over (batch, vehicle) cheap. ``CAVSHIELD_NO_NUMBA=1`` in the environment, or a
missing numba, selects the numpy path everywhere.
"""

from __future__ import annotations

import os
from collections.abc import Callable

#: Environment variable that disables every compiled kernel.
DISABLE_VARIABLE = "CAVSHIELD_NO_NUMBA"


def compile_kernel(function: Callable, *, nogil: bool = True) -> Callable | None:
    """``numba.njit(cache=True)`` of a module-level ``function``, or None when numba is unavailable or disabled."""
    if os.environ.get(DISABLE_VARIABLE):
        return None
    try:
        import numba
    except ImportError:  # pragma: no cover - depends on the installation
        return None
    return numba.njit(cache=True, nogil=nogil)(function)


def backend_of(kernel: Callable | None) -> str:
    """``"numba"`` if the kernel compiled, else ``"numpy"`` (the default backend of its module)."""
    return "numba" if kernel is not None else "numpy"
