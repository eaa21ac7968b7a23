"""Independent work units as Ray tasks on a local (or joined) cluster, results in unit order.

Grids of runs — the verification campaigns' work units (:mod:`cavshield.verify.parallel`), highway-env episodes
(:mod:`cavshield.env.highway_env_episodes`), the reproduction's cells (:mod:`cavshield.reproduce.executor`) —
are Ray tasks of one CPU each. :func:`init_local_ray` starts a local cluster over loopback (nothing to install
or start by hand) or joins one at an address; from a source checkout it hands the checkout to the workers'
``PYTHONPATH``, so that they import the code the driver runs. :func:`map_tasks` maps a module-level function
over argument tuples and returns the results in the order of the tuples, whatever order they finish in: a
run whose units are pure functions of their arguments gives the same results for any number of workers.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any


def _source_checkout_root() -> str | None:
    """The repository root when ``cavshield`` is imported from a source checkout (its parts are folders beside
    the package), so that Ray's workers import the same code as the driver; None for an installed wheel."""
    import cavshield

    package = Path(cavshield.__file__).resolve().parent
    root = package.parent
    return str(root) if (root / "shield" / "__init__.py").is_file() and not (package / "shield").is_dir() else None


#: Address of every service of a local cluster.
LOOPBACK = "127.0.0.1"


def init_local_ray(address: str | None = None, num_cpus: int | None = None) -> bool:
    """``ray.init`` unless Ray is already initialised: a local cluster (``num_cpus`` CPUs, all by default) or
    the cluster at ``address``. Returns whether this call initialised Ray (the caller then shuts it down)."""
    import ray

    if ray.is_initialized():
        return False
    if num_cpus is not None and (isinstance(num_cpus, bool) or not isinstance(num_cpus, int) or num_cpus < 1):
        raise ValueError(f"--num-cpus must be an int >= 1, got {num_cpus!r}")
    env_vars = {}
    root = _source_checkout_root()
    if root is not None:
        env_vars["PYTHONPATH"] = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
    kwargs: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    if env_vars:
        kwargs["runtime_env"] = {"env_vars": env_vars}
    if address is not None:
        ray.init(address=address, **kwargs)
    else:
        # A local cluster talks over loopback only (Ray would otherwise pick the machine's outward address).
        ray.init(num_cpus=num_cpus, _node_ip_address=LOOPBACK, **kwargs)
    return True


def map_tasks(
    function: Callable[..., Any],
    units: Sequence[tuple],
    workers: int,
    on_result: Callable[[int, Any], None] | None = None,
) -> list[Any]:
    """``[function(*unit) for unit in units]`` as Ray tasks of one CPU each, on a local cluster of ``workers``
    CPUs started here (and shut down after) unless Ray is already initialised; ``on_result(index, result)`` is
    called as each unit finishes (a progress bar). ``function`` must be importable by the workers (a
    module-level function); an exception in a unit is raised here."""
    import ray

    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"--workers must be an int >= 1, got {workers!r}")
    owned = init_local_ray(num_cpus=workers)
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(function)
        pending = {remote.remote(*unit): index for index, unit in enumerate(units)}
        results: list[Any] = [None] * len(units)
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                index = pending.pop(ref)
                results[index] = ray.get(ref)
                if on_result is not None:
                    on_result(index, results[index])
        return results
    finally:
        if owned:
            ray.shutdown()
