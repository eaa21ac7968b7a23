"""A local Ray cluster of 2 CPUs shared by the tests of a module (``ray.init`` takes seconds)."""

import pytest

pytest.importorskip("ray")


@pytest.fixture(scope="module")
def local_ray():
    """``ray.init(num_cpus=2, include_dashboard=False)`` for the module, shut down after it."""
    import ray

    from cavshield.env.ray_pool import init_local_ray

    if ray.is_initialized():
        ray.shutdown()
    init_local_ray(num_cpus=2)
    yield ray
    ray.shutdown()
