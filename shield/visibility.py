"""Unknown road is not free road: the phantom stationary obstacle at the visibility limit (``docs/design.md``).

Beyond the distance ``F`` [m] (ahead of the ego's front bumper, per lane) that the ego knows to be free of
stationary obstacles — its own line of sight, extended by fresh shared free-space reports — a stationary
obstacle may stand. Φ treats that possibility as a *phantom leader*: speed 0, zero length, rear bumper at
gap ``F``, in each lane the ego occupies or enters (the leader roles ``LEADER_SOURCE``, ``LEADER_LEFT``,
``LEADER_RIGHT`` of :mod:`cavshield.shield.mapping`), taken only where it is closer than the real leader::

    ego --->   real leader? ...   | phantom (v = 0) at gap F      (F < real gap: the phantom is the leader)

A real leader at or before ``F`` is seen, and it hides what is behind it; the shield's worst case for it
(braking at b_other, speed >= 0) already bounds where it can stop. With the phantom as leader, the
invariant ``invariant_holds(F, v_e, 0)`` says the ego can stop D_s before the end of the known-free road
(stopping sight distance); Lemma L13 (``proofs/README.md``) proves that Φ keeps it when ``F`` never
shrinks faster than the ego travels (the road once known free stays free).
"""

from __future__ import annotations

from typing import Any

from cavshield.shield.ops import NUMPY, Ops


def phantom_leader(gap: Any, speed: Any, visible_distance: Any, ops: Ops = NUMPY) -> tuple[Any, Any]:
    """``(gap', speed')`` of a leader role with the phantom at ``visible_distance`` F [m] (module docstring).

    ``gap' = F, speed' = 0`` where ``F < gap`` [m] (also where the role has no leader, ``gap = +inf``), else
    the real ``(gap, speed)`` [m, m/s]. ``F = +inf`` leaves the leader unchanged (nothing is hidden).

    >>> [float(x) for x in phantom_leader(80.0, 25.0, 60.0)]  # hidden beyond 60 m: the phantom leads
    [60.0, 0.0]
    >>> [float(x) for x in phantom_leader(40.0, 25.0, 60.0)]  # the real leader is closer
    [40.0, 25.0]
    """
    closer = visible_distance < gap
    return ops.where(closer, visible_distance, gap), ops.where(closer, 0 * speed, speed)
