"""Optional numba path of Φ, loaded lazily: ``import cavshield.shield`` stays numpy-only.

:func:`phi_kernels` compiles :mod:`cavshield.shield.phi_kernel` with ``numba.njit(cache=True, nogil=True, error_model="numpy")``
(IEEE division: x / 0 gives ±inf or NaN as in numpy, never an exception) the
first time a compiled decision is asked for (the object code is cached in ``__pycache__``, so later
processes load it in well under a second). The numpy functions of :mod:`cavshield.shield.mapping` stay the
reference; the kernels agree with them bit for bit (tested). ``CAVSHIELD_NO_NUMBA=1`` in the environment,
or a missing numba, selects the numpy reference everywhere (the same variable as ``cavshield.env.compiled``).
"""

from __future__ import annotations

import functools
import importlib.util
import os
import threading
from types import ModuleType
from typing import Any

#: Environment variable that disables every compiled kernel (shared with ``cavshield.env.compiled``).
DISABLE_VARIABLE = "CAVSHIELD_NO_NUMBA"

_LOCK = threading.Lock()
_COMPILED: ModuleType | None = None


def numba_enabled() -> bool:
    """Whether the compiled path is available: numba is installed and ``CAVSHIELD_NO_NUMBA`` is not set.

    Looks numba up without importing it.
    """
    if os.environ.get(DISABLE_VARIABLE):
        return False
    return importlib.util.find_spec("numba") is not None


def default_backend() -> str:
    """``"numba"`` when :func:`numba_enabled`, else ``"numpy"``."""
    return "numba" if numba_enabled() else "numpy"


def resolve_backend(caller: str, backend: str | None) -> str:
    """The backend ``caller`` runs on: ``backend``, or :func:`default_backend` when it is None.

    Raises ``ValueError`` naming ``caller`` for anything but ``"numba"`` / ``"numpy"``, and for ``"numba"``
    when numba is missing or disabled.
    """
    if backend is None:
        return default_backend()
    if backend not in ("numba", "numpy"):
        raise ValueError(f"{caller}: backend must be 'numba' or 'numpy', got {backend!r}")
    if backend == "numba" and not numba_enabled():
        raise ValueError(f"{caller}: backend 'numba' requested but numba is not installed or {DISABLE_VARIABLE} is set")
    return backend


def phi_kernels() -> ModuleType:
    """:mod:`cavshield.shield.phi_kernel` with its helpers and kernels replaced by numba dispatchers.

    Compiles once per process (thread-safe); raises ``ValueError`` when numba is missing or disabled.
    """
    global _COMPILED
    if _COMPILED is not None:
        return _COMPILED
    with _LOCK:
        if _COMPILED is None:
            resolve_backend("phi_kernels", "numba")
            import numba

            from cavshield.shield import phi_kernel

            jit = numba.njit(cache=True, nogil=True, error_model="numpy")
            inline = numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
            for name in phi_kernel.HELPERS:
                setattr(phi_kernel, name + "_nb", inline(getattr(phi_kernel, name)))
            for name in phi_kernel.KERNELS:
                setattr(phi_kernel, name, jit(getattr(phi_kernel, name)))
            _COMPILED = phi_kernel
    return _COMPILED


@functools.lru_cache(maxsize=64)
def _param_vector(params: Any) -> Any:
    """:func:`cavshield.shield.phi_kernel.param_vector`, once per (frozen, hashable) parameter set; read-only."""
    from cavshield.shield.phi_kernel import param_vector

    vector = param_vector(params)
    vector.flags.writeable = False
    return vector


def map_actions_compiled(inputs: Any, params: Any, lane_change_verifier: Any = None) -> Any:
    """Φ through the compiled kernel: :func:`cavshield.shield.mapping.map_actions` without validation
    (``check=False`` semantics; the caller validates first if it wants the checked API).

    With a rule-4 ``lane_change_verifier`` the kernel runs twice: once for the reasons and the selection,
    then (after :func:`cavshield.shield.mapping.verify_lane_changes` has asked the verifier in Python) from the
    edited reasons on.
    """
    import types

    import numpy as np

    from cavshield.shield.mapping import NUM_ROLES, ShieldDecision, verify_lane_changes
    from cavshield.shield.phi_kernel import MODE_FROM_REASONS, MODE_FULL, MODE_REASONS

    kernel = phi_kernels().phi_rows
    shape = np.shape(inputs.speed)
    n = int(np.prod(shape, dtype=np.int64))

    def flat(x: Any, dtype: Any, trailing: tuple[int, ...] = ()) -> Any:
        want = shape + trailing
        if not (isinstance(x, np.ndarray) and x.dtype == dtype and x.shape == want and x.flags.c_contiguous):
            x = np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=dtype), want))
        return x.reshape((n,) + trailing)

    f8, i8, roles = np.float64, np.int64, (NUM_ROLES,)
    args = [
        flat(inputs.speed, f8),
        flat(inputs.desired_accel, f8),
        flat(inputs.lane, i8),
        flat(inputs.n_lanes, i8),
        flat(inputs.proposed, i8),
        flat(inputs.running, i8),
        flat(inputs.gap.lo, f8, roles),
        flat(inputs.gap.hi, f8, roles),
        flat(inputs.neighbour_speed.lo, f8, roles),
        flat(inputs.neighbour_speed.hi, f8, roles),
        inputs.brake_leader is not None,
        np.zeros((1, NUM_ROLES)) if inputs.brake_leader is None else flat(inputs.brake_leader, f8, roles),
        inputs.visible_distance is not None,
        np.zeros((1, 3)) if inputs.visible_distance is None else flat(inputs.visible_distance, f8, (3,)),
        inputs.follower_shielded is not None,
        np.zeros((1, NUM_ROLES), dtype=bool)
        if inputs.follower_shielded is None
        else flat(inputs.follower_shielded, np.bool_, roles),
        _param_vector(params),
    ]
    out = dict(
        behaviour=np.empty(n, dtype=np.int64),
        accel=np.empty(n),
        emergency=np.empty(n, dtype=bool),
        changed=np.empty(n, dtype=bool),
        accel_lower=np.empty(n),
        accel_upper=np.empty(n),
        envelope_nonempty=np.empty(n, dtype=bool),
        safe=np.empty((n, 3), dtype=bool),
        reason=np.empty((n, 3), dtype=np.int64),
    )
    if lane_change_verifier is None:
        kernel(*args, MODE_FULL, *out.values())
    else:
        kernel(*args, MODE_REASONS, *out.values())
        behaviour = out["behaviour"].reshape(shape)
        rows: Any = types.SimpleNamespace(running=args[5].reshape(shape), proposed=args[4].reshape(shape))
        _, reason = verify_lane_changes(
            behaviour, out["reason"].reshape(shape + (3,)), rows, inputs, lane_change_verifier
        )
        out["reason"] = np.ascontiguousarray(reason).reshape(n, 3)
        kernel(*args, MODE_FROM_REASONS, *out.values())
    return ShieldDecision(**{k: v.reshape(shape + v.shape[1:]) for k, v in out.items()})
