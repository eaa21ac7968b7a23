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


def resolve_backend(caller: str, backend: str | None, kernel: Callable | None) -> str:
    """The backend ``caller`` runs on: ``backend``, or :func:`backend_of` ``(kernel)`` when it is None.

    Raises ``ValueError`` naming ``caller`` for anything but ``"numba"`` / ``"numpy"``, and for ``"numba"``
    when the kernel did not compile (numba missing or disabled).
    """
    backend = backend_of(kernel) if backend is None else backend
    if backend not in ("numba", "numpy"):
        raise ValueError(f"{caller}: backend must be 'numba' or 'numpy', got {backend!r}")
    if backend == "numba" and kernel is None:
        raise ValueError(f"{caller}: backend 'numba' requested but numba is not installed")
    return backend
