"""The properties part: a hypothesis campaign of the closed-loop headway property.

Property: from every state strictly inside the invariant, under every leader behaviour within the
acceleration bounds (random and adversarial: hard braking to a standstill, brake-release cycles,
accelerate-then-brake, bang-bang) and every perception error within the configured bounds, the closed
loop with Φ keeps headway > D_s at every sampled instant between control instants, and the invariant at
every control instant, for ``n_steps`` (default 200) control steps (:mod:`cavshield.verify.closed_loop`).

Each hypothesis example is a list of up to :data:`SCENARIOS_PER_EXAMPLE` scenarios run as one numpy
batch (the shield's per-call overhead dominates a single scenario); on failure hypothesis shrinks the
list to the one failing scenario and simplifies it, and the shrunk counterexample is printed and saved.
``hypothesis.target`` steers generation towards small margins.

Report: *cases* are the closed-loop scenarios run (shrinking included), *violations* the shards that
found a counterexample (each stops at its first one and shrinks it); the worst shrunk one is saved.

Sharding: the N examples are cut into shards of :data:`SHARD_EXAMPLES` (independent of ``--workers``),
shard ``i`` runs with ``@seed(seed * 100003 + i)``, ``database=None``: the same N and seed give the same
result for any number of workers.

Reproducibility needs one more thing. Recent Hypothesis (6.173 here) mixes literal constants of the *local*
modules already imported (``sys.modules``, site-packages and test files excluded) into its draws, so a
seeded shard would generate other examples depending on what the caller happened to import before (the
test suite's order, the CLI). :func:`import_project_modules` therefore imports every module of the
project's packages before a shard runs: the constant pool is then the same in every caller (a caller's
own local modules, e.g. a script next to the project, still add theirs).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from cavshield import PARTS
from cavshield.verify.closed_loop import Scenarios, run_closed_loop
from cavshield.verify.config import VerifyConfig
from cavshield.verify.parallel import run_units
from cavshield.verify.report import PartResult
from cavshield.verify.strategies import expand, scenario_specs

#: Closed-loop scenarios per hypothesis example (run as one batch).
SCENARIOS_PER_EXAMPLE = 8
#: Examples per shard (unit of work).
SHARD_EXAMPLES = 25
#: Control steps per scenario (20 s at ε = 0.1 s).
DEFAULT_STEPS = 200
#: Headway samples per control period.
SUBSTEPS = 10


#: The project's parts (their modules' constants enter hypothesis's draws).
PROJECT_PACKAGES = PARTS


def import_project_modules() -> int:
    """Import every module of :data:`PROJECT_PACKAGES` (``__main__`` modules excepted); returns how many."""
    import importlib
    import pkgutil

    count = 0
    for name in PROJECT_PACKAGES:
        package = importlib.import_module(name)
        for info in pkgutil.walk_packages(package.__path__, prefix=name + "."):
            if info.name.rsplit(".", 1)[-1] == "__main__":
                continue
            importlib.import_module(info.name)
            count += 1
    return count


class PropertyViolation(AssertionError):
    """The closed-loop property failed for a scenario."""


def run_shard(config: VerifyConfig, shard: int, n_examples: int, seed: int, n_steps: int) -> dict[str, Any]:
    """Run one hypothesis shard; returns counts, the smallest margin and the shrunk failure (if any)."""
    from hypothesis import HealthCheck, given, settings, target
    from hypothesis import seed as hypothesis_seed
    from hypothesis import strategies as st

    import_project_modules()  # the same hypothesis constant pool for every caller (module docstring)
    params, bounds = config.shield, config.bounds
    record: dict[str, Any] = {"examples": 0, "scenarios": 0, "min_margin": math.inf, "min_case": None, "failure": None}

    @hypothesis_seed(seed * 100003 + shard)
    @settings(
        max_examples=n_examples,
        database=None,
        deadline=None,
        derandomize=False,
        suppress_health_check=list(HealthCheck),
        print_blob=False,
        report_multiple_bugs=False,
    )
    @given(st.lists(scenario_specs(params, n_steps), min_size=1, max_size=SCENARIOS_PER_EXAMPLE))
    def closed_loop_keeps_headway(specs: list[dict[str, Any]]) -> None:
        rows = [expand(spec, params, n_steps) for spec in specs]
        result = run_closed_loop(Scenarios.from_dicts(rows), params, bounds, SUBSTEPS)
        worst = int(np.argmin(result.margin))
        margin = float(result.margin[worst])
        record["examples"] += 1
        record["scenarios"] += len(specs)
        target(max(-margin, -1e3), label="negative margin")
        if margin < record["min_margin"]:
            record["min_margin"] = margin
            record["min_case"] = {"spec": specs[worst], "step": int(result.step[worst])}
        if margin <= 0:
            record["failure"] = {
                "spec": specs[worst],
                "scenario": rows[worst],
                "margin": margin,
                "step": int(result.step[worst]),
                "min_headway": float(result.min_headway[worst]),
                "n_specs_in_example": len(specs),
            }
            raise PropertyViolation(f"headway margin {margin:.6g} m at step {int(result.step[worst])}")

    try:
        closed_loop_keeps_headway()
        failed = False
    except PropertyViolation:
        failed = True
    # The last failing call is hypothesis's replay of the shrunk example.
    record["failed"] = failed
    if not failed:
        record["failure"] = None
    return record


def shard_sizes(n_examples: int) -> list[int]:
    """Examples per shard: fixed-size shards, the last one smaller (independent of the worker count)."""
    full, rest = divmod(n_examples, SHARD_EXAMPLES)
    return [SHARD_EXAMPLES] * full + ([rest] if rest else [])


def run_properties(
    config: VerifyConfig,
    n_examples: int,
    workers: int = 1,
    seed: int = 0,
    progress: bool = True,
    n_steps: int = DEFAULT_STEPS,
) -> PartResult:
    """The properties part over ``workers`` processes."""
    began = time.perf_counter()
    sizes = shard_sizes(n_examples)
    units = [(config, shard, size, seed, n_steps) for shard, size in enumerate(sizes)]
    shards = run_units(run_shard, units, workers, "properties", unit_weights=sizes, progress=progress, unit="example")
    examples = sum(s["examples"] for s in shards)
    scenarios = sum(s["scenarios"] for s in shards)
    failures = [s for s in shards if s["failed"]]
    margins = [(s["min_margin"], s["min_case"]) for s in shards if s["min_case"] is not None]
    min_margin, min_case = min(margins, key=lambda item: item[0]) if margins else (math.inf, None)
    details: dict[str, Any] = {
        "examples_run": examples,
        "scenarios_run": scenarios,
        "n_steps": n_steps,
        "shards": len(sizes),
        "failing_shards": len(failures),
        "smallest_margin_case": min_case,
    }
    counterexample = None
    if failures:
        failure = failures[0]["failure"]
        counterexample = {"part": "properties", "config": config.to_dict(), "case": failure}
        spec = failure["spec"]
        details["counterexample_summary"] = (
            f"shrunk counterexample: leader {spec['leader']}, ego {spec['ego']}, gap {spec['gap']:.6g} m, "
            f"v_e {spec['speed_ego']:.6g} m/s, v_l {spec['speed_leader']:.6g} m/s -> margin "
            f"{failure['margin']:.6g} m at step {failure['step']}"
        )
        min_margin = min(min_margin, failure["margin"])
    # Cases: closed-loop scenarios run (each example is a batch of them; shrinking calls included).
    return PartResult(
        "properties", scenarios, len(failures), min_margin, time.perf_counter() - began, details, counterexample
    )
