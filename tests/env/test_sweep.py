"""The sweep's bookkeeping: flow ceiling, standard errors, acceptance evaluation, config validation."""

from __future__ import annotations

import numpy as np
import pytest

from cavshield.env.sweep import CellResult, SweepConfig, SweepResult, acceptance, flow_ceiling, to_csv, to_json
from tests.env._states import make_state


def test_flow_ceiling_is_density_times_the_lanes_slowest_desired_speed():
    """Lane 0 holds v0 = 20, 30 and lane 1 holds 25, 22: v̄ bound = (20 + 20 + 22 + 22) / 4 = 21 m/s; ρ = 0.4."""
    state = make_state([[0.0, 50.0, 10.0, 60.0]], [[0, 0, 1, 1]], road_length=100.0, desired_speed=[[20, 30, 25, 22]])
    # ρ = 10 * 4 / 100 = 0.4 veh / 10 m
    assert flow_ceiling(state, 40.0)[0] == pytest.approx(0.4 * 21.0)


def _result(speeds_by_ratio, comfort_coop=3.0, comfort_idm=3.0, unsafe=0, headway=20.0):
    config = SweepConfig(cav_ratios=tuple(speeds_by_ratio), densities=(0.9,), episodes=2, steps=1)
    cells = []
    for controller in ("cooperative", "idm"):
        for ratio, speeds in speeds_by_ratio.items():
            v = np.asarray(speeds, dtype=float)
            comfort = comfort_coop if controller == "cooperative" else comfort_idm
            per = {
                "mean_speed": v,
                "mean_speed_mph": v / 0.44704,
                "flow": 0.9 * v,
                "comfort": np.full(2, comfort),
                "lane_changes": np.zeros(2),
                "es_count": np.zeros(2),
                "unsafe": np.array([unsafe, 0.0]),
                "cav_at_fault_collision": np.zeros(2),
                "collision": np.zeros(2),
                "min_headway": np.full(2, headway),
            }
            cells.append(CellResult(controller, float(ratio), 0.9, per))
    return SweepResult(config, cells, {0.9: np.full(2, 0.9 * 21.0)})


def test_acceptance_met_and_not_met():
    """Monotone speeds with 1.5x flow pass; a drop beyond one SE, a low flow ratio or one unsafe action fail."""
    good = {c.name: c.met for c in acceptance(_result({0.0: [14, 14.2], 0.5: [16, 16.2], 1.0: [21, 21.2]}))}
    assert all(good.values()), good
    drop = acceptance(_result({0.0: [14, 14.2], 0.5: [13, 13.2], 1.0: [21, 21.2]}))
    assert not drop[0].met and "0->0.5" in drop[0].detail
    slow = acceptance(_result({0.0: [14, 14.2], 1.0: [15, 15.2]}))
    assert not [c for c in slow if "flow" in c.name][0].met
    unsafe = acceptance(_result({0.0: [14, 14.2], 1.0: [21, 21.2]}, unsafe=1))
    assert not unsafe[-1].met
    close = acceptance(_result({0.0: [14, 14.2], 1.0: [21, 21.2]}, headway=18.0))
    assert not close[-1].met
    comfort = acceptance(_result({0.0: [14, 14.2], 1.0: [21, 21.2]}, comfort_coop=2.9))
    assert not [c for c in comfort if "comfort" in c.name][0].met


def test_standard_error_and_outputs():
    """SE = sample std / sqrt(E); JSON replaces inf by None; the CSV has one row per cell."""
    result = _result({0.0: [14, 16], 1.0: [21, 21]})
    cell = result.cell("cooperative", 0.0, 0.9)
    assert cell.sem("mean_speed") == pytest.approx(np.std([14, 16], ddof=1) / np.sqrt(2))
    payload = to_json(result)
    assert len(payload["cells"]) == 4 and payload["acceptance"]
    assert len(to_csv(result).strip().splitlines()) == 1 + 4


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"cav_ratios": (0.0, 1.5)}, "cav_ratios"),
        ({"densities": (0.0,)}, "densities"),
        ({"densities": (5.0,)}, "density"),
        ({"controllers": ("pid",)}, "controllers"),
        ({"episodes": 0}, "episodes"),
        ({"cav_lanes": "left"}, "cav_lanes"),
    ],
)
def test_config_validation(kwargs, match):
    """Bad sweep configurations raise ValueError naming the field."""
    with pytest.raises(ValueError, match=match):
        SweepConfig(**kwargs)
