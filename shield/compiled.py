"""Optional numba path of Φ, loaded lazily: ``import cavshield.shield`` stays numpy-only.

:func:`phi_kernels` compiles :mod:`cavshield.shield.phi_kernel` with ``numba.njit(cache=True, nogil=True, error_model="numpy")``
(IEEE division: x / 0 gives ±inf or NaN as in numpy, never an exception) the
first time a compiled decision is asked for (the object code is cached in ``__pycache__``, so later
processes load it in well under a second). The numpy functions of :mod:`cavshield.shield.phi_rules` and
:mod:`cavshield.shield.mapping` stay the reference; the kernels agree with them bit for bit (tested). ``CAVSHIELD_NO_NUMBA=1`` in the environment,
or a missing numba, selects the numpy reference everywhere (the same variable as ``cavshield.env.compiled``).
"""

from __future__ import annotations

import functools
import importlib.util
import math
import os
import threading
import types
from types import ModuleType
from typing import Any

import numpy as np

from cavshield.shield.phi_kernel import MODE_FROM_REASONS, MODE_FULL, MODE_REASONS

#: Environment variable that disables every compiled kernel (shared with ``cavshield.env.compiled``).
DISABLE_VARIABLE = "CAVSHIELD_NO_NUMBA"

_LOCK = threading.Lock()
_COMPILED: ModuleType | None = None


@functools.cache
def _numba_installed() -> bool:
    """Whether numba can be imported (looked up once per process, without importing it)."""
    return importlib.util.find_spec("numba") is not None


def numba_enabled() -> bool:
    """Whether the compiled path is available: numba is installed and ``CAVSHIELD_NO_NUMBA`` is not set.

    Looks numba up without importing it (once per process); reads the environment variable at every call.
    """
    if os.environ.get(DISABLE_VARIABLE):
        return False
    return _numba_installed()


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


#: ``[params, vector]`` of the latest call (an identity check is cheaper than hashing the dataclass).
_LAST_PARAMS: list[Any] = [None, None]


def _remember_params(params: Any) -> np.ndarray:
    """:func:`_param_vector` of ``params``, remembered as the latest call's."""
    vector = _param_vector(params)
    _LAST_PARAMS[:] = [params, vector]
    return vector


#: The absent optional inputs of :func:`cavshield.shield.phi_kernel.phi_rows`: zero rows (read-only).
_NO_ROLES = np.zeros((0, 5))
_NO_VISIBLE = np.zeros((0, 3))
_NO_SHIELDED = np.zeros((0, 5), dtype=np.bool_)
for _absent in (_NO_ROLES, _NO_VISIBLE, _NO_SHIELDED):
    _absent.flags.writeable = False


@functools.lru_cache(maxsize=16)
def _one_value(n_lanes: int) -> np.ndarray:
    """A read-only int64 ``(1,)`` array holding ``n_lanes``: the kernel's form of one lane count for all egos."""
    out = np.full(1, n_lanes, dtype=np.int64)
    out.flags.writeable = False
    return out


def _flat(x: Any, dtype: Any, shape: tuple[int, ...], n: int, trailing: tuple[int, ...] = ()) -> np.ndarray:
    """``x`` as a C-contiguous ``(n,) + trailing`` array of ``dtype``: a view (no copy) when ``x`` already is a
    C-contiguous array of that dtype and of shape ``shape + trailing``, else a broadcast copy."""
    if type(x) is np.ndarray and x.dtype == dtype and x.flags.c_contiguous:
        if x.ndim == 1 + len(trailing) and x.shape[0] == n and x.shape[1:] == trailing:
            return x
        if x.shape == shape + trailing:
            return x.reshape((n,) + trailing)
    return np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=dtype), shape + trailing)).reshape((n,) + trailing)


