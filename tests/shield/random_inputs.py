"""Seeded random neighbour values for :func:`cavshield.shield.phi_types.make_input` batches (shared by the Φ tests)."""

from __future__ import annotations

import numpy as np

#: The neighbour roles of ``make_input``'s keyword arguments, in the order of :class:`cavshield.shield.phi_types.Role`.
ROLES = ("leader", "left_leader", "right_leader", "left_follower", "right_follower")


def random_neighbours(
    rng: np.random.Generator,
    shape: int | tuple[int, ...],
    gap: tuple[float, float],
    speed: tuple[float, float],
    roles: tuple[str, ...] = ROLES,
) -> dict[str, np.ndarray]:
    """``make_input`` keyword arguments ``<role>_gap`` ~ U(gap) [m] and ``<role>_speed`` ~ U(speed) [m/s] for
    each of ``roles``, drawn role by role (gap, then speed) so that a seed gives the same batch every run."""
    kwargs = {}
    for role in roles:
        kwargs[f"{role}_gap"] = rng.uniform(*gap, shape)
        kwargs[f"{role}_speed"] = rng.uniform(*speed, shape)
    return kwargs
