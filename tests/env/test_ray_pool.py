"""Work units as Ray tasks (cavshield.env.ray_pool): results in unit order, errors raised, bad sizes refused."""

import pytest

pytest.importorskip("ray")

from cavshield.env.ray_pool import map_tasks  # noqa: E402


def slow_square(x: int, delay: float) -> int:
    """x², after ``delay`` seconds (so that units finish out of order)."""
    import time

    time.sleep(delay)
    return x * x


def fail_on_three(x: int) -> int:
    if x == 3:
        raise RuntimeError("unit 3 failed")
    return x


@pytest.fixture()
def local_cluster():
    """One local 2-CPU cluster for the test (map_tasks then runs on it and leaves it up)."""
    import ray

    from cavshield.env.ray_pool import init_local_ray

    if ray.is_initialized():
        ray.shutdown()
    init_local_ray(num_cpus=2)
    yield
    ray.shutdown()


def test_results_come_back_in_unit_order_and_errors_are_raised(local_cluster):
    """Units that finish in reverse order still return in unit order; every unit reports once; a failing unit's
    exception reaches the caller; workers must be a positive int."""
    map_tasks(slow_square, [(x, 0.2) for x in range(4)], 2)  # warm both workers: start-up times under load vary
    seen = []
    units = [(x, 0.6 * (3 - x)) for x in range(4)]
    assert map_tasks(slow_square, units, 2, on_result=lambda i, r: seen.append((i, r))) == [0, 1, 4, 9]
    assert sorted(seen) == [(0, 0), (1, 1), (2, 4), (3, 9)]
    assert seen[0][0] != 0  # unit 0 (the slowest) did not finish first: the order is restored, not given
    with pytest.raises(Exception, match="unit 3 failed"):
        map_tasks(fail_on_three, [(x,) for x in range(5)], 2)
    with pytest.raises(ValueError, match="--workers"):
        map_tasks(slow_square, units, 0)
