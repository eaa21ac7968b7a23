"""cavshield.planner.frontier: Pareto frontier and acceptance region (pure), and one small end-to-end run."""

import dataclasses

import pytest
from hypothesis import given
from hypothesis import strategies as st

from cavshield.planner.frontier import Point, acceptance_region, best_margin, in_region, pareto_front

pytest.importorskip("cavshield.env.agents.batched")

points = st.lists(
    st.builds(
        Point,
        st.just("p"),
        st.sampled_from([22.0, 22.1, 22.2, 22.3]),
        st.sampled_from([2.97, 2.98, 2.99]),
        st.just(0),
        st.just(0),
    ),
    min_size=1,
    max_size=8,
)


def _dominates(q: Point, p: Point) -> bool:
    return q.velocity >= p.velocity and q.comfort >= p.comfort and (q.velocity, q.comfort) != (p.velocity, p.comfort)


@given(points)
def test_pareto_front_is_exactly_the_undominated_set(pts):
    """Frontier points are dominated by no point; every other point is dominated by a frontier point."""
    front = pareto_front(pts)
    for p, on in zip(pts, front):
        if on:
            assert not any(_dominates(q, p) for q in pts)
        else:
            assert any(_dominates(q, p) for q, f in zip(pts, front) if f)


def test_region_and_margin():
    """v̄ must beat the faster baseline strictly; c̄ must match the more comfortable one."""
    gap, mobil = Point("idm-gap", 22.354, 2.9832, 81, 0), Point("idm-mobil", 22.3765, 2.9808, 110, 0)
    region = acceptance_region([gap, mobil])
    assert region == (22.3765, 2.9832)
    assert in_region(Point("x", 22.38, 2.9832, 0, 0), region)
    assert not in_region(Point("x", 22.3765, 2.99, 0, 0), region)  # equal velocity is not higher
    assert not in_region(Point("x", 22.5, 2.9831, 0, 0), region)
    best, margin = best_margin([Point("a", 22.37, 2.9836, 0, 0), Point("b", 22.40, 2.9818, 0, 0)], region)
    assert best.name == "a" and margin == pytest.approx(22.37 - 22.3765)
    assert best_margin([Point("b", 22.40, 2.9818, 0, 0)], region) == (None, float("-inf"))


def test_small_run_pairs_the_policies_with_evaluate():
    """A 1-episode run: each point is the evaluate() figure of the same policy on the same scenario."""
    from cavshield.planner.baselines import KeepLanePolicy
    from cavshield.planner.evaluate import EvalConfig, evaluate
    from cavshield.planner.frontier import run

    result = run(episodes=1, num_envs=1, steps=4, quick=True)
    by_name = {p["name"]: p for p in result["points"]}
    assert {"keep-lane", "idm-gap", "idm-mobil", "obs-mobil p=1 Δa≥0.5", "speed-gain θ=160 m"} <= set(by_name)
    assert len(by_name) == 13
    assert by_name["keep-lane"]["lane_changes"] == 0
    assert all(p["unsafe"] == 0 for p in result["points"])
    config = EvalConfig(policy="idm-mobil", episodes=1, steps=4, num_envs=1)
    direct = evaluate(config)
    assert by_name["idm-mobil"]["velocity"] == direct["average_velocity_mps"]
    keep = evaluate(dataclasses.replace(config, policy="rule"), rule_policy=KeepLanePolicy)
    assert by_name["keep-lane"]["velocity"] == keep["average_velocity_mps"]
    assert result["required_velocity_mps"] == max(by_name[n]["velocity"] for n in ("idm-gap", "idm-mobil"))
    assert all(
        p["accepted"]
        == (p["velocity"] > result["required_velocity_mps"] and p["comfort"] >= result["required_comfort"])
        for p in result["points"]
    )


def test_paired_difference_closed_form():
    """Mean and standard error of the per-episode differences, against the textbook formulas."""
    import numpy as np

    from cavshield.planner.frontier import paired_difference

    a, b = np.array([22.1, 22.5, 22.3, 22.9]), np.array([22.0, 22.3, 22.3, 22.4])
    d = a - b  # 0.1, 0.2, 0.0, 0.5: mean 0.2, sample variance ((.1)^2 + 0 + (.2)^2 + (.3)^2) / 3 = 0.14 / 3
    assert np.allclose(d, [0.1, 0.2, 0.0, 0.5])
    mean, se = paired_difference(a, b)
    assert mean == pytest.approx(0.2) and se == pytest.approx(np.sqrt(0.14 / 3 / 4))
    assert np.isnan(paired_difference([1.0], [0.5])[1])
    with pytest.raises(ValueError, match="equal-length"):
        paired_difference([], [])


def test_no_grid_run_pairs_each_policy_with_the_references_per_episode():
    """``grid=False``: keep-lane and the two references only; each point's Δ is the paired difference of the
    evaluate() per-episode figures, and a reference's Δ to itself is exactly 0."""
    from cavshield.planner.evaluate import EvalConfig, evaluate
    from cavshield.planner.frontier import PRIOR_NAME, paired_difference, run

    result = run(episodes=3, num_envs=3, steps=5, grid=False)
    by_name = {p["name"]: p for p in result["points"]}
    assert set(by_name) == {"keep-lane", "idm-gap", "idm-mobil", PRIOR_NAME}
    fastest, smoothest = result["velocity_reference"], result["comfort_reference"]
    assert by_name[fastest]["velocity"] == result["required_velocity_mps"]
    assert by_name[fastest]["dv_mps"] == 0.0 and by_name[smoothest]["dc"] == 0.0
    config = EvalConfig(policy="idm-mobil", episodes=3, steps=5, num_envs=3)
    mobil, gap = evaluate(config), evaluate(dataclasses.replace(config, policy="idm-gap"))
    reference = {"idm-mobil": mobil, "idm-gap": gap}
    dv = paired_difference(gap["per_episode_velocity_mps"], reference[fastest]["per_episode_velocity_mps"])
    dc = paired_difference(mobil["per_episode_comfort"], reference[smoothest]["per_episode_comfort"])
    assert (by_name["idm-gap"]["dv_mps"], by_name["idm-gap"]["dv_se"]) == pytest.approx(dv, nan_ok=True)
    assert (by_name["idm-mobil"]["dc"], by_name["idm-mobil"]["dc_se"]) == pytest.approx(dc, nan_ok=True)
    prior = evaluate(dataclasses.replace(config, policy="speed-gain"))  # the learner's prior, on 5-step episodes
    assert by_name[PRIOR_NAME]["velocity"] == prior["average_velocity_mps"]