def map_actions_compiled(inputs: Any, params: Any, lane_change_verifier: Any = None) -> Any:
    """Φ through the compiled kernel: :func:`cavshield.shield.mapping.map_actions` without validation
    (``check=False`` semantics; the caller validates first if it wants the checked API).

    Inputs that already are C-contiguous arrays of the kernel's dtype and the batch's shape go to the kernel as
    views (no copy); a scalar ``n_lanes`` goes as one value. The outputs are written into three flat buffers
    (int64, float64, bool) whose views are the fields of the returned
    :class:`cavshield.shield.phi_types.ShieldDecision` (layout: :func:`cavshield.shield.phi_kernel.phi_rows`).

    With a rule-4 ``lane_change_verifier`` and at least one new lane change selected by the first (full) pass,
    the kernel runs twice more: once for the reasons and the selection, then (after
    :func:`cavshield.shield.mapping.verify_lane_changes` has asked the verifier in Python) from the edited
    reasons on. Without such a change the verifier would be asked nothing, and the first pass is the answer.
    """
    from cavshield.shield.mapping import verify_lane_changes
    from cavshield.shield.phi_types import ShieldDecision

    kernel = (_COMPILED or phi_kernels()).phi_rows
    speed = inputs.speed
    shape = speed.shape if type(speed) is np.ndarray else np.shape(speed)
    n = math.prod(shape)
    f8, i8, roles = np.float64, np.int64, (5,)
    n_lanes = inputs.n_lanes
    if isinstance(n_lanes, (int, np.integer)):
        n_lanes = _one_value(int(n_lanes))
    elif np.ndim(n_lanes) == 0:
        n_lanes = np.asarray(n_lanes, dtype=i8).reshape(1)
    else:
        n_lanes = _flat(n_lanes, i8, shape, n)
    brake, visible, shielded = inputs.brake_leader, inputs.visible_distance, inputs.follower_shielded
    gap, neighbour_speed = inputs.gap, inputs.neighbour_speed
    running, proposed = _flat(inputs.running, i8, shape, n), _flat(inputs.proposed, i8, shape, n)
    args = (
        _flat(speed, f8, shape, n),
        _flat(inputs.desired_accel, f8, shape, n),
        _flat(inputs.lane, i8, shape, n),
        n_lanes,
        proposed,
        running,
        _flat(gap.lo, f8, shape, n, roles),
        _flat(gap.hi, f8, shape, n, roles),
        _flat(neighbour_speed.lo, f8, shape, n, roles),
        _flat(neighbour_speed.hi, f8, shape, n, roles),
        _NO_ROLES if brake is None else _flat(brake, f8, shape, n, roles),
        _NO_VISIBLE if visible is None else _flat(visible, f8, shape, n, (3,)),
        _NO_SHIELDED if shielded is None else _flat(shielded, np.bool_, shape, n, roles),
        _LAST_PARAMS[1] if params is _LAST_PARAMS[0] else _remember_params(params),
    )
    ints, floats, flags = np.empty(4 * n, dtype=i8), np.empty(3 * n), np.empty(6 * n, dtype=np.bool_)
    reason = ints[n:].reshape(shape + (3,))
    pending = kernel(*args, MODE_FULL, ints, floats, flags)
    if lane_change_verifier is not None and pending > 0:  # with no new lane change selected, rule 4 asks nothing
        kernel(*args, MODE_REASONS, ints, floats, flags)
        behaviour = ints[:n].reshape(shape)
        rows: Any = types.SimpleNamespace(running=running.reshape(shape), proposed=proposed.reshape(shape))
        _, edited = verify_lane_changes(behaviour, reason, rows, inputs, lane_change_verifier)
        reason[...] = edited
        kernel(*args, MODE_FROM_REASONS, ints, floats, flags)
    return ShieldDecision(
        behaviour=ints[:n].reshape(shape),
        accel=floats[:n].reshape(shape),
        emergency=flags[:n].reshape(shape),
        changed=flags[n : 2 * n].reshape(shape),
        accel_lower=floats[n : 2 * n].reshape(shape),
        accel_upper=floats[2 * n :].reshape(shape),
        envelope_nonempty=flags[2 * n : 3 * n].reshape(shape),
        safe=flags[3 * n :].reshape(shape + (3,)),
        reason=reason,
    )
