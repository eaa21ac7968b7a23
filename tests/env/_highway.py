"""Helpers that build real highway-env roads and vehicles for the cross-checks (not a test module)."""

from __future__ import annotations

import numpy as np


def highway_road(n_lanes: int = 3, length: float = 1e7):
    """A straight highway-env road with ``n_lanes`` 4 m lanes and no speed limit."""
    from highway_env.road.road import Road, RoadNetwork

    network = RoadNetwork.straight_road_network(lanes=n_lanes, length=length, speed_limit=None)
    return Road(network=network, np_random=np.random.RandomState(0), record_history=False)


def add_vehicle(road, x: float, lane: int, speed: float, target_speed: float, enable_lane_change=True):
    """Put an ``IDMVehicle`` at longitudinal position ``x`` [m] on the centre of ``lane``."""
    from highway_env.vehicle.behavior import IDMVehicle

    vehicle = IDMVehicle(
        road,
        np.array([float(x), 4.0 * lane]),
        heading=0.0,
        speed=float(speed),
        target_speed=float(target_speed),
        enable_lane_change=enable_lane_change,
    )
    road.vehicles.append(vehicle)
    return vehicle
